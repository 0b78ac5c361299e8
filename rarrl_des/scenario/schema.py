"""The pydantic schema of a scenario: one model per section of the YAML file.

Unknown keys are refused, ranges are checked. Defaults that the simulation also defines are
read from the simulation (task classes, ``RewardParams``, ``ObservationSpec``, ...), so each
is written once. The root model is :class:`Scenario`.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import Field, PrivateAttr, ValidationInfo, field_validator, model_validator

from ..sim.actions import ACT, LEVELS, N_ACTIONS, PAPER_PRESET, PLANNER, ROLE_SETS, TABLE, VERIFIER
from ..sim.config import ObservationSpec, RewardParams, ShockSpec, WorldConfig
from ..sim.reasoning import ReasoningParams
from ..sim.robot import ACTION_KINDS, DEFAULT_DURATIONS, ActionDurations
from .fields import (
    MAX_CV,
    Factor,
    FileName,
    Float,
    Int,
    NonNeg,
    Pos,
    PosInt,
    Prob,
    Seconds,
    Seed,
    Strict,
    range_pair,
    sim_default,
)
from .llm_schema import (
    BackgroundCfg,
    ComponentCfg,
    FaultsCfg,
    HeavyTailCfg,
    LatencyCfg,
    LLMCfg,
    ParametricCfg,
    TokenLinearCfg,
    TokensCfg,
    llm_hash_view,
)
from .policy_schema import (
    LEARNED_KINDS,
    POLICY_MODELS,
    AlwaysCfg,
    FixedCfg,
    HeuristicCfg,
    LearnedCfg,
    NeverCfg,
    PolicyCfg,
    RelativeCostLimit,  # noqa: F401 (its keys have a table of their own in docs/scenarios.md)
    Sb3Cfg,  # noqa: F401 (its keys have a table of their own in docs/scenarios.md)
    StageRuleCfg,
    SwitchedRuleCfg,
    TrainingCfg,
    _PolicyBase,  # noqa: F401 (its keys have a table of their own in docs/scenarios.md)
)
from .task_schema import (
    DecompositionCfg,
    DeliveryCfg,
    DifficultyCfg,
    InspectionCfg,
    NavigationCfg,
    StructuredNavigationCfg,
    TaskBase,
    TaskCfg,
)

__all__ = [
    "LEARNED_KINDS", "POLICY_MODELS", "AlwaysCfg", "BackgroundCfg", "BudgetCfg", "ComponentCfg", "ParametricCfg", "ConditionCfg", "DecompositionCfg",
    "DeliveryCfg", "DifficultyCfg", "DurationCfg", "EvaluationCfg", "FaultsCfg", "FixedCfg",
    "FleetCfg", "HeavyTailCfg", "HeuristicCfg", "InspectionCfg", "LLMCfg", "LatencyCfg",
    "LearnedCfg", "NavigationCfg", "NeverCfg", "ObservationCfg", "PolicyCfg", "ReasoningCfg",
    "RewardCfg", "RobotCfg", "Scenario", "ShockCfg", "StageRuleCfg", "SwitchedRuleCfg", "StructuredNavigationCfg", "TaskBase",
    "TaskCfg", "TokenLinearCfg", "TokensCfg",
]

# --- robot, reasoning -------------------------------------------------------------------


class DurationCfg(Strict):
    mean_s: Seconds
    cv: NonNeg = 0.3


class RobotCfg(Strict):
    """Executor action durations (lognormal per kind) and the execution-latency knobs."""

    durations: dict[Literal[ACTION_KINDS], DurationCfg] = {  # type: ignore[valid-type]
        k: DurationCfg(mean_s=m, cv=c) for k, (m, c) in DEFAULT_DURATIONS.items()
    }
    inflation: Factor = sim_default(ActionDurations, "inflation")
    cv_scale: Annotated[NonNeg, Field(le=MAX_CV)] = sim_default(ActionDurations, "cv_scale")


_RP = ReasoningParams()


class ReasoningCfg(Strict):
    """Reasoning strength: ``alpha = eta_role * g(level) * u(s)``."""

    eta_planner: Prob = _RP.eta_planner
    eta_verifier: Prob = _RP.eta_verifier
    g1: Prob = _RP.g1
    g2: Prob = _RP.g2
    plan_horizon: PosInt = _RP.plan_horizon
    uncertainty_blend: Prob = _RP.uncertainty_blend
    actions: Literal["all", "paper"] = "all"

    def params(self) -> ReasoningParams:
        return ReasoningParams(**self.model_dump(exclude={"actions"}))


# --- LLM endpoint -----------------------------------------------------------------------


# --- budget, reward, observation --------------------------------------------------------

_SHOCK = ShockSpec()


class ShockCfg(Strict):
    fraction: Prob = _SHOCK.fraction
    window_s: tuple[NonNeg, NonNeg] = _SHOCK.window_s

    @field_validator("window_s")
    @classmethod
    def _window(cls, v: tuple[float, float]) -> tuple[float, float]:
        return range_pair(v, "shock window")


class BudgetCfg(Strict):
    """Per-episode token budget (a number, or [low, high] drawn per episode) and shocks."""

    tokens: Pos | tuple[Pos, Pos] = 6000.0
    shocks: list[ShockCfg] = []

    @field_validator("tokens")
    @classmethod
    def _tokens(cls, v: Any) -> Any:
        if isinstance(v, tuple):
            return range_pair(v, "budget tokens")
        return v

    def token_range(self) -> tuple[float, float]:
        t = self.tokens
        return (float(t), float(t)) if not isinstance(t, tuple) else t


_RW = RewardParams()


class RewardCfg(Strict):
    """``r = success*[done] - lam*dt/t_ref_s - mu*[failed] - lam_tokens*tokens/budget`` (the
    world's ``RewardParams``); ``per_second_discount`` is for training: PPO discounts by
    ``gamma ** dt`` instead of ``gamma`` per decision step."""

    success: Float = _RW.success
    lam: NonNeg = _RW.lam
    mu: NonNeg = _RW.mu
    t_ref_s: Pos = _RW.t_ref_s
    lam_tokens: NonNeg = _RW.lam_tokens
    per_second_discount: bool = False

    def params(self) -> RewardParams:
        return RewardParams(**self.model_dump(exclude={"per_second_discount"}))


_OBS = ObservationSpec()


class ObservationCfg(Strict):
    history_k: Annotated[Int, Field(ge=1, le=1000)] = _OBS.history_k
    include_budget: bool = _OBS.include_budget
    include_history: bool = _OBS.include_history
    include_latency: bool = _OBS.include_latency
    #: Fixed reference that normalises the latency features (a slower provider shows up).
    latency_ref_s: Annotated[Float, Field(gt=0.0, allow_inf_nan=False)] = _OBS.latency_ref_s
    include_load: bool = _OBS.include_load


# --- conditions, evaluation, fleet ------------------------------------------------------

class ConditionCfg(Strict):
    """A named variant of the scenario: dotted-path overrides applied to the base."""

    name: str
    set: dict[str, Any] = {}


class EvaluationCfg(Strict):
    seeds: PosInt = 5
    episodes: PosInt = 200
    validation_seeds: PosInt = 2
    validation_episodes: PosInt = 100
    base_seed: Seed = 0
    reference: str | None = None  # policy for paired t-tests (default: the first policy)
    workers: PosInt = 1


class FleetCfg(Strict):
    robots: Annotated[Int, Field(ge=1, le=1000)] = sim_default(WorldConfig, "robots")
    priority_by_robot: bool = sim_default(WorldConfig, "priority_by_robot")


class Scenario(Strict):
    """One study: a world, the policies to compare, conditions, and how to evaluate.

    Validate with ``Scenario.model_validate(data, context={"source": path})`` (or
    :func:`rarrl_des.scenario.validate_scenario`) so that relative paths resolve against the
    scenario file's folder.
    """

    name: FileName = "scenario"
    description: str = ""
    task: TaskCfg
    robot: RobotCfg = RobotCfg()
    reasoning: ReasoningCfg = ReasoningCfg()
    llm: LLMCfg = LLMCfg()
    budget: BudgetCfg = BudgetCfg()
    reward: RewardCfg = RewardCfg()
    observation: ObservationCfg = ObservationCfg()
    fleet: FleetCfg = FleetCfg()
    policies: list[PolicyCfg] = Field(min_length=1)
    conditions: list[ConditionCfg] = []
    evaluation: EvaluationCfg = EvaluationCfg()
    training: TrainingCfg = TrainingCfg()

    _source: Path | None = PrivateAttr(default=None)

    @model_validator(mode="after")
    def _names(self, info: ValidationInfo) -> Scenario:
        labels = [p.label for p in self.policies]
        dup = sorted({n for n in labels if labels.count(n) > 1})
        if dup:
            raise ValueError(f"duplicate policy names {dup}: give each a distinct 'name'")
        conds = [c.name for c in self.conditions]
        dupc = sorted({n for n in conds if conds.count(n) > 1})
        if dupc:
            raise ValueError(f"duplicate condition names {dupc}")
        if self.fleet.robots > 1 and any(getattr(p, "init", "fresh") != "fresh"
                                         for p in self.policies):
            raise ValueError("init: stage_rule clones one robot's rule; a fleet "
                             f"({self.fleet.robots} robots) trains from a fresh network")
        if self.evaluation.reference is not None and self.evaluation.reference not in labels:
            raise ValueError(f"evaluation.reference {self.evaluation.reference!r} is not one of the policies {labels}")
        if info.context:
            self._source = info.context.get("source")
        return self

    # -- derived -----------------------------------------------------------------------

    @property
    def source(self) -> Path | None:
        """The scenario file (resolved), or None for a scenario built in code."""
        return self._source

    @property
    def base_dir(self) -> Path:
        return self._source.parent if self._source else Path.cwd()

    def resolve_path(self, p: str) -> Path:
        """A path from the scenario, relative to the scenario file's folder."""
        q = Path(p).expanduser()
        return q if q.is_absolute() else (self.base_dir / q)

    @property
    def reference_policy(self) -> str:
        return self.evaluation.reference or self.policies[0].label

    def allowed_actions(self, variant: str = "full") -> tuple[int, ...]:
        """The actions a variant may take (``sim.actions.TABLE``): planner_only / verifier_only
        the THINKs of that role alone at every level, fixed_level every role set at level 2."""
        allowed = set(PAPER_PRESET if self.reasoning.actions == "paper" else range(N_ACTIONS))
        if variant == "planner_only":
            allowed &= {ACT, *TABLE.index[ROLE_SETS.index((PLANNER,))]}
        elif variant == "verifier_only":
            allowed &= {ACT, *TABLE.index[ROLE_SETS.index((VERIFIER,))]}
        elif variant == "fixed_level":
            allowed &= {ACT} | {row[LEVELS.index(2)] for row in TABLE.index}
        return tuple(sorted(allowed))

    def world_hash(self) -> str:
        """Hash of everything that defines the world (not policies, evaluation or training)."""
        d = self.model_dump(mode="json", exclude={"name", "description", "policies", "conditions", "evaluation", "training"})
        d["llm"] = llm_hash_view(d["llm"])
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]

    def to_yaml(self) -> str:
        """The scenario with every default filled in. Paths it names (a latency trace, a
        checkpoint) are written absolute, so the file works from any folder (a run directory's
        ``scenario.resolved.yaml`` reproduces the run wherever it is moved to be read)."""
        d = self.model_dump(mode="json")
        lat = d["llm"]["latency"]
        if lat.get("path"):
            lat["path"] = str(self.resolve_path(lat["path"]).resolve())
        bg = d["llm"].get("background")
        if bg and bg.get("trace"):
            bg["trace"] = str(self.resolve_path(bg["trace"]).resolve())
        for p, cfg in zip(d["policies"], self.policies, strict=True):
            if cfg.is_learned and cfg.checkpoint:
                absolute = [str(self.resolve_path(f).resolve()) for f in cfg.checkpoint_files]
                p["checkpoint"] = absolute if isinstance(cfg.checkpoint, list) else absolute[0]
        return yaml.safe_dump(d, sort_keys=False)
