"""Running a plan: tune baselines on validation seeds, evaluate every policy on test seeds.

Tunable baselines (a list of ``k`` or ``threshold``) are tuned on ``validation`` seeds, on the
first (nominal) condition, by mean episode return, and then kept fixed across conditions (as
a deployed heuristic would be). Every reported number comes from ``test`` seeds.

Jobs run serially or in the process pool (``_pool``); each job's episodes run in ``jobs``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import pandas as pd

from .._pool import imap_unordered
from ..errors import CheckpointError
from ..policies.factory import describe_params
from ..rl.cache import (
    ProgressFactory,
    ensure_trained,
    learned_policy,
    train_seeds_of,
    training_jobs,
)
from ..scenario import Scenario
from .jobs import EVAL_BATCH, JobResult, process_plan, run_job
from .plan import (
    Job,
    RunPlan,
    count_jobs,
    evaluation_jobs,
    make_plan,
    tuning_jobs,
)
from .store import EpisodeSink, Results, request_schema, summary_frame
from .trace import EpisodeTrace
from .tune_rules import tune_rules

__all__ = ["EVAL_BATCH", "JobResult", "evaluate", "prepare_learned", "process_plan", "run_job",
           "run_jobs", "run_plan", "run_scenario", "tune", "tune_stage_rules"]

ProgressFn = Callable[[int], None]
Sink = Callable[[int, list[dict]], None]

def run_jobs(plan: RunPlan, jobs: Iterable[Job], progress: ProgressFn | None, sink: Sink,
             traces: dict[str, EpisodeTrace] | None = None,
             request_sink: Sink | None = None) -> None:
    """Run jobs serially or in the process pool, handing each job's rows to ``sink(i, rows)``
    and its recorded episode to ``traces`` (by policy).

    Jobs may finish in any order; ``i`` is the job's index, so consumers keep job order
    (deterministic results). ``jobs`` is consumed as the pool takes them: only the jobs in
    flight and the rows of finished, not yet consumed jobs are in memory.
    """
    started: dict[int, int] = {}  # episodes of each job handed to the pool, by index

    def tasks() -> Iterator[tuple[RunPlan, Job]]:
        for i, job in enumerate(jobs):
            started[i] = job.episodes
            yield plan, job

    for i, res in imap_unordered(run_job, tasks(), plan.workers):
        sink(i, res.rows)
        if res.requests is not None and request_sink is not None:
            request_sink(i, res.requests)
        if res.trace is not None and traces is not None:
            traces[res.trace.policy] = res.trace
        del res
        n = started.pop(i)
        if progress:
            progress(n)


def prepare_learned(plan: RunPlan, progress: ProgressFactory | None = None, *,
                    backend: str = "process", address: str | None = None) -> None:
    """Load every checkpoint the scenario names (a missing, corrupt or misfitting file is one
    error naming the scenario file and the policy entry), then train the missing policies,
    ``plan.workers`` at a time on ``backend`` (every training seed of every entry)."""
    scn = plan.scenario
    if not any(pp.cfg.is_learned for pp in plan.policies):
        return
    for i, pp in enumerate(plan.policies):
        if pp.cfg.is_learned and pp.cfg.checkpoint:
            try:
                for seed in train_seeds_of(pp.cfg):
                    learned_policy(pp.cfg, scn, path=plan.checkpoints[(pp.label, seed)],
                                   feature_names=plan.feature_names(pp))
            except CheckpointError as e:
                raise CheckpointError(f"{scn.source or '<scenario>'}: policies[{i}].checkpoint "
                                      f"({pp.label}): {e}") from None
    ensure_trained(training_jobs(scn, nominal=plan.scenario_of(plan.tuning_condition)), progress,
                   workers=plan.workers, backend=backend, address=address)


def tune(plan: RunPlan, progress: ProgressFactory | None = None) -> dict[str, dict[str, Any]]:
    """The chosen parameters of every policy: the best mean validation return of its
    candidates (the first of equals); a policy with one candidate keeps it."""
    chosen = {pp.label: pp.grid[0] for pp in plan.policies}
    chosen.update(tune_stage_rules(plan, progress))
    n_tuning = count_jobs(plan)[0]
    if not n_tuning:
        return chosen
    jobs = list(tuning_jobs(plan))  # (held: the returns are matched to candidates below)
    cb = progress("tuning on validation seeds", n_tuning) if progress else None
    returns_of: dict[int, list[float]] = {}  # only each episode's return, by job

    def keep_returns(i: int, rows: list[dict]) -> None:
        returns_of[i] = [r["return_"] for r in rows]

    run_jobs(plan, jobs, cb, keep_returns)
    for pp in plan.policies:
        if len(pp.grid) > 1:
            means = []
            for c in pp.grid:
                key = tuple(c.items())
                vals = [v for i, j in enumerate(jobs)
                        if j.policy == pp.label and j.params == key for v in returns_of[i]]
                means.append(pd.Series(vals, dtype=float).mean())
            chosen[pp.label] = pp.grid[max(range(len(pp.grid)), key=lambda i: (means[i], -i))]
    return chosen


def tune_stage_rules(plan: RunPlan, progress: ProgressFactory | None = None
                     ) -> dict[str, dict[str, Any]]:
    """The parameters of every stage rule and switched rule: written tables as written, the
    rest tuned on validation seeds of their tuning worlds (``experiment.tune_rules``)."""
    return tune_rules(plan, progress, run_jobs)


def evaluate(plan: RunPlan, chosen: dict[str, dict[str, Any]], sink: Sink,
             progress: ProgressFactory | None = None, *, record: bool = False,
             request_sink: Sink | None = None) -> dict[str, EpisodeTrace]:
    """Every policy on the test seeds of every condition; returns the recorded episodes.
    ``request_sink``: also hand it every LLM call's record (``sim.records.request_rows``)."""
    jobs = evaluation_jobs(plan, chosen, record=record)
    if request_sink is not None:
        jobs = (replace(j, requests=True) for j in jobs)
    cb = progress("evaluating on test seeds", count_jobs(plan)[1]) if progress else None
    traces: dict[str, EpisodeTrace] = {}
    run_jobs(plan, jobs, cb, sink, traces, request_sink)
    return {pp.label: traces[pp.label] for pp in plan.policies if pp.label in traces}


