"""Policies x conditions x seeds x episodes -> episode records -> summary.

Every policy runs the same episodes (common random numbers): episode ``e`` of seed ``s`` in
split ``test`` has the same task instance and luck for every policy and every condition.
Tunable baselines (a list of ``k`` or ``threshold``) are tuned on ``validation`` seeds, on
the first (nominal) condition, by mean episode return, and then kept fixed across conditions
(as a deployed heuristic would be). Every reported number comes from ``test`` seeds.

Long runs stay bounded in memory: episodes run in jobs of at most ``MAX_JOB_EPISODES``; with a
run directory each job's records go straight to a parquet part in the temporary run folder,
the parts are combined into ``episodes.parquet`` at the end (one row group at a time) and the
summary reads back only the columns it needs. The run directory is all-or-nothing: any error
or Ctrl-C removes the temporary folder (``rundir.py``).
"""

from __future__ import annotations

import math
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import pandas as pd

from ._pool import imap_unordered
from .errors import CheckpointError, EpisodeError, UserError
from .policies.baselines import AlwaysDecider, FixedDecider, HeuristicDecider, NeverDecider
from .scenario import Scenario, condition_scenarios, world_config
from .sim.actions import ACTION_NAMES
from .sim.records import EpisodeRecord
from .sim.rng import episode_seed_key, episode_seed_sequence
from .sim.world import World

ProgressFn = Callable[[int], None]
Sink = Callable[[int, list[dict]], None]

#: Most episodes in one job. A job's records are held in memory until they are written (or
#: returned by a worker), so this bounds a run's memory whatever its size. Results do not
#: depend on it: every episode draws from its own seed (common random numbers).
MAX_JOB_EPISODES = 1000
#: Episode columns the summary never reads (left out when it reads the records back).
_NOT_SUMMARIZED = ("params", "split")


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


class Results:
    """What a run produces: per-episode records and the summary table.

    With a run directory the records live in ``episodes_path`` (``episodes.parquet``) and
    ``episodes`` reads the whole table back on first use; for a large run read only the
    columns needed: ``pd.read_parquet(res.episodes_path, columns=[...])``.
    """

    def __init__(self, summary: pd.DataFrame, episodes: pd.DataFrame | None = None,
                 tuned: dict[str, dict[str, Any]] | None = None, out_dir: Path | None = None,
                 *, episodes_path: Path | None = None, n_episodes: int | None = None,
                 n_steps: int | None = None) -> None:
        if episodes is None and episodes_path is None:
            raise ValueError("Results needs episodes or episodes_path")
        self.summary = summary
        self._episodes = episodes
        self.tuned = tuned or {}  # chosen parameters of tuned baselines
        self.out_dir = out_dir
        self.episodes_path = episodes_path
        self.n_episodes = len(episodes) if n_episodes is None and episodes is not None else n_episodes
        self.n_steps = (int(episodes["steps"].sum()) if n_steps is None and episodes is not None
                        else n_steps)

    @property
    def episodes(self) -> pd.DataFrame:
        """One row per robot and episode (read from ``episodes_path`` on first use)."""
        if self._episodes is None:
            self._episodes = pd.read_parquet(self.episodes_path)
        return self._episodes

    def __repr__(self) -> str:
        return (f"Results({len(self.summary)} summary rows, {self.n_episodes} episode rows, "
                f"out_dir={self.out_dir})")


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
        cached = _WORKER_CACHE["conds"] = (scn, dict(condition_scenarios(scn)))
    return cached[1]


def run_job(scn: Scenario, job: Job) -> list[dict[str, Any]]:
    """Run one batch of episodes and return one row per robot and episode.

    An unexpected exception inside an episode becomes an ``EpisodeError`` naming the
    scenario, policy, condition, split, seed and episode (``rarrl-des trace`` replays it);
    user errors (a bad checkpoint, say) pass through unchanged.
    """
    cond_scn = _condition_map(scn)[job.condition]
    pcfg = next(p for p in scn.policies if p.label == job.policy)
    variant = getattr(pcfg, "variant", "full")
    cfg = world_config(cond_scn, variant=variant)
    params = dict(job.params)
    described = describe_params(params)
    if _batched_eval(pcfg):
        return _run_job_batched(scn, job, pcfg, params, cfg, described)
    return _run_job_serial(scn, job, pcfg, params, cfg, described)


