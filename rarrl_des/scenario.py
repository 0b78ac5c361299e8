"""Scenario files: the pydantic schema of a study, loading, overrides, and world building.

A scenario is one YAML mapping. Unknown keys are rejected (with the closest valid key
suggested), ranges are checked, and every error names the file and the field. Task defaults
come from the task classes' own signatures, so the simulation stays their single source.
Paths in a scenario (latency traces, checkpoints) resolve relative to the scenario file.
"""

from __future__ import annotations

import copy
import difflib
import hashlib
import inspect
import json
import re
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    field_validator,
    model_validator,
)

from .errors import DataFileError, ScenarioError
from .sim.actions import ACT, ACTION_NAMES, N_ACTIONS, PAPER_PRESET, action_index
from .sim.reasoning import ReasoningParams
from .sim.robot import ACTION_KINDS, DEFAULT_DURATIONS
from .sim.tasks import TASKS

Prob = Annotated[float, Field(ge=0.0, le=1.0)]
Pos = Annotated[float, Field(gt=0.0)]
NonNeg = Annotated[float, Field(ge=0.0)]
PosInt = Annotated[int, Field(ge=1)]
# Guards: sizes that the simulation allocates per episode (lists of regions, legs, items,
# robots, history slots) and the horizon are bounded, so a typo cannot exhaust memory or
# make an episode that practically never ends.
SizeInt = Annotated[int, Field(ge=1, le=10_000)]
MAX_HORIZON = 1_000_000


class Strict(BaseModel):
    # NaN and infinity are refused everywhere: no parameter means anything with them (an
    # infinite duration would stall an episode, a NaN probability compares false to all).
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def _default(cls: type, name: str) -> Any:
    return inspect.signature(cls.__init__).parameters[name].default


def _range_pair(v: Any, what: str) -> tuple[float, float]:
    lo, hi = v
    if lo > hi:
        raise ValueError(f"{what}: low {lo} is above high {hi}")
    return float(lo), float(hi)


# --- task -------------------------------------------------------------------------------


class DifficultyCfg(Strict):
    """Latent episode difficulty ~ U[low, high], multiplying every failure probability."""

    low: Pos = 0.5
    high: Pos = 1.75

    @model_validator(mode="after")
    def _order(self) -> DifficultyCfg:
        _range_pair((self.low, self.high), "difficulty")
        return self


class TaskBase(Strict):
    horizon: Annotated[int, Field(ge=1, le=MAX_HORIZON)] = 50
    deadline_s: Pos | None = None
    difficulty: DifficultyCfg = DifficultyCfg()

    def task_params(self) -> dict[str, Any]:
        return self.model_dump(exclude={"kind", "horizon", "deadline_s", "difficulty"})


_D, _N, _I = TASKS["delivery"], TASKS["navigation"], TASKS["inspection"]
_C, _S = TASKS["decomposition"], TASKS["structured_navigation"]
IntRange = tuple[SizeInt, SizeInt]


class DeliveryCfg(TaskBase):
    kind: Literal["delivery"]
    regions: SizeInt = _default(_D, "regions")
    p_nav: Prob = _default(_D, "p_nav")
    p_fp: Prob = _default(_D, "p_fp")
    p_fn: Prob = _default(_D, "p_fn")
    p_manip: Prob = _default(_D, "p_manip")
    p_break: Prob = _default(_D, "p_break")
    wrong_delivery: Literal["fail", "retry"] = _default(_D, "wrong_delivery")
    u_search_floor: Prob = _default(_D, "u_search_floor")
    u_inspect: Prob = _default(_D, "u_inspect")
    u_pick: Prob = _default(_D, "u_pick")
    u_deliver: Prob = _default(_D, "u_deliver")


