"""Running a plan: tune baselines on validation seeds, evaluate every policy on test seeds.

Tunable baselines (a list of ``k`` or ``threshold``) are tuned on ``validation`` seeds, on the
first (nominal) condition, by mean episode return, and then kept fixed across conditions (as
a deployed heuristic would be). Every reported number comes from ``test`` seeds.

Jobs run serially or in the process pool (``_pool``). Episodes run one at a time, except those
of a deterministic learned policy, which run ``EVAL_BATCH`` side by side
(``policies.learned.run_batched``: one policy forward per round for all of them). Neither
choice changes a record.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import pandas as pd

from .._pool import imap_unordered
from ..errors import CheckpointError, EpisodeError, UserError
from ..policies.factory import describe_params, make_decider
from ..policies.learned import run_batched
from ..policies.stage_rule import (
    Table,
    coordinate_search,
    search_budget,
    table_from_params,
    table_params,
)
from ..rl.cache import ProgressFactory, ensure_trained, learned_policy
from ..scenario import Scenario
from ..sim.actions import ACTION_NAMES
from ..sim.config import WorldConfig
from ..sim.records import EpisodeRecord
from ..sim.rng import episode_seed_key
from ..sim.tasks import TASKS
from ..sim.world import World
from .plan import (
    MAX_JOB_EPISODES,
    Job,
    PolicyPlan,
    RunPlan,
    evaluation_jobs,
    make_plan,
    split_episodes,
    tuning_jobs,
)
from .store import EpisodeSink, Results, summary_frame
from .trace import EpisodeTrace, recorded_steps

__all__ = ["EVAL_BATCH", "JobResult", "evaluate", "prepare_learned", "run_job", "run_jobs",
           "run_scenario", "tune", "tune_stage_rules"]

ProgressFn = Callable[[int], None]
Sink = Callable[[int, list[dict]], None]

#: Episodes a deterministic learned policy runs side by side. Results do not depend on it.
EVAL_BATCH = 64

#: The plan of the run this process works for (a worker receives it with every job).
_PROCESS: dict[str, RunPlan] = {}


class JobResult(NamedTuple):
    """A job's rows (one per robot and episode) and, for a ``record`` job, its first episode."""

    rows: list[dict[str, Any]]
    trace: EpisodeTrace | None = None


def process_plan(plan: RunPlan) -> RunPlan:
    """The copy of ``plan`` this process keeps, with the world configs it has built."""
    kept = _PROCESS.get("plan")
    if kept is not None and kept.key == plan.key:
        return kept
    _PROCESS["plan"] = plan
    return plan