def _run_job_serial(scn: Scenario, job: Job, pcfg: Any, params: dict[str, Any], cfg: Any,
                    described: str) -> list[dict[str, Any]]:
    """``run_job``'s episodes one at a time."""
    rows = []
    for e in range(job.first_episode, job.first_episode + job.episodes):
        try:
            deciders = [make_decider(pcfg, params, scn) for _ in range(cfg.robots)]
            for d in deciders:
                d.reset(None)
            world = World(cfg, episode_seed_key(job.split, job.seed, e), deciders)
            recs = world.run()
        except UserError:
            raise
        except Exception as exc:
            raise EpisodeError(_episode_failure(scn, job, e, described, exc)) from exc
        for rec in recs:
            row = rec.as_dict()
            row.update(policy=job.policy, condition=job.condition, split=job.split,
                       seed=job.seed, episode=e, params=described)
            rows.append(row)
    return rows


#: Episodes a learned policy runs side by side (``policies.learned.run_batched``: one policy
#: forward per round for all of them). Results do not depend on it.
EVAL_BATCH = 64


def _batched_eval(pcfg: Any) -> bool:
    """Whether a job of this policy runs batched: deterministic learned policies."""
    return pcfg.is_learned and bool(getattr(pcfg, "deterministic", False))


def _run_job_batched(scn: Scenario, job: Job, pcfg: Any, params: dict[str, Any], cfg: Any,
                     described: str) -> list[dict[str, Any]]:
    """``run_job`` for a deterministic learned policy: the same rows, ``EVAL_BATCH`` episodes
    side by side (``run_batched``); a policy without a numpy actor (GRU) runs one by one."""
    from .policies.learned import run_batched

    episodes = range(job.first_episode, job.first_episode + job.episodes)
    first = job.first_episode
    try:
        policy = make_decider(pcfg, params, scn).policy
    except UserError:
        raise
    except Exception as exc:
        raise EpisodeError(_episode_failure(scn, job, first, described, exc)) from exc
    if getattr(policy, "fast_actor", None) is None or policy.fast_actor() is None:
        return _run_job_serial(scn, job, pcfg, params, cfg, described)

    def on_error(i: int, exc: Exception) -> None:
        if isinstance(exc, UserError):
            raise exc
        raise EpisodeError(_episode_failure(scn, job, first + i, described, exc)) from exc

    seeds = [episode_seed_key(job.split, job.seed, e) for e in episodes]
    rows = []
    for e, recs in zip(episodes, run_batched(cfg, seeds, policy, EVAL_BATCH, on_error),
                       strict=True):
        for rec in recs:
            row = rec.as_dict()
            row.update(policy=job.policy, condition=job.condition, split=job.split,
                       seed=job.seed, episode=e, params=described)
            rows.append(row)
    return rows


def _episode_failure(scn: Scenario, job: Job, episode: int, params: str, exc: Exception) -> str:
    text = " ".join(str(exc).split())
    if len(text) > 300:
        text = text[:297] + "..."
    return (f"{scn.source or scn.name}: episode failed: policy {job.policy!r}"
            + (f" ({params})" if params else "")
            + f", condition {job.condition!r}, split {job.split!r}, seed {job.seed}, "
            f"episode {episode}: {type(exc).__name__}" + (f": {text}" if text else ""))


def _run_jobs(scn: Scenario, jobs: list[Job], workers: int, progress: ProgressFn | None,
              sink: Sink) -> None:
    """Run jobs serially or in the process pool, handing each job's rows to ``sink(i, rows)``.

    Jobs may finish in any order; ``i`` is the job's index, so consumers keep job order
    (deterministic results). Only the rows of finished, not yet consumed jobs are in memory.
    """
    for i, rows in imap_unordered(run_job, [(scn, job) for job in jobs], workers):
        sink(i, rows)
        del rows
        if progress:
            progress(jobs[i].episodes)


def _split_episodes(n: int, parts: int, max_size: int | None = None) -> list[tuple[int, int]]:
    """``(first, count)`` chunks covering ``range(n)``: ``parts`` of them, at most ``max_size`` each."""
    size = max(1, math.ceil(n / parts))
    if max_size is not None:
        size = min(size, max(1, max_size))
    return [(i, min(size, n - i)) for i in range(0, n, size)]


# --- episode records: in memory, or streamed to parquet parts ----------------------------

