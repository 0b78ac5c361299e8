"""Replay one recorded episode of a run exactly: the run's plan, its tuned parameters, one job.

``rarrl-des trace RUN_DIR`` builds the plan the run built (its resolved scenario, its
``--eval-set``) and runs the one episode through the same job code as the run
(``run.run_job``), recording its event log: the totals equal the run's ``episodes.parquet``
row. A scenario file is replayed the same way with the parameters given (or the first
candidate's).

A learned policy is replayed with the checkpoint the run used (``run.json``'s ``learned``
records: its path, and its weights' hash checked against the file's), for one training seed;
a sampled one (``deterministic: false``) draws from the episode's own ``policy`` stream (D52),
so its replay is exact too. When the run's checkpoint is gone or has other weights, the replay
is refused with one line rather than showing a different episode.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from ..errors import UserError
from ..policies.stage_rule import table_from_params
from ..policies.switched_rule import tables_of
from ..rl.cache import train_seeds_of
from ..scenario import Scenario
from ..scenario.messages import validation_message
from ..sim.tasks import TASKS
from .plan import RULE_KINDS, Job, PolicyPlan, RunPlan, make_plan
from .preview import file_digest
from .run import run_job
from .trace import EpisodeTrace

__all__ = ["learned_train_seed", "replay_episode"]


def replay_episode(scn: Scenario, policy: str, *, seed: int = 0, episode: int = 0,
                   condition: str | None = None, split: str = "test",
                   params: Mapping[str, Any] | None = None,
                   eval_overrides: Sequence[str] = (), train_seed: int | None = None,
                   learned: Sequence[Mapping[str, Any]] | None = None,
                   origin: str = "--params") -> tuple[EpisodeTrace, dict[str, Any]]:
    """One episode of ``policy`` with its event log, and the parameters it ran with.

    ``params``: the policy's parameters (a run's tuned ones); default its first candidate.
    ``eval_overrides``: the run's ``--eval-set`` (the conditions are its evaluation worlds).
    ``train_seed``: which training seed's checkpoint a learned policy plays (default its
    first). ``learned``: a run's records of its checkpoints (``run.json``), to replay with.
    ``origin``: where ``params`` come from, for the one line that refuses a bad one.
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
    if pp.cfg.kind in RULE_KINDS:  # a tuned table names every stage: checked as a table
        stages = TASKS[plan.world(cond).task_kind].STAGES
        try:
            (table_from_params if pp.cfg.kind == "stage_rule" else tables_of)(stages, chosen)
        except (ValueError, KeyError) as e:
            raise UserError(f"--params: not a table of {policy!r}: {e}") from None
    unknown = [] if pp.cfg.kind in RULE_KINDS else sorted(set(chosen) - set(pp.grid[0]))
    if unknown:
        raise UserError(f"--params {', '.join(unknown)}: not a parameter of {policy!r} "
                        f"({sorted(pp.grid[0]) or 'it has none'})")
    _check_params(pp, chosen, origin)
    ts = learned_train_seed(plan, pp, train_seed, learned)
    job = Job(cond, policy, tuple(chosen.items()), split, seed, 1, episode, record=True,
              train_seed=ts)
    res = run_job(plan, job)
    assert res.trace is not None  # (record=True: the job's one episode is recorded)
    return res.trace, chosen


def _check_params(pp: PolicyPlan, chosen: Mapping[str, Any], origin: str) -> None:
    """The parameters as the policy's schema takes them: ``k=0`` divided by zero, ``k=abc``
    failed inside, ``k=-3`` and ``k=2.5`` were replayed (issue 30 items 11, 12)."""
    model = type(pp.cfg)
    fields = {k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in chosen.items()
              if k in model.model_fields}  # (a stage rule's tables are no fields: not checked)
    if not fields:
        return
    try:
        model.model_validate({**pp.cfg.model_dump(), **fields})
    except ValidationError as e:
        given = " ".join(f"{k}={v}" for k, v in chosen.items())
        raise UserError(f"{origin} {given}: {validation_message(e.errors(), pp.label)}") from None


def learned_train_seed(plan: RunPlan, pp: PolicyPlan, train_seed: int | None,
                learned: Sequence[Mapping[str, Any]] | None) -> int:
    """The training seed the replay plays (-1: not a learned policy), with its checkpoint in
    ``plan.checkpoints``: the run's own (``learned``), checked, or the scenario's."""
    if not pp.cfg.is_learned:
        if train_seed is not None:
            raise UserError(f"--train-seed {train_seed}: {pp.label!r} is not a learned policy")
        return -1
    seeds = train_seeds_of(pp.cfg)
    ts = seeds[0] if train_seed is None else train_seed
    if ts not in seeds:
        raise UserError(f"--train-seed {ts}: {pp.label!r} is trained with seeds {seeds}")
    if learned is not None:
        rec = next((r for r in learned if r.get("policy") == pp.label
                    and r.get("train_seed") == ts), None)
        if rec is None:
            raise UserError(f"{pp.label} (training seed {ts}): the run records no checkpoint "
                            "for it, so its episodes cannot be replayed exactly")
        plan.checkpoints[(pp.label, ts)] = _run_checkpoint(pp.label, rec)
    path = plan.checkpoints[(pp.label, ts)]
    if not path.is_file():
        raise UserError(f"{pp.label}: no trained checkpoint at {path} (run the scenario, or "
                        "`rarrl-des train`, first)")
    return ts


def _run_checkpoint(label: str, rec: Mapping[str, Any]) -> Path:
    """The checkpoint a run used, if it is still there with the same weights."""
    path = Path(rec["checkpoint"])
    try:
        if rec.get("kind") == "sb3":  # a saved SB3 model: the digest of the file itself
            now = file_digest(path) or ""
            if not now:
                raise OSError(path)
        else:
            meta = json.loads(path.with_suffix(".json").read_text())  # policy[_best].json
            now = (meta.get("weights_sha256") or "")[:16]
    except (OSError, ValueError):
        raise UserError(f"{label}: the run's checkpoint {path} is gone, so its episodes cannot "
                        "be replayed exactly") from None
    if rec.get("sha256") and now != rec["sha256"]:
        raise UserError(f"{label}: the checkpoint at {path} has other weights than the run used "
                        f"({now or 'unknown'}, not {rec['sha256']}: trained again since?), so "
                        "its episodes cannot be replayed exactly")
    return path
