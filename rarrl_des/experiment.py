"""Policies x conditions x seeds x episodes -> episode records -> summary.

Every policy runs the same episodes (common random numbers): episode ``e`` of seed ``s`` in
split ``test`` has the same task instance and luck for every policy and every condition.
Tunable baselines (a list of ``k`` or ``threshold``) are tuned on ``validation`` seeds, on
the first (nominal) condition, by mean episode return, and then kept fixed across conditions
(as a deployed heuristic would be). Every reported number comes from ``test`` seeds.
"""

from __future__ import annotations

import math
import os
import signal
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import pandas as pd

from .policies.baselines import AlwaysDecider, FixedDecider, HeuristicDecider, NeverDecider
from .scenario import Scenario, world_config
from .sim.reasoning import ACTION_NAMES
from .sim.rng import episode_seed_sequence
from .sim.world import World

ProgressFn = Callable[[int], None]


@dataclass(frozen=True)
class Job:
    """A batch of episodes: one condition, one policy (with fixed parameters), one seed."""

    condition: str
    policy: str
    params: tuple[tuple[str, Any], ...]
    split: str
    seed: int
    episodes: int
    first_episode: int = 0


@dataclass
class Results:
    """What a run produces: per-episode records and the summary table."""

    summary: pd.DataFrame
    episodes: pd.DataFrame
    tuned: dict[str, dict[str, Any]] = field(default_factory=dict)  # chosen parameters
    out_dir: Path | None = None


# --- deciders ---------------------------------------------------------------------------


def tunable_grid(pcfg: Any) -> list[dict[str, Any]]:
    """Candidate parameter sets of a policy (one for non-tunable policies)."""
    if pcfg.kind == "fixed":
        ks = pcfg.k if isinstance(pcfg.k, list) else [pcfg.k]
        return [{"k": k} for k in ks]
    if pcfg.kind == "heuristic":
        ths = pcfg.threshold if isinstance(pcfg.threshold, list) else [pcfg.threshold]
        return [{"threshold": t} for t in ths]
    return [{}]


def make_decider(pcfg: Any, params: dict[str, Any], scn: Scenario) -> Any:
    """One decider instance (a fleet gets one per robot) for a policy entry.

    ``scn`` is the top-level scenario (learned policies are trained on its nominal world).
    """
    kind = pcfg.kind
    if kind == "never":
        return NeverDecider(name=pcfg.label)
    action = ACTION_NAMES.index(pcfg.action) if hasattr(pcfg, "action") else None
    if kind == "always":
        return AlwaysDecider(name=pcfg.label, action=action)
    if kind == "fixed":
        return FixedDecider(k=params["k"], name=pcfg.label, action=action)
    if kind == "heuristic":
        return HeuristicDecider(threshold=params["threshold"], name=pcfg.label, action=action,
                                repeat_weight=pcfg.repeat_weight)
    from .policies.learned import make_learned_decider

    return make_learned_decider(pcfg, scn)


def describe_params(params: dict[str, Any]) -> str:
    return ", ".join(f"{k}={v}" for k, v in params.items())


# --- running ----------------------------------------------------------------------------

# The condition scenarios of the scenario last run in this process. Keyed by identity and
# holding the scenario itself: an ``id()`` key alone could be reused by a later scenario
# once the first is freed (and would then hand out the wrong conditions), and would grow.
_WORKER_CACHE: dict[str, Any] = {}


def _condition_map(scn: Scenario) -> dict[str, Scenario]:
    cached = _WORKER_CACHE.get("conds")
    if cached is None or cached[0] is not scn:
        cached = _WORKER_CACHE["conds"] = (scn, dict(scn.condition_scenarios()))
    return cached[1]


def run_job(scn: Scenario, job: Job) -> list[dict[str, Any]]:
    """Run one batch of episodes and return one row per robot and episode."""
    cond_scn = _condition_map(scn)[job.condition]
    pcfg = next(p for p in scn.policies if p.label == job.policy)
    variant = getattr(pcfg, "variant", "full")
    cfg = world_config(cond_scn, variant=variant)
    params = dict(job.params)
    rows = []
    for e in range(job.first_episode, job.first_episode + job.episodes):
        deciders = [make_decider(pcfg, params, scn) for _ in range(cfg.robots)]
        for d in deciders:
            d.reset(None)
        world = World(cfg, episode_seed_sequence(job.split, job.seed, e), deciders)
        for rec in world.run():
            row = rec.as_dict()
            row.update(policy=job.policy, condition=job.condition, split=job.split,
                       seed=job.seed, episode=e, params=describe_params(params))
            rows.append(row)
    return rows


def _init_worker() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass


def _run_jobs(scn: Scenario, jobs: list[Job], workers: int, progress: ProgressFn | None) -> list[dict]:
    """Run jobs serially or in a process pool; results in job order (deterministic)."""
    results: list[list[dict]] = [[] for _ in jobs]
    if workers <= 1 or len(jobs) <= 1:
        for i, job in enumerate(jobs):
            results[i] = run_job(scn, job)
            if progress:
                progress(job.episodes)
    else:
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"),
                                 initializer=_init_worker) as pool:
            futures = {pool.submit(run_job, scn, job): i for i, job in enumerate(jobs)}
            try:
                for fut in as_completed(futures):
                    i = futures[fut]
                    results[i] = fut.result()
                    if progress:
                        progress(jobs[i].episodes)
            except BaseException:
                pool.shutdown(wait=False, cancel_futures=True)
                raise
    return [row for rs in results for row in rs]