_ARROW_TYPES = {"int": "int64", "float": "float64", "bool": "bool_", "str": "string"}


def _episode_schema(row: dict[str, Any]):
    """The arrow schema of episode rows: typed from ``EpisodeRecord`` (so a float column that
    happens to hold whole numbers in one job stays float), other columns inferred."""
    import pyarrow as pa

    declared = {}
    for f in fields(EpisodeRecord):
        name = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", "")
        if name in _ARROW_TYPES:
            declared[f.name] = getattr(pa, _ARROW_TYPES[name])()
    declared.update(policy=pa.string(), condition=pa.string(), split=pa.string(),
                    seed=pa.int64(), episode=pa.int64(), params=pa.string())
    inferred = pa.Table.from_pylist([row]).schema
    return pa.schema([(k, declared.get(k, inferred.field(k).type)) for k in row])


class _EpisodeSink:
    """Collects each job's episode rows as an arrow table: in memory, or as a parquet part
    in ``parts_dir`` (written to a temporary name and renamed: a part is whole or absent)."""

    def __init__(self, parts_dir: Path | None = None) -> None:
        self.parts_dir = parts_dir
        self.schema = None
        self.tables: dict[int, Any] = {}
        self.parts: dict[int, Path] = {}
        self.n_rows = 0
        self.n_steps = 0
        if parts_dir is not None:
            parts_dir.mkdir(parents=True, exist_ok=True)

    def __call__(self, i: int, rows: list[dict]) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        if not rows:
            return
        if self.schema is None:
            self.schema = _episode_schema(rows[0])
        table = pa.Table.from_pylist(rows, schema=self.schema)
        self.n_rows += table.num_rows
        self.n_steps += sum(int(r["steps"]) for r in rows)
        if self.parts_dir is None:
            self.tables[i] = table
            return
        path = self.parts_dir / f"part-{i:06d}.parquet"
        tmp = path.with_name(path.name + ".tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, path)
        self.parts[i] = path

    def frame(self) -> pd.DataFrame:
        """All rows in job order (in-memory sink)."""
        import pyarrow as pa

        return pa.concat_tables([self.tables[i] for i in sorted(self.tables)]).to_pandas()

    def combine(self, target: Path) -> None:
        """Concatenate the parts, in job order, into ``target`` (one part in memory at a time)."""
        import pyarrow.parquet as pq

        writer = pq.ParquetWriter(target, self.schema)
        try:
            for i in sorted(self.parts):
                writer.write_table(pq.read_table(self.parts[i], schema=self.schema))
        finally:
            writer.close()
        shutil.rmtree(self.parts_dir, ignore_errors=True)


def _summary_frame(path: Path) -> pd.DataFrame:
    """The episode columns the summary reads, from ``episodes.parquet``."""
    import pyarrow.parquet as pq

    names = pq.ParquetFile(path).schema_arrow.names
    return pd.read_parquet(path, columns=[c for c in names if c not in _NOT_SUMMARIZED])


def plan(scn: Scenario) -> tuple[list[tuple[str, Any, list[dict]]], list[str]]:
    """The policies with their candidate parameters, and the condition names of a run."""
    conds = [name for name, _ in condition_scenarios(scn)]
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
    With ``out_dir`` the run directory is written atomically: its temporary folder is made
    (and checked to be writable) before anything runs, episode records stream into it, and
    it is renamed into place at the end; on any error or Ctrl-C it is removed, so the run
    directory either does not exist or is complete. See ``rarrl_des.report`` for its contents.
    """
    tmp: Path | None = None
    if out_dir is not None:  # refuse an existing or unwritable run directory before running
        from .rundir import prepare_out_dir

        tmp = prepare_out_dir(Path(out_dir), overwrite)
    try:
        results = _run_scenario(scn, tmp, seeds=seeds, episodes=episodes, workers=workers,
                                progress=progress)
        if tmp is not None:
            from .rundir import write_run_dir

            ev = scn.evaluation
            results.out_dir = write_run_dir(
                scn, results, Path(out_dir), overwrite=overwrite, command=command,
                seeds=seeds or ev.seeds, episodes=episodes or ev.episodes, tmp=tmp)
            results.episodes_path = results.out_dir / "episodes.parquet"
    except BaseException:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        raise
    return results


def _check_checkpoints(scn: Scenario) -> None:
    """Load every checkpoint a scenario names, before any episode runs: a missing, corrupt or
    misfitting file is one error naming the scenario file and the policy entry."""
    from .policies.learned import make_learned_decider

    for i, p in enumerate(scn.policies):
        if p.is_learned and p.checkpoint:
            try:
                make_learned_decider(p, scn)
            except CheckpointError as e:
                raise CheckpointError(f"{scn.source or '<scenario>'}: policies[{i}].checkpoint "
                                      f"({p.label}): {e}") from None


def _run_scenario(scn: Scenario, tmp: Path | None, *, seeds: int | None, episodes: int | None,
                  workers: int | None, progress: Callable[[str, int], ProgressFn] | None) -> Results:
    ev = scn.evaluation
    seeds = seeds or ev.seeds
    episodes = episodes or ev.episodes
    workers = workers or ev.workers
    tuning, conds = plan(scn)
    nominal = conds[0]
    # Build every world once before running anything: what only the models can check (a
    # latency trace, a p95 beyond any lognormal) fails now, not in the middle of the run.
    for _name, cs in condition_scenarios(scn):
        for p in cs.policies:
            world_config(cs, variant=getattr(p, "variant", "full"))

    # 0. Learned policies: load their checkpoints, or train them once (cached).
    if any(p.is_learned for p in scn.policies):
        from .policies.learned import ensure_trained

        _check_checkpoints(scn)
        ensure_trained(scn, progress)

    # 1. Tune on validation seeds (nominal condition), by mean episode return. Only each
    #    episode's return is kept, in job order.
    tune_jobs: list[Job] = []
    for label, _p, grid in tuning:
        if len(grid) > 1:
            for cand in grid:
                for s in range(ev.validation_seeds):
                    for first, count in _split_episodes(ev.validation_episodes, max(1, workers),
                                                        MAX_JOB_EPISODES):
                        tune_jobs.append(Job(nominal, label, tuple(cand.items()), "validation",
                                             ev.base_seed + s, count, first))
    chosen: dict[str, dict[str, Any]] = {label: grid[0] for label, _p, grid in tuning}
    if tune_jobs:
        total = sum(j.episodes for j in tune_jobs)
        cb = progress("tuning on validation seeds", total) if progress else None
        returns_of: dict[int, list[float]] = {}

        def keep_returns(i: int, rows: list[dict]) -> None:
            returns_of[i] = [r["return_"] for r in rows]

        _run_jobs(scn, tune_jobs, workers, cb, keep_returns)
        for label, _p, grid in tuning:
            if len(grid) > 1:
                means = []
                for c in grid:
                    key = tuple(c.items())
                    vals = [v for i, j in enumerate(tune_jobs)
                            if j.policy == label and j.params == key for v in returns_of[i]]
                    means.append(pd.Series(vals, dtype=float).mean())
                chosen[label] = grid[max(range(len(grid)), key=lambda i: (means[i], -i))]

    # 2. Evaluate on test seeds, every condition.
    jobs: list[Job] = []
    chunks = _split_episodes(episodes, max(1, workers), MAX_JOB_EPISODES)
    for cond in conds:
        for label, _p, _grid in tuning:
            for s in range(seeds):
                for first, count in chunks:
                    jobs.append(Job(cond, label, tuple(chosen[label].items()), "test",
                                    ev.base_seed + s, count, first))
    total = sum(j.episodes for j in jobs)
    cb = progress("evaluating on test seeds", total) if progress else None
    sink = _EpisodeSink(None if tmp is None else tmp / ".episode-parts")
    _run_jobs(scn, jobs, workers, cb, sink)
    from .metrics import summarize

    params = {(label, c): describe_params(chosen[label]) for label, _p, _g in tuning for c in conds}
    tuned = {label: v for label, v in chosen.items() if v}
    if tmp is None:
        episodes_df = sink.frame()
        summary = summarize(episodes_df, scn.reference_policy, params)
        return Results(summary=summary, episodes=episodes_df, tuned=tuned)
    path = tmp / "episodes.parquet"
    sink.combine(path)
    summary = summarize(_summary_frame(path), scn.reference_policy, params)
    return Results(summary=summary, tuned=tuned, episodes_path=path,
                   n_episodes=sink.n_rows, n_steps=sink.n_steps)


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
    conds = dict(condition_scenarios(scn))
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
