"""Replay one recorded episode of a run exactly: the run's plan, its tuned parameters, one job.

``rarrl-des trace RUN_DIR`` builds the plan the run built (its resolved scenario, its
``--eval-set``) and runs the one episode through the same job code as the run
(``run.run_job``), recording its event log: the totals equal the run's ``episodes.parquet``
row. A scenario file is replayed the same way with the parameters given (or the first
candidate's).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from ..errors import UserError
from ..scenario import Scenario
from .plan import Job, make_plan
from .run import run_job
from .trace import EpisodeTrace

__all__ = ["replay_episode"]


def replay_episode(scn: Scenario, policy: str, *, seed: int = 0, episode: int = 0,
                   condition: str | None = None, split: str = "test",
                   params: Mapping[str, Any] | None = None,
                   eval_overrides: Sequence[str] = ()) -> tuple[EpisodeTrace, dict[str, Any]]:
    """One episode of ``policy`` with its event log, and the parameters it ran with.

    ``params``: the policy's parameters (a run's tuned ones); default its first candidate.
    ``eval_overrides``: the run's ``--eval-set`` (the conditions are its evaluation worlds).
    """
    if seed < 0 or episode < 0:
        raise UserError(f"--seed {seed} --episode {episode}: seeds and episodes are >= 0")
    plan = make_plan(scn, seeds=1, episodes=1, workers=1, eval_overrides=eval_overrides)
    labels = [pp.label for pp in plan.policies]
    if policy not in labels:
        raise UserError(f"--policy {policy!r}: not a policy of this scenario ({labels})")
    cond = condition or plan.nominal
    if cond not in plan.conditions:
        raise UserError(f"--condition {cond!r}: not a condition of this scenario "
                        f"({list(plan.conditions)})")
    pp = plan.policy(policy)
    chosen = dict(pp.grid[0] if params is None else params)
    unknown = sorted(set(chosen) - set(pp.grid[0]))
    if unknown:
        raise UserError(f"--params {', '.join(unknown)}: not a parameter of {policy!r} "
                        f"({sorted(pp.grid[0]) or 'it has none'})")
    if pp.cfg.is_learned and not plan.checkpoints[policy].is_file():
        raise UserError(f"{policy}: no trained checkpoint at {plan.checkpoints[policy]} (run "
                        "the scenario, or `rarrl-des train`, first)")
    job = Job(cond, policy, tuple(chosen.items()), split, seed, 1, episode, record=True)
    res = run_job(plan, job)
    assert res.trace is not None  # (record=True: the job's one episode is recorded)
    return res.trace, chosen
