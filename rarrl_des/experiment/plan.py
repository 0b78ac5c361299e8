"""What a run does, resolved once: conditions, policies and their candidates, jobs.

A ``RunPlan`` resolves the scenario's conditions once (``condition_scenarios``: a deep copy and
a validation each) and builds each world config once per (condition, variant), however many
policies, seeds and jobs use it. A ``WorldConfig`` holds a closure and does not pickle: a
worker process gets the plan without its configs and builds each one it needs once
(``run.process_plan`` keeps the plan of the current run per process).

Every policy runs the same episodes (common random numbers): episode ``e`` of seed ``s`` in
split ``test`` has the same task instance and luck for every policy and every condition.

With evaluation overrides (``--eval-set``) the scenario is the world the learned policies are
trained in and the baselines tuned in, and the conditions are the evaluation worlds (the
scenario with the overrides applied): a what-if on a deployed policy does not retrain it.
Job lists are generators: a run of 10^8 seeds costs no memory before its first episode.
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .._pool import cap_workers
from ..errors import ScenarioError, UserError
from ..policies.factory import tunable_grid
from ..policies.stage_rule import MAX_EXHAUSTIVE_TABLES, exhaustive_size, search_budget
from ..rl.cache import train_seeds_of, training_jobs
from ..scenario import (
    PolicyCfg,
    Scenario,
    condition_scenarios,
    nominal_scenario,
    parse_override,
    randomize_grid,
    with_overrides,
    world_config,
)
from ..scenario.policy_schema import RANDOMIZE_POINTS
from ..sim.config import WorldConfig
from ..sim.tasks import TASKS

__all__ = ["MAX_JOB_EPISODES", "RULE_KINDS", "TUNING", "Job", "PolicyPlan", "RunPlan", "count_jobs",
           "evaluation_jobs", "make_plan", "search_tables", "split_episodes", "tuning_jobs"]

#: The name of the tuning world in a plan with evaluation overrides (the scenario's nominal
#: world before ``--eval-set``); never a condition of the results.
TUNING = "(tuning world)"

#: The kinds of the rules of stage tables (tuned by ``experiment.tune_rules``).
RULE_KINDS = ("stage_rule", "switched_rule")

#: Most episodes in one job. A job's records are held in memory until they are written (or
#: returned by a worker), so this bounds a run's memory whatever its size. Results do not
#: depend on it: every episode draws from its own seed (common random numbers).
MAX_JOB_EPISODES = 1000


@dataclass(frozen=True)
class Job:
    """A batch of episodes: one condition, one policy (with fixed parameters), one seed.

    ``record``: keep the event log of the job's first episode (a designated episode whose
    timeline the report draws); it changes no result. ``train_seed``: the training seed of a
    learned policy's checkpoint (-1 for a baseline).
    """

    condition: str
    policy: str
    params: tuple[tuple[str, Any], ...]
    split: str
    seed: int
    episodes: int
    first_episode: int = 0
    record: bool = False
    train_seed: int = -1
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

    ``checkpoints``: the checkpoint of each learned policy and training seed, by (label,
    train_seed) (trained on demand by ``rl.cache.ensure_trained`` before anything runs).
    ``tuning``: the scenario's nominal world when evaluation overrides make it differ from the
    first condition (tuning and training happen there); ``eval_overrides``: those overrides;
    ``workers_note``: why fewer workers than asked are used.
    """

    scenario: Scenario
    conditions: dict[str, Scenario]
    policies: list[PolicyPlan]
    seeds: int
    episodes: int
    workers: int
    checkpoints: dict[tuple[str, int], Path]
    tuning: Scenario | None = None
    eval_overrides: tuple[str, ...] = ()
    workers_note: str | None = None
    #: the worlds of the tuning world's ``training.randomize`` grid, by name ("(mix 1)", ...),
    #: when a rule is tuned on them (``tune_on: mix``); never conditions of the results
    mix: dict[str, Scenario] = field(default_factory=dict)
    key: str = field(default_factory=lambda: uuid.uuid4().hex)
    _worlds: dict[tuple[str, str], WorldConfig] = field(default_factory=dict, repr=False)

    @property
    def nominal(self) -> str:
        """The first condition (of the evaluation worlds)."""
        return next(iter(self.conditions))

    @property
    def tuning_condition(self) -> str:
        """Where baselines are tuned and learned policies trained: the nominal world of the
        scenario (``TUNING`` when evaluation overrides change the conditions)."""
        return self.nominal if self.tuning is None else TUNING

    def scenario_of(self, condition: str) -> Scenario:
        """The scenario of a condition (or of the tuning world)."""
        if condition == TUNING and self.tuning is not None:
            return self.tuning
        if condition in self.mix:
            return self.mix[condition]
        return self.conditions[condition]

    def rule_worlds(self, pp: PolicyPlan) -> list[str]:
        """The worlds a rule is tuned on (its ``tune_on``): the tuning world, the mix or every
        condition."""
        on = getattr(pp.cfg, "tune_on", "nominal")
        if on == "mix":
            return list(self.mix)
        return list(self.conditions) if on == "conditions" else [self.tuning_condition]

    def policy(self, label: str) -> PolicyPlan:
        return next(p for p in self.policies if p.label == label)

    def world(self, condition: str, variant: str = "full") -> WorldConfig:
        """The world config of a condition and variant, built once per process."""
        key = (condition, variant)
        cfg = self._worlds.get(key)
        if cfg is None:
            cfg = self._worlds[key] = world_config(self.scenario_of(condition), variant=variant)
        return cfg

    def feature_names(self, pp: PolicyPlan) -> list[str]:
        """The observation a learned policy sees (its variant on the world it is trained in)."""
        return self.world(self.tuning_condition, pp.variant).feature_names()

    def __getstate__(self) -> dict[str, Any]:
        # A WorldConfig holds a closure: the receiving process builds its own.
        return {**self.__dict__, "_worlds": {}}