class NavigationCfg(TaskBase):
    kind: Literal["navigation"]
    legs: IntRange = _default(_N, "legs")
    p_complex: Prob = _default(_N, "p_complex")
    p_wrong: Prob = _default(_N, "p_wrong")
    p_nav: Prob = _default(_N, "p_nav")
    p_block: Prob = _default(_N, "p_block")
    detour_steps: Annotated[int, Field(ge=0)] = _default(_N, "detour_steps")
    u_simple: Prob = _default(_N, "u_simple")
    u_complex: Prob = _default(_N, "u_complex")

    @field_validator("legs")
    @classmethod
    def _legs(cls, v: tuple[int, int]) -> tuple[int, int]:
        return tuple(int(x) for x in _range_pair(v, "legs"))  # type: ignore[return-value]


class InspectionCfg(TaskBase):
    kind: Literal["inspection"]
    items: IntRange = _default(_I, "items")
    p_defective: Prob = _default(_I, "p_defective")
    p_fp: Prob = _default(_I, "p_fp")
    p_fn: Prob = _default(_I, "p_fn")
    p_nav: Prob = _default(_I, "p_nav")
    u_navigate: Prob = _default(_I, "u_navigate")
    u_inspect: Prob = _default(_I, "u_inspect")

    @field_validator("items")
    @classmethod
    def _items(cls, v: tuple[int, int]) -> tuple[int, int]:
        return tuple(int(x) for x in _range_pair(v, "items"))  # type: ignore[return-value]


class DecompositionCfg(TaskBase):
    kind: Literal["decomposition"]
    subgoals: IntRange = _default(_C, "subgoals")
    choices: Annotated[int, Field(ge=2)] = _default(_C, "choices")
    p_ambiguous: Prob = _default(_C, "p_ambiguous")
    p_wrong_routine: Prob = _default(_C, "p_wrong_routine")
    p_wrong_ambiguous: Prob = _default(_C, "p_wrong_ambiguous")
    p_exec: Prob = _default(_C, "p_exec")
    p_irreversible: Prob = _default(_C, "p_irreversible")
    u_routine: Prob = _default(_C, "u_routine")
    u_ambiguous: Prob = _default(_C, "u_ambiguous")

    @field_validator("subgoals")
    @classmethod
    def _subgoals(cls, v: tuple[int, int]) -> tuple[int, int]:
        return tuple(int(x) for x in _range_pair(v, "subgoals"))  # type: ignore[return-value]


class StructuredNavigationCfg(TaskBase):
    kind: Literal["structured_navigation"]
    size: Annotated[int, Field(ge=2, le=32)] = _default(_S, "size")
    obstacle_density: Annotated[float, Field(ge=0.0, le=0.6)] = _default(_S, "obstacle_density")
    p_slip: Prob = _default(_S, "p_slip")
    u_open: Prob = _default(_S, "u_open")
    u_constrained: Prob = _default(_S, "u_constrained")


TaskCfg = Annotated[
    Union[DeliveryCfg, NavigationCfg, InspectionCfg, DecompositionCfg, StructuredNavigationCfg],
    Field(discriminator="kind"),
]


# --- robot, reasoning -------------------------------------------------------------------


class DurationCfg(Strict):
    mean_s: NonNeg
    cv: NonNeg = 0.3


class RobotCfg(Strict):
    """Executor action durations (lognormal per kind) and the execution-latency knobs."""

    durations: dict[Literal[ACTION_KINDS], DurationCfg] = {  # type: ignore[valid-type]
        k: DurationCfg(mean_s=m, cv=c) for k, (m, c) in DEFAULT_DURATIONS.items()
    }
    inflation: Pos = 1.0
    cv_scale: NonNeg = 1.0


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


class HeavyTailCfg(Strict):
    p: Prob
    scale: Annotated[float, Field(ge=1.0)]


class TokenLinearCfg(Strict):
    tpot_s: NonNeg
    mean_completion_tokens: Pos | None = None