def run_scenario(
    scn: Scenario,
    *,
    seeds: int | None = None,
    episodes: int | None = None,
    workers: int | None = None,
    progress: ProgressFactory | None = None,
    store_dir: Path | None = None,
    record: bool = False,
    eval_overrides: Sequence[str] = (),
    requests: bool = False,
    train_backend: str = "process",
    train_address: str | None = None,
) -> Results:
    """Run every policy x condition x seed x episode of ``scn`` and summarize (no run
    directory: ``rarrl_des.api.run_scenario`` writes one).

    ``eval_overrides`` (``--eval-set``) change only the evaluation worlds (``plan``).
    The rest as ``run_plan``.
    """
    plan = make_plan(scn, seeds, episodes, workers, eval_overrides)
    return run_plan(plan, progress=progress, store_dir=store_dir, record=record,
                    requests=requests, train_backend=train_backend, train_address=train_address)


def run_plan(plan: RunPlan, *, progress: ProgressFactory | None = None,
             store_dir: Path | None = None, record: bool = False,
             requests: bool = False, train_backend: str = "process",
             train_address: str | None = None) -> Results:
    """Train what is missing, tune, evaluate and summarize a plan.

    ``progress(description, total)`` returns a callback advanced by episodes done.
    ``store_dir``: stream the episode records into this folder and combine them into its
    ``episodes.parquet`` (else they are kept in memory). ``record``: keep the designated
    episode of each policy (``Results.traces``). ``requests``: keep every test call's record
    (``Results.requests``; with ``store_dir`` streamed into its ``requests.parquet``).
    ``train_backend`` / ``train_address``: where the missing learned policies train
    (``prepare_learned``).
    """
    scn = plan.scenario
    prepare_learned(plan, progress, backend=train_backend, address=train_address)
    chosen = tune(plan, progress)
    sink = EpisodeSink(None if store_dir is None else store_dir / ".episode-parts")
    req_sink = (EpisodeSink(None if store_dir is None else store_dir / ".request-parts",
                            request_schema()) if requests else None)
    traces = evaluate(plan, chosen, sink, progress, record=record, request_sink=req_sink)
    # scipy (about 2 s): imported by the process that summarizes, not by every worker
    from ..metrics import summarize

    conds = list(plan.conditions)
    params = {(pp.label, c): describe_params(chosen[pp.label]) for pp in plan.policies for c in conds}
    tuned = {label: v for label, v in chosen.items() if v}
    if store_dir is None:
        episodes_df = sink.frame()
        summary = summarize(episodes_df, scn.reference_policy, params)
        res = Results(summary=summary, episodes=episodes_df, tuned=tuned, traces=traces)
        res.requests = req_sink.frame() if req_sink is not None else None
        return res
    path = store_dir / "episodes.parquet"
    sink.combine(path)
    summary = summarize(summary_frame(path), scn.reference_policy, params)
    res = Results(summary=summary, tuned=tuned, episodes_path=path, n_episodes=sink.n_rows,
                  n_steps=sink.n_steps, traces=traces)
    if req_sink is not None:
        req_sink.combine(store_dir / "requests.parquet")
    return res