class _JobRun:
    """One job's episodes: the world config, the deciders, the rows, the errors."""

    def __init__(self, plan: RunPlan, job: Job) -> None:
        self.plan, self.job = plan, job
        self.pp: PolicyPlan = plan.policy(job.policy)
        self.cfg: WorldConfig = plan.world(job.condition, self.pp.variant)
        self.params = dict(job.params)
        self.described = describe_params(self.params)
        self._trained: Any = None

    def trained(self) -> Any:
        """The learned policy of the job (loaded once per process), or None."""
        if self._trained is None and self.pp.cfg.is_learned:
            plan, pp = self.plan, self.pp
            self._trained = learned_policy(pp.cfg, plan.scenario, path=plan.checkpoints[pp.label],
                                           feature_names=plan.feature_names(pp))
        return self._trained

    def failure(self, episode: int, exc: Exception) -> EpisodeError:
        """An unexpected exception in an episode, naming where it happened."""
        scn, job, params = self.plan.scenario, self.job, self.described
        text = " ".join(str(exc).split())
        if len(text) > 300:
            text = text[:297] + "..."
        return EpisodeError(
            f"{scn.source or scn.name}: episode failed: policy {job.policy!r}"
            + (f" ({params})" if params else "")
            + f", condition {job.condition!r}, split {job.split!r}, seed {job.seed}, "
            f"episode {episode}: {type(exc).__name__}" + (f": {text}" if text else ""))

    def rows(self, episode: int, recs: list[EpisodeRecord]) -> list[dict[str, Any]]:
        job = self.job
        out = []
        for rec in recs:
            row = rec.as_dict()
            row.update(policy=job.policy, condition=job.condition, split=job.split,
                       seed=job.seed, episode=episode, params=self.described)
            out.append(row)
        return out

    def serial(self, episodes: range, record: int | None = None) -> JobResult:
        """Episodes one at a time; ``record``: the episode whose event log is kept."""
        job, rows, trace = self.job, [], None
        for e in episodes:
            try:
                deciders = [make_decider(self.pp.cfg, self.params, self.trained())
                            for _ in range(self.cfg.robots)]
                for d in deciders:
                    d.reset(None)
                world = World(self.cfg, episode_seed_key(job.split, job.seed, e), deciders,
                              record_steps=e == record)
                recs = world.run()
            except UserError:
                raise
            except Exception as exc:
                raise self.failure(e, exc) from exc
            if e == record:
                trace = EpisodeTrace(job.policy, job.condition, job.split, job.seed, e, recs,
                                     recorded_steps(world))
            rows += self.rows(e, recs)
        return JobResult(rows, trace)

    def batched(self, episodes: range) -> list[dict[str, Any]]:
        """Episodes ``EVAL_BATCH`` side by side (a deterministic policy with a numpy actor)."""
        job = self.job

        def on_error(i: int, exc: Exception) -> None:
            if isinstance(exc, UserError):
                raise exc
            raise self.failure(episodes[i], exc) from exc

        seeds = [episode_seed_key(job.split, job.seed, e) for e in episodes]
        rows = []
        for e, recs in zip(episodes, run_batched(self.cfg, seeds, self.trained(), batch=EVAL_BATCH,
                                                 on_error=on_error), strict=True):
            rows += self.rows(e, recs)
        return rows

    def run(self) -> JobResult:
        job = self.job
        episodes = range(job.first_episode, job.first_episode + job.episodes)
        record = job.first_episode if job.record else None
        if not (self.pp.cfg.is_learned and getattr(self.pp.cfg, "deterministic", False)):
            return self.serial(episodes, record)
        try:
            policy = self.trained()
        except UserError:
            raise
        except Exception as exc:
            raise self.failure(job.first_episode, exc) from exc
        if getattr(policy, "fast_actor", None) is None or policy.fast_actor() is None:
            return self.serial(episodes, record)  # a GRU encoder: one by one
        if record is None:
            return JobResult(self.batched(episodes))
        # The recorded episode alone, then the rest side by side: the same records.
        first = self.serial(episodes[:1], record)
        return JobResult(first.rows + self.batched(episodes[1:]), first.trace)


def run_job(plan: RunPlan, job: Job) -> JobResult:
    """Run one batch of episodes: one row per robot and episode (and the recorded episode).

    An unexpected exception inside an episode becomes an ``EpisodeError`` naming the
    scenario, policy, condition, split, seed and episode (``rarrl-des trace`` replays it);
    user errors (a bad checkpoint, say) pass through unchanged.
    """
    return _JobRun(process_plan(plan), job).run()


def run_jobs(plan: RunPlan, jobs: list[Job], progress: ProgressFn | None, sink: Sink,
             traces: dict[str, EpisodeTrace] | None = None) -> None:
    """Run jobs serially or in the process pool, handing each job's rows to ``sink(i, rows)``
    and its recorded episode to ``traces`` (by policy).

    Jobs may finish in any order; ``i`` is the job's index, so consumers keep job order
    (deterministic results). Only the rows of finished, not yet consumed jobs are in memory.
    """
    for i, res in imap_unordered(run_job, [(plan, job) for job in jobs], plan.workers):
        sink(i, res.rows)
        if res.trace is not None and traces is not None:
            traces[res.trace.policy] = res.trace
        del res
        if progress:
            progress(jobs[i].episodes)


def prepare_learned(plan: RunPlan, progress: ProgressFactory | None = None) -> None:
    """Load every checkpoint the scenario names (a missing, corrupt or misfitting file is one
    error naming the scenario file and the policy entry), then train the missing policies."""
    scn = plan.scenario
    if not any(pp.cfg.is_learned for pp in plan.policies):
        return
    for i, pp in enumerate(plan.policies):
        if pp.cfg.is_learned and pp.cfg.checkpoint:
            try:
                learned_policy(pp.cfg, scn, path=plan.checkpoints[pp.label],
                               feature_names=plan.feature_names(pp))
            except CheckpointError as e:
                raise CheckpointError(f"{scn.source or '<scenario>'}: policies[{i}].checkpoint "
                                      f"({pp.label}): {e}") from None
    ensure_trained(scn, progress, nominal=plan.conditions[plan.nominal])