class LatencyCfg(Strict):
    """Service-time model of one LLM call (see docs/scenarios.md)."""

    dist: Literal["lognormal", "gamma", "weibull", "empirical", "exponential"] = "lognormal"
    mean_s: Pos | None = None
    p95_s: Pos | None = None
    std_s: Pos | None = None
    path: str | None = None
    column: str | None = None
    inflation: Pos = 1.0
    cv_scale: NonNeg = 1.0
    heavy_tail: HeavyTailCfg | None = None
    token_linear: TokenLinearCfg | None = None

    @model_validator(mode="after")
    def _consistent(self) -> LatencyCfg:
        if self.p95_s is not None and self.std_s is not None:
            raise ValueError("give p95_s or std_s, not both")
        if self.p95_s is not None and self.p95_s <= (self.mean_s or 0.82):
            raise ValueError(f"p95_s ({self.p95_s}) must be above mean_s ({self.mean_s or 0.82})")
        if self.dist == "empirical" and not self.path:
            raise ValueError("dist 'empirical' needs a 'path' to a latency trace")
        if self.dist != "empirical" and (self.path or self.column):
            raise ValueError("'path' and 'column' are only for dist 'empirical'")
        if self.dist == "exponential" and (self.p95_s or self.std_s):
            raise ValueError("dist 'exponential' takes no p95_s or std_s")
        return self


class TokensCfg(Strict):
    """Tokens per call: real token counts, or the abstract tasks' cost units."""

    model: Literal["tokens", "units"] = "tokens"
    prompt_tokens: dict[str, Annotated[int, Field(ge=0)]] = {"planner": 120, "verifier": 120}
    mean_total_at_512: Pos = 380.0
    completion_cv: Pos = 0.6
    unit_ranges: dict[int, dict[str, tuple[NonNeg, NonNeg]]] | None = None
    tokens_per_unit: Pos = 40.0


class FaultsCfg(Strict):
    """Real endpoint behaviour: timeouts, transient errors, rate limits, outages."""

    timeout_s: Pos | None = None
    p_transient: Prob = 0.0
    rpm: Pos | None = None
    tpm: Pos | None = None
    max_retries: Annotated[int, Field(ge=0, le=100)] = 2
    backoff_base_s: NonNeg = 0.5
    backoff_factor: Annotated[float, Field(ge=1.0)] = 2.0
    max_backoff_s: NonNeg = 8.0
    jitter: Literal["none", "full", "equal"] = "full"
    outages: list[tuple[NonNeg, NonNeg]] = []

    @field_validator("outages")
    @classmethod
    def _outages(cls, v: list[tuple[float, float]]) -> list[tuple[float, float]]:
        for lo, hi in v:
            if not lo < hi:
                raise ValueError(f"outage window ({lo}, {hi}): start must be before end")
        return v


class LLMCfg(Strict):
    concurrency: PosInt = 1
    discipline: Literal["fifo", "priority"] = "fifo"
    latency: LatencyCfg = LatencyCfg()
    tokens: TokensCfg = TokensCfg()
    faults: FaultsCfg | None = None


# --- budget, reward, observation --------------------------------------------------------


class ShockCfg(Strict):
    fraction: Prob = 0.5
    window_s: tuple[NonNeg, NonNeg] = (5.0, 20.0)

    @field_validator("window_s")
    @classmethod
    def _window(cls, v: tuple[float, float]) -> tuple[float, float]:
        return _range_pair(v, "shock window")


class BudgetCfg(Strict):
    """Per-episode token budget (a number, or [low, high] drawn per episode) and shocks."""

    tokens: Pos | tuple[Pos, Pos] = 6000.0
    shocks: list[ShockCfg] = []

    @field_validator("tokens")
    @classmethod
    def _tokens(cls, v: Any) -> Any:
        if isinstance(v, tuple):
            return _range_pair(v, "budget tokens")
        return v

    def token_range(self) -> tuple[float, float]:
        t = self.tokens
        return (float(t), float(t)) if not isinstance(t, tuple) else t


