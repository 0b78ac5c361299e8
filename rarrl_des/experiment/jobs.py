"""One job's episodes: serially, or side by side for a deterministic learned policy.

A job (``plan.Job``) is a batch of episodes of one policy in one condition and split. Its
episodes run one at a time, except those of a deterministic learned policy, which run
``eval_batch()`` side by side (``policies.learned.run_batched``: one policy forward per round for
all of them). Neither choice changes a record; both keep each LLM call's record when the job
asks for them (``requests.parquet``).
"""

from __future__ import annotations

from typing import Any, NamedTuple

from ..errors import EpisodeError, UserError
from ..policies.factory import describe_params, make_decider
from ..policies.learned import run_batched
from ..rl.cache import learned_policy
from ..rl.networks import kernel_choices
from ..sim.config import WorldConfig
from ..sim.records import EpisodeRecord
from ..sim.rng import episode_seed_key
from ..sim.world import World
from .plan import Job, PolicyPlan, RunPlan
from .trace import EpisodeTrace, recorded_steps

__all__ = ["EVAL_BATCH", "JobResult", "process_plan", "run_job"]

#: Episodes a deterministic learned policy runs side by side: the default of the ``eval_batch``
#: kernel (``rl.kernels``: measured per machine). Results do not depend on it.
EVAL_BATCH = 64


def eval_batch() -> int:
    """Episodes side by side in batched evaluation on this machine (the ``eval_batch`` kernel)."""
    return int(kernel_choices()["eval_batch"])


#: The plan of the run this process works for (a worker receives it with every job).
_PROCESS: dict[str, RunPlan] = {}


class JobResult(NamedTuple):
    """A job's rows (one per robot and episode) and, for a ``record`` job, its first episode."""

    rows: list[dict[str, Any]]
    trace: EpisodeTrace | None = None
    requests: list[dict[str, Any]] | None = None  # a ``requests`` job: one row per LLM call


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
            seed = self.job.train_seed if self.job.train_seed >= 0 else pp.cfg.train_seed
            path = plan.checkpoints[(pp.label, seed)]  # (a Job built by hand: the first seed)
            self._trained = learned_policy(pp.cfg, plan.scenario, path=path,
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
                       seed=job.seed, episode=episode, params=self.described,
                       train_seed=job.train_seed)
            out.append(row)
        return out

    def serial(self, episodes: range, record: int | None = None) -> JobResult:
        """Episodes one at a time; ``record``: the episode whose event log is kept."""
        job, rows, trace = self.job, [], None
        requests: list[dict[str, Any]] | None = [] if job.requests else None
        for e in episodes:
            try:
                deciders = [make_decider(self.pp.cfg, self.params, self.trained())
                            for _ in range(self.cfg.robots)]
                for d in deciders:
                    d.reset(None)
                world = World(self.cfg, episode_seed_key(job.split, job.seed, e), deciders,
                              record_steps=e == record, record_requests=job.requests)
                recs = world.run()
            except UserError:
                raise
            except Exception as exc:
                raise self.failure(e, exc) from exc
            if e == record:
                trace = EpisodeTrace(job.policy, job.condition, job.split, job.seed, e, recs,
                                     recorded_steps(world), self.cfg.deadline_s)
            rows += self.rows(e, recs)
            if requests is not None:
                requests += self.request_rows(e, world.request_rows())
        return JobResult(rows, trace, requests)

    def request_rows(self, episode: int, calls: list[dict[str, Any]]) -> list[dict[str, Any]]:
        """An episode's LLM call records with the job's columns first."""
        job = self.job
        keys = dict(policy=job.policy, condition=job.condition, split=job.split, seed=job.seed,
                    episode=episode, train_seed=job.train_seed)
        return [{**keys, **r} for r in calls]

    def batched(self, episodes: range) -> JobResult:
        """Episodes ``eval_batch()`` side by side (a deterministic policy with a numpy actor)."""
        job = self.job
        calls: list[list[dict[str, Any]]] | None = [] if job.requests else None

        def on_error(i: int, exc: Exception) -> None:
            if isinstance(exc, UserError):
                raise exc
            raise self.failure(episodes[i], exc) from exc

        seeds = [episode_seed_key(job.split, job.seed, e) for e in episodes]
        rows: list[dict[str, Any]] = []
        for e, recs in zip(episodes, run_batched(self.cfg, seeds, self.trained(), batch=eval_batch(),
                                                 on_error=on_error, requests=calls), strict=True):
            rows += self.rows(e, recs)
        if calls is None:
            return JobResult(rows)
        return JobResult(rows, None, [r for e, c in zip(episodes, calls, strict=True)
                                      for r in self.request_rows(e, c)])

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
            return self.batched(episodes)
        # The recorded episode alone, then the rest side by side: the same records.
        first, rest = self.serial(episodes[:1], record), self.batched(episodes[1:])
        requests = None if first.requests is None else first.requests + (rest.requests or [])
        return JobResult(first.rows + rest.rows, first.trace, requests)


def run_job(plan: RunPlan, job: Job) -> JobResult:
    """Run one batch of episodes: one row per robot and episode (and the recorded episode).

    An unexpected exception inside an episode becomes an ``EpisodeError`` naming the
    scenario, policy, condition, split, seed and episode (``rarrl-des trace`` replays it);
    user errors (a bad checkpoint, say) pass through unchanged.
    """
    return _JobRun(process_plan(plan), job).run()