def tune(plan: RunPlan, progress: ProgressFactory | None = None) -> dict[str, dict[str, Any]]:
    """The chosen parameters of every policy: the best mean validation return of its
    candidates (the first of equals); a policy with one candidate keeps it."""
    chosen = {pp.label: pp.grid[0] for pp in plan.policies}
    chosen.update(tune_stage_rules(plan, progress))
    jobs = tuning_jobs(plan)
    if not jobs:
        return chosen
    cb = progress("tuning on validation seeds", sum(j.episodes for j in jobs)) if progress else None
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
                     ) -> dict[str, dict[str, str]]:
    """The table of every stage rule without a written one: ``coordinate_search`` over its
    ``actions`` by mean validation return on the nominal condition (the same validation
    episodes as the other baselines, so common random numbers make the search deterministic)."""
    ev = plan.scenario.evaluation
    stages = TASKS[plan.world(plan.nominal).task_kind].STAGES
    chunks = split_episodes(ev.validation_episodes, max(1, plan.workers), MAX_JOB_EPISODES)
    chosen: dict[str, dict[str, str]] = {}
    for i, pp in enumerate(plan.policies):
        if pp.cfg.kind != "stage_rule":
            continue
        where = f"{plan.scenario.source or '<scenario>'}: policies[{i}].table"
        try:
            start = table_from_params(stages, pp.grid[0])
        except ValueError as e:
            raise UserError(f"{where}: {e}") from None
        if pp.cfg.table is not None:
            chosen[pp.label] = table_params(stages, start)
            continue
        candidates = [ACTION_NAMES.index(a) for a in pp.cfg.actions]
        most = search_budget(len(stages), len(candidates), pp.cfg.max_sweeps)
        cb = (progress(f"tuning {pp.label} on validation seeds (at most {most} tables)",
                       most * ev.validation_seeds * ev.validation_episodes) if progress else None)

        def score(tables: list[Table], pp: PolicyPlan = pp, cb=cb) -> list[float]:
            params = [tuple(table_params(stages, t).items()) for t in tables]
            jobs = [Job(plan.nominal, pp.label, p, "validation", ev.base_seed + s, n, first)
                    for p in params for s in range(ev.validation_seeds) for first, n in chunks]
            sums = [0.0] * len(tables)
            counts = [0] * len(tables)
            per_table = len(jobs) // len(tables)

            def add(j: int, rows: list[dict]) -> None:
                sums[j // per_table] += sum(r["return_"] for r in rows)
                counts[j // per_table] += len(rows)

            run_jobs(plan, jobs, cb, add)
            return [total / n for total, n in zip(sums, counts, strict=True)]

        found = coordinate_search(len(stages), candidates, score, max_sweeps=pp.cfg.max_sweeps)
        if cb is not None:  # the search stopped before its budget: the bar ends full
            cb((most - found.evaluations) * ev.validation_seeds * ev.validation_episodes)
        chosen[pp.label] = table_params(stages, found.table)
    return chosen


def evaluate(plan: RunPlan, chosen: dict[str, dict[str, Any]], sink: Sink,
             progress: ProgressFactory | None = None, *, record: bool = False
             ) -> dict[str, EpisodeTrace]:
    """Every policy on the test seeds of every condition; returns the recorded episodes."""
    jobs = evaluation_jobs(plan, chosen, record=record)
    cb = progress("evaluating on test seeds", sum(j.episodes for j in jobs)) if progress else None
    traces: dict[str, EpisodeTrace] = {}
    run_jobs(plan, jobs, cb, sink, traces)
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
) -> Results:
    """Run every policy x condition x seed x episode of ``scn`` and summarize (no run
    directory: ``rarrl_des.api.run_scenario`` writes one).

    ``progress(description, total)`` returns a callback advanced by episodes done.
    ``store_dir``: stream the episode records into this folder and combine them into its
    ``episodes.parquet`` (else they are kept in memory). ``record``: keep the designated
    episode of each policy (``Results.traces``).
    """
    plan = make_plan(scn, seeds, episodes, workers)
    prepare_learned(plan, progress)
    chosen = tune(plan, progress)
    sink = EpisodeSink(None if store_dir is None else store_dir / ".episode-parts")
    traces = evaluate(plan, chosen, sink, progress, record=record)
    # scipy (about 2 s): imported by the process that summarizes, not by every worker
    from ..metrics import summarize

    conds = list(plan.conditions)
    params = {(pp.label, c): describe_params(chosen[pp.label]) for pp in plan.policies for c in conds}
    tuned = {label: v for label, v in chosen.items() if v}
    if store_dir is None:
        episodes_df = sink.frame()
        summary = summarize(episodes_df, scn.reference_policy, params)
        return Results(summary=summary, episodes=episodes_df, tuned=tuned, traces=traces)
    path = store_dir / "episodes.parquet"
    sink.combine(path)
    summary = summarize(summary_frame(path), scn.reference_policy, params)
    return Results(summary=summary, tuned=tuned, episodes_path=path, n_episodes=sink.n_rows,
                   n_steps=sink.n_steps, traces=traces)