class RewardCfg(Strict):
    """``r = success*[done] - lam*dt/t_ref_s - mu*[failed] - lam_tokens*tokens/budget``."""

    success: float = 1.0
    lam: NonNeg = 1.0
    mu: NonNeg = 0.5
    t_ref_s: Pos = 60.0
    lam_tokens: NonNeg = 0.0
    per_second_discount: bool = False


class ObservationCfg(Strict):
    history_k: Annotated[int, Field(ge=1, le=1000)] = 5
    include_budget: bool = True
    include_history: bool = True
    include_latency: bool = False
    #: Fixed reference that normalises the latency features (a slower provider shows up).
    latency_ref_s: Annotated[float, Field(gt=0.0, allow_inf_nan=False)] = 0.82


# --- policies, conditions, evaluation ---------------------------------------------------

ThinkAction = Literal[tuple(ACTION_NAMES[1:])]  # type: ignore[valid-type]


class _PolicyBase(Strict):
    name: str | None = None

    @property
    def label(self) -> str:
        return self.name or self.kind  # type: ignore[attr-defined]


class NeverCfg(_PolicyBase):
    kind: Literal["never"]


class AlwaysCfg(_PolicyBase):
    kind: Literal["always"]
    action: ThinkAction = ACTION_NAMES[-1]  # type: ignore[valid-type]


class FixedCfg(_PolicyBase):
    """Think every k steps; a list of k is tuned on validation seeds."""

    kind: Literal["fixed"]
    k: PosInt | list[PosInt] = [3, 5]
    action: ThinkAction = ACTION_NAMES[-1]  # type: ignore[valid-type]


class HeuristicCfg(_PolicyBase):
    """Think when the uncertainty proxy >= threshold; a list is tuned on validation seeds."""

    kind: Literal["heuristic"]
    threshold: NonNeg | list[NonNeg] = [0.2, 0.4, 0.6, 0.8]
    repeat_weight: NonNeg = 0.5
    action: ThinkAction = ACTION_NAMES[-1]  # type: ignore[valid-type]


Variant = Literal["full", "no_budget", "no_history", "planner_only", "verifier_only", "fixed_level"]


class LearnedCfg(_PolicyBase):
    """A PPO policy (RARRL) or constrained PPO: load ``checkpoint`` or train one (cached)."""

    kind: Literal["ppo", "constrained_ppo"]
    variant: Variant = "full"
    checkpoint: str | None = None
    train_steps: PosInt = 60_000
    train_seed: int = 0
    cost_limit: NonNeg | None = None  # constrained: C_max in kilo-tokens per episode
    history_encoder: Literal["pool", "gru", "flat"] = "pool"
    update_dtype: Literal["float32", "bfloat16"] = "float32"
    deterministic: bool = True


PolicyCfg = Annotated[
    Union[NeverCfg, AlwaysCfg, FixedCfg, HeuristicCfg, LearnedCfg], Field(discriminator="kind")
]


class ConditionCfg(Strict):
    """A named variant of the scenario: dotted-path overrides applied to the base."""

    name: str
    set: dict[str, Any] = {}


class EvaluationCfg(Strict):
    seeds: PosInt = 5
    episodes: PosInt = 200
    validation_seeds: PosInt = 2
    validation_episodes: PosInt = 100
    base_seed: Annotated[int, Field(ge=0)] = 0
    reference: str | None = None  # policy for paired t-tests (default: the first policy)
    workers: PosInt = 1


class FleetCfg(Strict):
    robots: Annotated[int, Field(ge=1, le=1000)] = 1
    priority_by_robot: bool = False


