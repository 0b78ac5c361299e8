"""What a run does, resolved once: conditions, policies and their candidates, jobs.

A ``RunPlan`` resolves the scenario's conditions once (``condition_scenarios``: a deep copy and
a validation each) and builds each world config once per (condition, variant), however many
policies, seeds and jobs use it. A ``WorldConfig`` holds a closure and does not pickle: a
worker process gets the plan without its configs and builds each one it needs once
(``run.process_plan`` keeps the plan of the current run per process).

Every policy runs the same episodes (common random numbers): episode ``e`` of seed ``s`` in
split ``test`` has the same task instance and luck for every policy and every condition.
"""

from __future__ import annotations

import math
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..policies.factory import tunable_grid
from ..rl.cache import checkpoint_for
from ..scenario import PolicyCfg, Scenario, condition_scenarios, world_config
from ..sim.config import WorldConfig

__all__ = ["MAX_JOB_EPISODES", "Job", "PolicyPlan", "RunPlan", "evaluation_jobs", "make_plan",
           "split_episodes", "tuning_jobs"]

#: Most episodes in one job. A job's records are held in memory until they are written (or
#: returned by a worker), so this bounds a run's memory whatever its size. Results do not
#: depend on it: every episode draws from its own seed (common random numbers).
MAX_JOB_EPISODES = 1000


@dataclass(frozen=True)
class Job:
    """A batch of episodes: one condition, one policy (with fixed parameters), one seed.

    ``record``: keep the event log of the job's first episode (a designated episode whose
    timeline the report draws); it changes no result.
    """

    condition: str
    policy: str
    params: tuple[tuple[str, Any], ...]
    split: str
    seed: int
    episodes: int
    first_episode: int = 0
    record: bool = False
    requests: bool = False  # keep every LLM call's record (requests.parquet)


@dataclass(frozen=True)
class PolicyPlan:
    """A policy entry of the run: its label, its entry, its candidate parameter sets."""

    label: str
    cfg: PolicyCfg
    grid: list[dict[str, Any]]

    @property
    def variant(self) -> str:
        return getattr(self.cfg, "variant", "full")


@dataclass
class RunPlan:
    """A run's scenario, conditions (resolved once), policies, sizes and world configs.

    ``checkpoints``: the checkpoint of each learned policy, by label (trained on demand by
    ``rl.cache.ensure_trained`` before anything runs).
    """

    scenario: Scenario
    conditions: dict[str, Scenario]
    policies: list[PolicyPlan]
    seeds: int
    episodes: int
    workers: int
    checkpoints: dict[str, Path]
    key: str = field(default_factory=lambda: uuid.uuid4().hex)
    _worlds: dict[tuple[str, str], WorldConfig] = field(default_factory=dict, repr=False)

    @property
    def nominal(self) -> str:
        """The first condition: tuning and training happen on it."""
        return next(iter(self.conditions))

    def policy(self, label: str) -> PolicyPlan:
        return next(p for p in self.policies if p.label == label)

    def world(self, condition: str, variant: str = "full") -> WorldConfig:
        """The world config of a condition and variant, built once per process."""
        key = (condition, variant)
        cfg = self._worlds.get(key)
        if cfg is None:
            cfg = self._worlds[key] = world_config(self.conditions[condition], variant=variant)
        return cfg

    def feature_names(self, pp: PolicyPlan) -> list[str]:
        """The observation a learned policy sees (its variant on the nominal world)."""
        return self.world(self.nominal, pp.variant).feature_names()

    def __getstate__(self) -> dict[str, Any]:
        # A WorldConfig holds a closure: the receiving process builds its own.
        return {**self.__dict__, "_worlds": {}}


def make_plan(scn: Scenario, seeds: int | None = None, episodes: int | None = None,
              workers: int | None = None) -> RunPlan:
    """The plan of a run of ``scn`` (sizes default to its ``evaluation`` block).

    Every world is built before anything runs: what only the models can check (a latency
    trace, a p95 beyond any lognormal) fails now, not in the middle of the run.
    """
    ev = scn.evaluation
    conditions = dict(condition_scenarios(scn))
    nominal = next(iter(conditions.values()))
    plan = RunPlan(
        scenario=scn, conditions=conditions,
        policies=[PolicyPlan(p.label, p, tunable_grid(p)) for p in scn.policies],
        seeds=seeds or ev.seeds, episodes=episodes or ev.episodes, workers=workers or ev.workers,
        checkpoints={p.label: checkpoint_for(p, scn, nominal=nominal)
                     for p in scn.policies if p.is_learned},
    )
    for name, cs in conditions.items():
        for p in cs.policies:
            plan.world(name, getattr(p, "variant", "full"))
    return plan


def split_episodes(n: int, parts: int, max_size: int | None = None) -> list[tuple[int, int]]:
    """``(first, count)`` chunks covering ``range(n)``: ``parts`` of them, at most ``max_size`` each."""
    size = max(1, math.ceil(n / parts))
    if max_size is not None:
        size = min(size, max(1, max_size))
    return [(i, min(size, n - i)) for i in range(0, n, size)]


def tuning_jobs(plan: RunPlan) -> list[Job]:
    """The validation episodes of every candidate of every tunable policy (nominal condition)."""
    ev = plan.scenario.evaluation
    chunks = split_episodes(ev.validation_episodes, max(1, plan.workers), MAX_JOB_EPISODES)
    return [Job(plan.nominal, pp.label, tuple(cand.items()), "validation", ev.base_seed + s,
                count, first)
            for pp in plan.policies if len(pp.grid) > 1
            for cand in pp.grid
            for s in range(ev.validation_seeds)
            for first, count in chunks]


def evaluation_jobs(plan: RunPlan, chosen: dict[str, dict[str, Any]], *,
                    record: bool = False) -> list[Job]:
    """The test episodes of every policy (with its chosen parameters) in every condition.

    ``record``: keep the event log of one designated episode per policy: the last condition,
    the first test seed, episode 0 (the report's timeline).
    """
    base = plan.scenario.evaluation.base_seed
    last = list(plan.conditions)[-1]
    chunks = split_episodes(plan.episodes, max(1, plan.workers), MAX_JOB_EPISODES)
    return [Job(cond, pp.label, tuple(chosen[pp.label].items()), "test", base + s, count, first,
                record=record and cond == last and s == 0 and first == 0)
            for cond in plan.conditions
            for pp in plan.policies
            for s in range(plan.seeds)
            for first, count in chunks]