def make_plan(scn: Scenario, seeds: int | None = None, episodes: int | None = None,
              workers: int | None = None, eval_overrides: Sequence[str] = ()) -> RunPlan:
    """The plan of a run of ``scn`` (sizes default to its ``evaluation`` block; workers at
    most one per CPU). ``eval_overrides`` change only the evaluation worlds.

    Every world is built before anything runs: what only the models can check (a latency
    trace, a p95 beyond any lognormal) fails now, not in the middle of the run.
    """
    ev = scn.evaluation
    _check_eval_overrides(scn, eval_overrides)
    evaluated = with_overrides(scn, eval_overrides, "--eval-set")
    conditions = dict(condition_scenarios(evaluated))
    nominal = nominal_scenario(scn) if eval_overrides else next(iter(conditions.values()))
    n_workers, note = cap_workers(workers or ev.workers)
    plan = RunPlan(
        scenario=scn, conditions=conditions,
        policies=[PolicyPlan(p.label, p, tunable_grid(p)) for p in scn.policies],
        seeds=seeds or ev.seeds, episodes=episodes or ev.episodes, workers=n_workers,
        checkpoints={(j.policy.label, j.train_seed): j.checkpoint()
                     for j in training_jobs(scn, nominal=nominal)},
        tuning=nominal if eval_overrides else None, eval_overrides=tuple(eval_overrides),
        workers_note=note,
    )
    for i, p in enumerate(scn.policies):
        if getattr(p, "tune_on", None) == "mix" and not plan.mix:
            if not scn.training.randomize:
                raise UserError(f"{scn.source or '<scenario>'}: policies[{i}].tune_on: mix "
                                "needs a training.randomize grid (the scenario has none)")
            grid = randomize_grid(plan.scenario_of(plan.tuning_condition),
                                  scn.training.randomize, RANDOMIZE_POINTS)
            plan.mix = {f"(mix {k + 1})": w for k, w in enumerate(grid)}
    check_searches(plan)
    variants = {getattr(p, "variant", "full") for p in scn.policies}
    for name in [*conditions, *([TUNING] if eval_overrides else []), *plan.mix]:
        for v in sorted(variants):
            plan.world(name, v)
    return plan


#: Sections ``--eval-set`` cannot change: they are not the evaluation worlds (the policies are
#: tuned and trained, the run sized and the conditions made from the scenario as it is).
NOT_WORLD = ("name", "description", "policies", "conditions", "evaluation", "training")


def _check_eval_overrides(scn: Scenario, overrides: Sequence[str]) -> None:
    """Refuse an ``--eval-set`` of a key outside the world: it was echoed in the plan and
    ignored (issue 30 item 9)."""
    where = str(scn.source) if scn.source else "<scenario>"
    for item in overrides:
        key = parse_override(item)[0] if "=" in str(item) else str(item)
        top = key.split(".", 1)[0].split("[", 1)[0]
        if top in NOT_WORLD:
            raise ScenarioError(f"{where}: --eval-set {item}: changes only the evaluation worlds "
                                f"(task, robot, llm, ...); '{top}' is set with --set")