class Scenario(Strict):
    """One study: a world, the policies to compare, conditions, and how to evaluate."""

    name: str = "scenario"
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

    _source: Path | None = PrivateAttr(default=None)

    @model_validator(mode="after")
    def _names(self) -> Scenario:
        labels = [p.label for p in self.policies]
        dup = sorted({n for n in labels if labels.count(n) > 1})
        if dup:
            raise ValueError(f"duplicate policy names {dup}: give each a distinct 'name'")
        conds = [c.name for c in self.conditions]
        dupc = sorted({n for n in conds if conds.count(n) > 1})
        if dupc:
            raise ValueError(f"duplicate condition names {dupc}")
        if self.evaluation.reference is not None and self.evaluation.reference not in labels:
            raise ValueError(f"evaluation.reference {self.evaluation.reference!r} is not one of the policies {labels}")
        return self

    # -- derived -----------------------------------------------------------------------

    @property
    def source(self) -> Path | None:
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
        allowed = set(PAPER_PRESET if self.reasoning.actions == "paper" else range(N_ACTIONS))
        if variant == "planner_only":
            allowed &= {ACT, action_index(0, 1), action_index(0, 2)}
        elif variant == "verifier_only":
            allowed &= {ACT, action_index(1, 1), action_index(1, 2)}
        elif variant == "fixed_level":
            allowed &= {ACT} | {action_index(r, 2) for r in range(3)}
        return tuple(sorted(allowed))

    def world_hash(self) -> str:
        """Hash of everything that defines the world (not policies or evaluation)."""
        d = self.model_dump(mode="json", exclude={"name", "description", "policies", "conditions", "evaluation"})
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.model_dump(mode="json"), sort_keys=False)

    def condition_scenarios(self) -> list[tuple[str, Scenario]]:
        """``(name, scenario)`` for each condition (the base alone if there are none)."""
        if not self.conditions:
            return [("default", self)]
        base = self.model_dump(mode="json")
        base["conditions"] = []
        out = []
        for c in self.conditions:
            d = copy.deepcopy(base)
            for key, value in c.set.items():
                _set_path(d, key, value,
                          where=f"{self._source or '<scenario>'}: conditions[{c.name}].set")
            out.append((c.name, _validate(d, self._source, context=f"condition {c.name!r}")))
        return out


# --- loading ----------------------------------------------------------------------------

_INDEX = re.compile(r"^(?P<key>[^\[\]]+)(?P<idx>(\[\d+\])*)$")


def _split_path(path: str) -> list[str | int]:
    parts: list[str | int] = []
    for seg in path.split("."):
        m = _INDEX.match(seg)
        if not m:
            raise ScenarioError(f"bad override path {path!r}")
        parts.append(m.group("key"))
        parts += [int(i) for i in re.findall(r"\[(\d+)\]", m.group("idx"))]
    return parts


def _set_path(d: dict, path: str, value: Any, where: str = "--set") -> None:
    try:
        parts = _split_path(path)
    except ScenarioError as e:
        raise ScenarioError(f"{where}: {e}") from None
    cur: Any = d
    fresh = False  # the mapping at this level was null and has just been created
    for i, p in enumerate(parts):
        last = i == len(parts) - 1
        shown = _shown(parts[: i + 1])
        if isinstance(p, int):
            if not isinstance(cur, list) or not -len(cur) <= p < len(cur):
                raise ScenarioError(f"{where}: {path}: there is no item [{p}] at {shown}")
        elif not isinstance(cur, dict):
            raise ScenarioError(f"{where}: {path}: {_shown(parts[:i])} is not a mapping")
        elif p not in cur and not fresh and not _is_open_mapping(parts[:i]):
            hint = difflib.get_close_matches(str(p), list(cur), n=1)
            raise ScenarioError(f"{where}: {path}: no key {p!r} at {shown}"
                                + (f" (did you mean {hint[0]!r}?)" if hint else ""))
        if last:
            cur[p] = value
            return
        fresh = False
        if isinstance(cur, dict) and cur.get(p) is None:
            cur[p] = {}
            fresh = True
        cur = cur[p]


def _shown(parts: list[str | int]) -> str:
    """A path as written in the file: ``policies[9].k``."""
    return ".".join(f"[{x}]" if isinstance(x, int) else str(x) for x in parts).replace(".[", "[")


