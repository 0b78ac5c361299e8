"""Where a policy thinks: its actions per task stage, per condition and training seed.

Replays a run's test episodes exactly (the run's plan, tuned parameters and checkpoints, as
``rarrl-des trace RUN_DIR`` does, D49) with their event logs, and counts each decision by the
stage it was taken in and the action taken. It answers "which THINKs does a policy drop when
latency inflates?", which a run's per-episode totals (``ri_planner``, ``ri_verifier``) cannot:
they say how many, not where.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from ..errors import UserError
from ..experiment.plan import Job, make_plan
from ..experiment.replay import learned_train_seed
from ..experiment.run import run_job
from ..report.recompute import read_run_record
from ..rl.cache import train_seeds_of
from ..scenario import load_scenario

__all__ = ["think_by_stage", "think_shares"]


def think_by_stage(run_dir: Path, policy: str, *, conditions: list[str] | None = None,
                   episodes: int | None = None) -> pd.DataFrame:
    """Decisions of ``policy`` in ``run_dir``'s test episodes, counted: one row per
    (train_seed, condition, stage, action) with ``n`` (-1 as the seed of a baseline).

    ``conditions``: default all of the run's; ``episodes``: the first this many of each test
    seed (default all the run played)."""
    run_dir = Path(run_dir)
    record = read_run_record(run_dir)
    if not record:
        raise UserError(f"{run_dir}: no run.json, so its episodes cannot be replayed")
    scn = load_scenario(run_dir / "scenario.resolved.yaml")
    seeds = record["seeds"]
    plan = make_plan(scn, seeds=1, episodes=1, workers=1,
                     eval_overrides=list(record.get("eval_overrides") or []))
    if policy not in [pp.label for pp in plan.policies]:
        raise UserError(f"--policy {policy!r}: not a policy of {run_dir}")
    pp = plan.policy(policy)
    params = tuple(((record.get("tuned") or {}).get(policy) or pp.grid[0]).items())
    conds = conditions or list(plan.conditions)
    unknown = sorted(set(conds) - set(plan.conditions))
    if unknown:
        raise UserError(f"--condition {', '.join(unknown)}: not a condition of {run_dir}")
    n_ep = seeds["episodes"] if episodes is None else min(episodes, seeds["episodes"])
    learned = list(record.get("learned") or [])
    train_seeds = train_seeds_of(pp.cfg) if pp.cfg.is_learned else [None]
    counts: dict[tuple, int] = {}
    for ts in train_seeds:
        tseed = learned_train_seed(plan, pp, ts, learned)
        for cond in conds:
            for s in range(seeds["base_seed"], seeds["base_seed"] + seeds["seeds"]):
                for e in range(n_ep):
                    job = Job(cond, policy, params, "test", s, 1, e, record=True,
                              train_seed=tseed)
                    for st in run_job(plan, job).trace.steps:
                        key = (tseed, cond, st.stage, st.action)
                        counts[key] = counts.get(key, 0) + 1
    return pd.DataFrame([(*k, n) for k, n in counts.items()],
                        columns=["train_seed", "condition", "stage", "action", "n"])


def think_shares(counts: pd.DataFrame) -> pd.DataFrame:
    """Per (condition, stage, action): the share of that stage's decisions, as the mean over
    training seeds and its min and max, and the decisions per seed (``think_by_stage``'s
    counts)."""
    tot = counts.groupby(["train_seed", "condition", "stage"])["n"].transform("sum")
    c = counts.assign(share=counts["n"] / tot)
    full = (c.pivot_table(index=["condition", "stage", "action"], columns="train_seed",
                          values="share", fill_value=0.0))
    out = pd.DataFrame({"share": full.mean(axis=1), "share_min": full.min(axis=1),
                        "share_max": full.max(axis=1)})
    per_seed = c.groupby(["condition", "stage", "action"])["n"].sum() / c["train_seed"].nunique()
    return out.assign(decisions_per_seed=per_seed).reset_index()