def split_episodes(n: int, parts: int, max_size: int | None = None) -> list[tuple[int, int]]:
    """``(first, count)`` chunks covering ``range(n)``: ``parts`` of them, at most ``max_size`` each."""
    size = max(1, math.ceil(n / parts))
    if max_size is not None:
        size = min(size, max(1, max_size))
    return [(i, min(size, n - i)) for i in range(0, n, size)]


def tuning_jobs(plan: RunPlan) -> Iterator[Job]:
    """The validation episodes of every candidate of every tunable policy (in the tuning
    world), one job at a time."""
    ev = plan.scenario.evaluation
    chunks = split_episodes(ev.validation_episodes, max(1, plan.workers), MAX_JOB_EPISODES)
    for pp in plan.policies:
        if len(pp.grid) <= 1:
            continue
        for cand in pp.grid:
            for s in range(ev.validation_seeds):
                for first, count in chunks:
                    yield Job(plan.tuning_condition, pp.label, tuple(cand.items()), "validation",
                              ev.base_seed + s, count, first)


def evaluation_jobs(plan: RunPlan, chosen: dict[str, dict[str, Any]], *,
                    record: bool = False) -> Iterator[Job]:
    """The test episodes of every policy (with its chosen parameters) in every condition, one
    job at a time.

    ``record``: keep the event log of one designated episode per policy: the last condition,
    the first test seed, episode 0 (the report's timeline). A learned policy trained with
    several seeds plays every episode once per training seed (common random numbers); the
    recorded episode is its first seed's.
    """
    base = plan.scenario.evaluation.base_seed
    last = list(plan.conditions)[-1]
    chunks = split_episodes(plan.episodes, max(1, plan.workers), MAX_JOB_EPISODES)
    for cond in plan.conditions:
        for pp in plan.policies:
            for k, ts in enumerate(train_seeds_of(pp.cfg) if pp.cfg.is_learned else [-1]):
                for s in range(plan.seeds):
                    for first, count in chunks:
                        yield Job(cond, pp.label, tuple(chosen[pp.label].items()), "test",
                                  base + s, count, first, record=record and cond == last
                                  and s == 0 and first == 0 and k == 0, train_seed=ts)


def count_jobs(plan: RunPlan) -> tuple[int, int]:
    """``(tuning episodes, test episodes)`` of the plan, by arithmetic (no job list)."""
    ev = plan.scenario.evaluation
    candidates = sum(len(pp.grid) for pp in plan.policies if len(pp.grid) > 1)
    tuning = candidates * ev.validation_seeds * ev.validation_episodes
    plays = sum(len(train_seeds_of(pp.cfg)) if pp.cfg.is_learned else 1 for pp in plan.policies)
    return tuning, len(plan.conditions) * plays * plan.seeds * plan.episodes


def search_tables(plan: RunPlan) -> dict[str, int]:
    """The most tables each rule of stage tables scores when it is tuned, by label (each on
    every validation episode of its tuning worlds, split among them): a stage rule's search
    (``policies.stage_rule.search_budget`` or every table); a switched rule's search of one
    table, then per threshold one climb over both tables from that table."""
    stages = len(TASKS[plan.world(plan.tuning_condition).task_kind].STAGES)
    out = {}
    for pp in plan.policies:
        c = pp.cfg
        if c.kind not in RULE_KINDS:
            continue
        n = len(c.actions)
        single = (exhaustive_size(stages, n) if c.search == "exhaustive"
                  else search_budget(stages, n, c.max_sweeps))
        if c.kind == "stage_rule":
            if c.table is None:
                out[pp.label] = single
            continue
        thresholds = len(c.threshold) if isinstance(c.threshold, list) else 1
        climb = 1 + c.max_sweeps * 2 * stages * (n - 1)
        out[pp.label] = thresholds if c.table is not None else single + thresholds * climb
    return out


def check_searches(plan: RunPlan) -> None:
    """Refuse, before anything runs, an exhaustive search of more than
    ``MAX_EXHAUSTIVE_TABLES`` tables (one line naming the file, the entry and the size)."""
    stages = len(TASKS[plan.world(plan.tuning_condition).task_kind].STAGES)
    for i, p in enumerate(plan.scenario.policies):
        if p.kind not in RULE_KINDS or p.search != "exhaustive" or p.table is not None:
            continue
        n = exhaustive_size(stages, len(p.actions))
        if n > MAX_EXHAUSTIVE_TABLES:
            raise UserError(
                f"{plan.scenario.source or '<scenario>'}: policies[{i}].search: exhaustive over "
                f"{len(p.actions)}^{stages} = {n:,} tables, more than {MAX_EXHAUSTIVE_TABLES:,}; "
                "give fewer actions or use search: coordinate")