def _is_open_mapping(parts: list[str | int]) -> bool:
    """Mappings whose keys are data, not schema (new keys may be added by --set)."""
    tail = [p for p in parts if isinstance(p, str)][-1:] if parts else []
    return tail in (["durations"], ["prompt_tokens"], ["set"], ["unit_ranges"])


def _field_names(model: type[BaseModel] | None) -> list[str]:
    return list(model.model_fields) if model is not None else []


def _model_at(loc: tuple) -> type[BaseModel] | None:
    """The pydantic model that owns the field at ``loc`` (for 'did you mean' hints)."""
    model: Any = Scenario
    for part in loc[:-1]:
        if isinstance(part, int) or model is None:
            continue
        if isinstance(model, type) and issubclass(model, BaseModel):
            if part in model.model_fields:
                ann = model.model_fields[part].annotation
                model = _first_model(ann)
            else:
                # discriminated-union tag, e.g. ('task', 'delivery', 'p_nav')
                model = _union_member(model, part)
    return model if isinstance(model, type) and issubclass(model, BaseModel) else None


def _first_model(ann: Any) -> Any:
    import typing

    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return ann
    for a in typing.get_args(ann):
        m = _first_model(a)
        if m is not None:
            return m
    return None


_TAGGED: dict[str, type[BaseModel]] = {
    c.model_fields["kind"].annotation.__args__[0]: c  # type: ignore[union-attr]
    for c in (DeliveryCfg, NavigationCfg, InspectionCfg, DecompositionCfg, StructuredNavigationCfg,
              NeverCfg, AlwaysCfg, FixedCfg, HeuristicCfg)
}
_TAGGED["ppo"] = _TAGGED["constrained_ppo"] = LearnedCfg


def _union_member(model: Any, tag: Any) -> Any:
    return _TAGGED.get(tag)


_UNION_MEMBER = re.compile(r"^[a-z]+(-[a-z]+)+$|\[")


def _format_error(err: dict, context: str) -> str:
    loc = tuple(err.get("loc", ()))
    # Drop discriminator tags ('delivery') and pydantic's union-member tags
    # ('constrained-float', 'tuple[...]'): they are not keys of the file.
    extra = err.get("type") == "extra_forbidden"
    shown = [p for i, p in enumerate(loc)
             if not isinstance(p, str) or (extra and i == len(loc) - 1)
             or (p not in _TAGGED and not _UNION_MEMBER.search(p))]
    field = ".".join(f"[{p}]" if isinstance(p, int) else str(p) for p in shown).replace(".[", "[")
    msg = err.get("msg", "invalid")
    if err.get("type") == "extra_forbidden" and loc:
        valid = _field_names(_model_at(loc))
        hint = difflib.get_close_matches(str(loc[-1]), valid, n=1)
        msg = "unknown key" + (f" (did you mean {hint[0]!r}?)" if hint else "")
    elif err.get("type") == "union_tag_invalid":
        ctx = err.get("ctx", {})
        msg = f"unknown kind {ctx.get('tag')!r}; expected one of {ctx.get('expected_tags')}"
    elif err.get("type") == "union_tag_not_found":
        kinds = {"task": list(TASKS), "policies": ["never", "always", "fixed", "heuristic", "ppo",
                                                   "constrained_ppo"]}.get(str(loc[0]) if loc else "")
        msg = "no 'kind' given" + (f"; expected one of {kinds}" if kinds else "")
    elif err.get("type") == "value_error" and msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    prefix = f"{context}: " if context else ""
    return f"{prefix}{field}: {msg}" if field else f"{prefix}{msg}"


def _field_key(err: dict) -> tuple:
    """An error's location up to the first union-member tag (the field as the user sees it)."""
    loc = tuple(err.get("loc", ()))
    for i, p in enumerate(loc):
        if isinstance(p, str) and p not in _TAGGED and _UNION_MEMBER.search(p):
            return loc[:i]
    return loc