def _split_episodes(n: int, parts: int) -> list[tuple[int, int]]:
    """``(first, count)`` chunks covering ``range(n)``."""
    size = max(1, math.ceil(n / parts))
    return [(i, min(size, n - i)) for i in range(0, n, size)]


def plan(scn: Scenario) -> tuple[list[tuple[str, Any, list[dict]]], list[str]]:
    """The policies with their candidate parameters, and the condition names of a run."""
    conds = [name for name, _ in scn.condition_scenarios()]
    tuning = [(p.label, p, tunable_grid(p)) for p in scn.policies]
    return tuning, conds


def run_scenario(
    scn: Scenario,
    out_dir: str | Path | None = None,
    *,
    seeds: int | None = None,
    episodes: int | None = None,
    workers: int | None = None,
    progress: Callable[[str, int], ProgressFn] | None = None,
    overwrite: bool = False,
    command: str = "",
) -> Results:
    """Run every policy x condition x seed x episode of ``scn`` and summarize.

    ``progress(description, total)`` returns a callback advanced by episodes done.
    With ``out_dir`` the run directory is written (atomically: a temporary folder renamed
    at the end); see ``rarrl_des.report`` for its contents.
    """
    if out_dir is not None:  # refuse an existing run directory before running anything
        from .rundir import check_out_dir

        check_out_dir(Path(out_dir), overwrite)
    ev = scn.evaluation
    seeds = seeds or ev.seeds
    episodes = episodes or ev.episodes
    workers = workers or ev.workers
    tuning, conds = plan(scn)
    nominal = conds[0]

    # 0. Learned policies: load their checkpoints, or train them once (cached).
    if any(p.kind in ("ppo", "constrained_ppo") for p in scn.policies):
        from .policies.learned import ensure_trained

        ensure_trained(scn, progress)

    # 1. Tune on validation seeds (nominal condition), by mean episode return.
    tune_jobs: list[Job] = []
    for label, _p, grid in tuning:
        if len(grid) > 1:
            for cand in grid:
                for s in range(ev.validation_seeds):
                    tune_jobs.append(Job(nominal, label, tuple(cand.items()), "validation",
                                         ev.base_seed + s, ev.validation_episodes))
    chosen: dict[str, dict[str, Any]] = {label: grid[0] for label, _p, grid in tuning}
    if tune_jobs:
        total = sum(j.episodes for j in tune_jobs)
        cb = progress("tuning on validation seeds", total) if progress else None
        rows = _run_jobs(scn, tune_jobs, workers, cb)
        df = pd.DataFrame(rows)
        for label, _p, grid in tuning:
            if len(grid) > 1:
                mine = df[df["policy"] == label]
                returns = [mine.loc[mine["params"] == describe_params(c), "return_"].mean()
                           for c in grid]
                chosen[label] = grid[max(range(len(grid)), key=lambda i: (returns[i], -i))]

    # 2. Evaluate on test seeds, every condition.
    jobs: list[Job] = []
    chunks = _split_episodes(episodes, max(1, workers)) if workers > 1 else [(0, episodes)]
    for cond in conds:
        for label, _p, _grid in tuning:
            for s in range(seeds):
                for first, count in chunks:
                    jobs.append(Job(cond, label, tuple(chosen[label].items()), "test",
                                    ev.base_seed + s, count, first))
    total = sum(j.episodes for j in jobs)
    cb = progress("evaluating on test seeds", total) if progress else None
    rows = _run_jobs(scn, jobs, workers, cb)
    episodes_df = pd.DataFrame(rows)
    from .metrics import summarize

    params = {(label, c): describe_params(chosen[label]) for label, _p, _g in tuning for c in conds}
    summary = summarize(episodes_df, scn.reference_policy, params)
    results = Results(summary=summary, episodes=episodes_df,
                      tuned={label: v for label, v in chosen.items() if v})
    if out_dir is not None:
        from .rundir import write_run_dir

        results.out_dir = write_run_dir(scn, results, Path(out_dir), overwrite=overwrite,
                                        command=command, seeds=seeds, episodes=episodes)
    return results


def trace_episode(
    scn: Scenario,
    policy: str,
    seed: int = 0,
    episode: int = 0,
    condition: str | None = None,
    split: str = "test",
    params: dict[str, Any] | None = None,
):
    """Re-run one episode with its full event log: ``(records, steps)``.

    Tunable policies use ``params`` if given, else their first candidate.
    """
    conds = dict(scn.condition_scenarios())
    cond_name = condition or next(iter(conds))
    if cond_name not in conds:
        from .errors import UserError

        raise UserError(f"unknown condition {cond_name!r}; the scenario has {list(conds)}")
    cond_scn = conds[cond_name]
    labels = [p.label for p in scn.policies]
    if policy not in labels:
        from .errors import UserError

        raise UserError(f"unknown policy {policy!r}; the scenario has {labels}")
    pcfg = next(p for p in scn.policies if p.label == policy)
    cfg = world_config(cond_scn, variant=getattr(pcfg, "variant", "full"))
    chosen = params if params is not None else tunable_grid(pcfg)[0]
    deciders = [make_decider(pcfg, chosen, scn) for _ in range(cfg.robots)]
    world = World(cfg, episode_seed_sequence(split, seed, episode), deciders, record_steps=True)
    recs = world.run()
    steps = [s for ag in world.agents for s in (ag.steps or [])]
    return recs, steps