def _validate(data: Any, source: Path | None, context: str = "") -> Scenario:
    where = str(source) if source else "<scenario>"
    if not isinstance(data, dict):
        raise ScenarioError(f"{where}: a scenario must be a YAML mapping, got {type(data).__name__}")
    try:
        scn = Scenario.model_validate(data)
    except ValidationError as e:
        errs = e.errors()
        # A value that fits no member of a union (k: a number or a list) gives one error per
        # member: report the one that got furthest (k: [0, 5] -> "k[0] >= 1", not "k is not
        # an integer"), and count fields, not members, as "more".
        key0 = _field_key(errs[0])
        same = [er for er in errs if _field_key(er) == key0]
        best = max(same, key=lambda er: len(er.get("loc", ())))
        fields = {_field_key(er) for er in errs}
        first = _format_error(best, context)
        more = f" (and {len(fields) - 1} more)" if len(fields) > 1 else ""
        raise ScenarioError(f"{where}: {first}{more}") from None
    scn._source = source
    return scn


def parse_override(item: str) -> tuple[str, Any]:
    """``a.b.c=value`` -> (path, YAML-parsed value)."""
    if "=" not in item:
        raise ScenarioError(f"--set {item!r}: expected KEY=VALUE, e.g. llm.latency.inflation=1.5")
    key, raw = item.split("=", 1)
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError:
        value = raw
    return key.strip(), value


def load_scenario(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Scenario:
    """Read, validate and apply ``--set`` overrides to a scenario file."""
    p = Path(path)
    if not p.exists():
        raise ScenarioError(f"{p}: no such scenario file")
    if p.is_dir():
        raise ScenarioError(f"{p}: is a directory, not a scenario file")
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise ScenarioError(f"{p}: cannot read: {e}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        line = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(e, "problem", None) or "invalid YAML"
        raise ScenarioError(f"{p}: not valid YAML{line}: {problem}") from None
    _check_size(data, p)
    scn = _validate(data, p.resolve())
    if overrides:
        d = scn.model_dump(mode="json")
        for item in overrides:
            try:
                key, value = parse_override(item)
            except ScenarioError as e:
                raise ScenarioError(f"{p.resolve()}: {e}") from None
            _set_path(d, key, value, where=f"{p.resolve()}: --set")
        scn = _validate(d, p.resolve(), context="after --set")
    return scn


#: Most values a scenario may hold once YAML aliases are expanded (a guard against alias
#: bombs: a few lines of anchors can stand for billions of values).
MAX_VALUES = 100_000


def _check_size(data: Any, p: Path) -> None:
    count = 0
    stack = [data]
    while stack:
        x = stack.pop()
        count += 1
        if count > MAX_VALUES:
            raise ScenarioError(f"{p}: more than {MAX_VALUES:,} values once YAML aliases are "
                                "expanded; not a scenario")
        if isinstance(x, dict):
            stack.extend(x.keys())
            stack.extend(x.values())
        elif isinstance(x, list):
            stack.extend(x)


def scenario_from_dict(data: dict, source: str | Path | None = None) -> Scenario:
    """Validate a scenario given as a mapping (for tests and programmatic use)."""
    return _validate(data, Path(source).resolve() if source else None)


# --- building the world -----------------------------------------------------------------


def world_config(scn: Scenario, variant: str = "full", include_latency: bool | None = None):
    """The simulation's ``WorldConfig`` for ``scn`` (``variant``: an ablation's switches).

    A parameter combination the simulation refuses is reported as a ``ScenarioError``.
    """
    try:
        return _world_config(scn, variant, include_latency)
    except ValueError as e:
        raise ScenarioError(f"{scn.source or '<scenario>'}: {e}") from None


def _world_config(scn: Scenario, variant: str, include_latency: bool | None):
    from .sim.config import ObservationSpec, RewardParams, ShockSpec, WorldConfig
    from .sim.endpoint import LLMEndpoint
    from .sim.faults import EndpointFaults
    from .sim.latency_build import make_latency_model
    from .sim.robot import ActionDurations
    from .sim.tokens import TokenModel, UnitCostModel

    lat = scn.llm.latency
    samples = None
    if lat.dist == "empirical":
        from .calibrate import load_latency_samples

        try:
            samples = load_latency_samples(scn.resolve_path(lat.path), column=lat.column)
        except DataFileError as e:  # name the scenario file and the field too
            raise DataFileError(f"{scn.source or '<scenario>'}: llm.latency.path: {e}") from None
    # The models check what the schema cannot (e.g. p95/mean beyond any lognormal, a
    # cv_scale of 0): report those as scenario errors naming the file and the block.
    where = str(scn.source) if scn.source else "<scenario>"
    try:
        latency = make_latency_model(
            lat.dist, mean_s=lat.mean_s, p95_s=lat.p95_s, std_s=lat.std_s, samples=samples,
            inflation=lat.inflation, cv_scale=lat.cv_scale,
            heavy_tail=lat.heavy_tail.model_dump() if lat.heavy_tail else None,
            token_linear=lat.token_linear.model_dump(exclude_none=True) if lat.token_linear else None,
        )
    except ValueError as e:
        raise ScenarioError(f"{where}: llm.latency: {e}") from None
    tok = scn.llm.tokens
    try:
        tokens = (
            TokenModel(tok.prompt_tokens, tok.mean_total_at_512, tok.completion_cv)
            if tok.model == "tokens"
            else UnitCostModel(tok.unit_ranges, tok.tokens_per_unit)
        )
    except ValueError as e:
        raise ScenarioError(f"{where}: llm.tokens: {e}") from None
    faults = None
    if scn.llm.faults is not None:
        f = scn.llm.faults
        faults = EndpointFaults(
            timeout_s=f.timeout_s, p_transient=f.p_transient, rpm=f.rpm, tpm=f.tpm,
            max_retries=f.max_retries, base_s=f.backoff_base_s, factor=f.backoff_factor,
            max_backoff_s=f.max_backoff_s, jitter=f.jitter, outages=[tuple(w) for w in f.outages],
        )
    concurrency, discipline = scn.llm.concurrency, scn.llm.discipline

    def make_endpoint(env, streams):
        return LLMEndpoint(env, latency, tokens, streams.llm_latency, streams.llm_tokens,
                           concurrency=concurrency, discipline=discipline, faults=faults,
                           fault_stream=streams.faults)

    obs = scn.observation
    durations = ActionDurations(
        {k: (v.mean_s, v.cv) for k, v in scn.robot.durations.items()},
        inflation=scn.robot.inflation, cv_scale=scn.robot.cv_scale,
    )
    r = scn.reward
    return WorldConfig(
        task_kind=scn.task.kind,
        task_params=scn.task.task_params(),
        horizon=scn.task.horizon,
        deadline_s=scn.task.deadline_s,
        difficulty=(scn.task.difficulty.low, scn.task.difficulty.high),
        durations=durations,
        reasoning=scn.reasoning.params(),
        reward=RewardParams(success=r.success, lam=r.lam, mu=r.mu, t_ref_s=r.t_ref_s,
                            lam_tokens=r.lam_tokens),
        budget_tokens=scn.budget.token_range(),
        shocks=tuple(ShockSpec(s.fraction, tuple(s.window_s)) for s in scn.budget.shocks),
        make_endpoint=make_endpoint,
        allowed_actions=scn.allowed_actions(variant),
        observation=ObservationSpec(
            history_k=obs.history_k,
            include_budget=obs.include_budget and variant != "no_budget",
            include_history=obs.include_history and variant != "no_history",
            include_latency=obs.include_latency if include_latency is None else include_latency,
            latency_ref_s=obs.latency_ref_s,
        ),
        robots=scn.fleet.robots,
        priority_by_robot=scn.fleet.priority_by_robot,
    )
