"""The ``policies`` section of the schema: one model per strategy, tagged by ``kind``."""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal, Union

from pydantic import Field, field_validator, model_validator

from ..sim.actions import ACTION_NAMES
from .fields import Int, NonNeg, Pos, PosInt, Seed, Strict, TrainSeeds

ThinkAction = Literal[tuple(ACTION_NAMES[1:])]  # type: ignore[valid-type]
AnyAction = Literal[ACTION_NAMES]  # type: ignore[valid-type]


class _PolicyBase(Strict):
    name: str | None = None

    @property
    def label(self) -> str:
        return self.name or self.kind  # type: ignore[attr-defined]

    @property
    def is_learned(self) -> bool:
        """A trained policy (PPO or constrained PPO), not a fixed rule."""
        return False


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


class _TableRuleBase(_PolicyBase):
    """What a rule of stage tables is tuned over, and how: ``actions`` per stage, by greedy
    coordinate ``search`` (at most ``max_sweeps`` sweeps) or ``exhaustive`` (every table),
    on the validation episodes of ``tune_on`` (docs/model.md, "The stage rule")."""

    kind: str  # (each kind's own literal; declared first, so a dump lists it first)
    table: dict[str, AnyAction] | None = None  # type: ignore[valid-type]
    actions: list[AnyAction] = list(ACTION_NAMES)  # type: ignore[valid-type]
    max_sweeps: Annotated[Int, Field(ge=1, le=20)] = 3
    search: Literal["coordinate", "exhaustive"] = "coordinate"
    #: the tuning worlds: the nominal world, the ``training.randomize`` grid, or every condition
    tune_on: Literal["nominal", "mix", "conditions"] = "nominal"

    @field_validator("actions")
    @classmethod
    def _actions(cls, v: list[str]) -> list[str]:
        if len(set(v)) != len(v) or not v:
            raise ValueError("actions: give each candidate action once (at least one)")
        return v


class StageRuleCfg(_TableRuleBase):
    """One action per task stage: ``table`` as written, or (no ``table``) tuned."""

    kind: Literal["stage_rule"]


class SwitchedRuleCfg(_TableRuleBase):
    """Two stage tables switched on the observed latency: ``high`` once the robot's recent
    mean call latency over ``observation.latency_ref_s`` is at least ``threshold``, else
    ``table`` (also before the first call). Both tables as written, or neither (tuned with
    the threshold, a list of candidates; docs/model.md, "The switched rule")."""

    kind: Literal["switched_rule"]
    high: dict[str, AnyAction] | None = None  # type: ignore[valid-type]
    threshold: NonNeg | list[NonNeg] = [1.25, 1.5, 2.0, 2.5]
    tune_on: Literal["nominal", "mix", "conditions"] = "mix"

    @model_validator(mode="after")
    def _both(self) -> SwitchedRuleCfg:
        if (self.table is None) != (self.high is None):
            raise ValueError("table, high: write both tables or neither (tuned)")
        if isinstance(self.threshold, list) and not self.threshold:
            raise ValueError("threshold: give at least one candidate")
        return self


#: ``privileged``: the observation also holds the world's true latency inflation
#: (``latency_inflation``, from step 0); ``blind``: without the latency and load features
Variant = Literal["full", "no_budget", "no_history", "planner_only", "verifier_only", "fixed_level",
                  "privileged", "blind"]
#: The ``kind`` of the learned policies (for code that reads scenario dicts, not models).
LEARNED_KINDS: tuple[str, ...] = ("ppo", "constrained_ppo")


Ranges = dict[str, tuple[float, float]]


def check_ranges(v: Ranges) -> Ranges:
    """Each ``randomize`` range is ``[low, high]`` with low <= high."""
    for path, (lo, hi) in v.items():
        if not lo <= hi:
            raise ValueError(f"{path}: low {lo} > high {hi}")
    return v


class RelativeCostLimit(Strict):
    """C_max as a multiple of Full Reasoning's mean episode cost on the nominal world."""

    relative_to_full: Pos


#: ``train_steps: auto``: train up to this many steps, ending ``AUTO_PATIENCE`` validations
#: (every 5 updates) after the last validation return that beat the best by ``AUTO_MARGIN``
#: (an entry's own ``early_stop_patience`` / ``early_stop_margin`` win). Chosen on
#: validation seeds (docs/results-learning.md, "Early stopping").
AUTO_MAX_STEPS = 160_000
AUTO_PATIENCE = 3
AUTO_MARGIN = 0.005


class LearnedCfg(_PolicyBase):
    """A PPO policy (RARRL) or constrained PPO: load ``checkpoint`` or train one (cached)."""

    kind: Literal[LEARNED_KINDS]  # type: ignore[valid-type]
    variant: Variant = "full"
    #: a trained policy to load, or one per training seed (``train_seed``, ``train_seed + 1``,
    #: ...: the entry then has as many training seeds as files, whatever ``train_seeds`` says)
    checkpoint: str | list[str] | None = None
    #: environment steps of the training, or ``auto`` (early stopping on the validation
    #: return, at most ``AUTO_MAX_STEPS``: resolved when the file is read)
    train_steps: PosInt = 60_000
    train_seed: Seed = 0
    train_seeds: TrainSeeds = 1  # trained with seeds train_seed .. train_seed + train_seeds - 1
    # constrained: C_max in kilo-tokens per episode, or relative to Full Reasoning's spend
    cost_limit: NonNeg | RelativeCostLimit | None = None
    history_encoder: Literal["pool", "gru", "flat"] = "pool"
    update_dtype: Literal["float32", "bfloat16"] = "float32"
    deterministic: bool = True
    #: which weights of the training the entry plays: the last update's, or those of the best
    #: validation return (``policy_best.pt``, kept by every training; not a new training)
    select: Literal["last", "best_validation"] = "last"
    #: end training after this many validations in a row without a new best ``val_return``
    #: (None: run every step); part of the training, so of its cache key
    early_stop_patience: PosInt | None = None
    #: a validation return counts as a new best for ``early_stop_patience`` only if it beats
    #: the best so far by more than this (0: any improvement); part of the training
    early_stop_margin: NonNeg = 0.0
    #: validation-seed episodes the training plays (greedy) every 5 updates: what
    #: ``early_stop_patience`` and ``select: best_validation`` act on; part of the training
    validation_episodes: Annotated[Int, Field(ge=1, le=10_000)] = 32
    #: where training starts: a fresh network (``fresh``), or the scenario's stage rule cloned
    #: into the network (``stage_rule``: the rule tuned on validation seeds as a run tunes
    #: it, behaviour-cloned with its critic fitted to the rule's returns, then PPO); part of
    #: the training
    init: Literal["fresh", "stage_rule"] = "fresh"
    #: the entropy bonus's weight (None: PPOConfig's 0.01), and where it ends by a linear
    #: schedule over the training (None: constant); part of the training
    ent_coef: NonNeg | None = None
    ent_coef_final: NonNeg | None = None
    #: a fresh policy's P(think): "uniform" 6/7, a joint uniform over the 7 actions as a flat
    #: categorical starts (the default), or "even" 1/2 (the factored head's zero-bias start, the
    #: default before D65); part of the training
    think_prior: Literal["even", "uniform"] = "uniform"
    #: constrained_ppo only: the dual step of the Lagrange multiplier per update, lambda +=
    #: lagrange_lr x (mean episode cost - C_max), costs in kilo-tokens (None: PPOConfig's
    #: 0.1, D66); part of the training
    lagrange_lr: Pos | None = None
    #: this entry's domain randomisation, in place of the scenario's ``training.randomize``
    #: (None: the scenario's; ``{}``: the nominal world only); part of the training
    randomize: Ranges | None = None

    @field_validator("randomize")
    @classmethod
    def _ranges(cls, v: Ranges | None) -> Ranges | None:
        return None if v is None else check_ranges(v)

    @model_validator(mode="before")
    @classmethod
    def _auto_steps(cls, data: Any) -> Any:
        """``train_steps: auto`` -> ``AUTO_MAX_STEPS`` with early stopping (the entry's own
        patience and margin, else ``AUTO_PATIENCE`` / ``AUTO_MARGIN``)."""
        if not isinstance(data, dict) or data.get("train_steps") != "auto":
            return data
        out = dict(data, train_steps=AUTO_MAX_STEPS)
        if out.get("early_stop_patience") is None:
            out["early_stop_patience"] = AUTO_PATIENCE
        out.setdefault("early_stop_margin", AUTO_MARGIN)
        return out

    @property
    def is_learned(self) -> bool:
        return True

    @property
    def checkpoint_files(self) -> list[str]:
        """The files ``checkpoint`` names, one per training seed ([] when it trains)."""
        c = self.checkpoint
        return [] if c is None else [c] if isinstance(c, str) else list(c)

    @field_validator("checkpoint")
    @classmethod
    def _files(cls, v: str | list[str] | None) -> str | list[str] | None:
        if isinstance(v, list) and not v:
            raise ValueError("checkpoint: name at least one file (or leave it out to train)")
        return v

    @model_validator(mode="after")
    def _selectable(self) -> LearnedCfg:
        if self.lagrange_lr is not None and self.kind != "constrained_ppo":
            raise ValueError("lagrange_lr is the dual step of constrained_ppo; "
                             f"a {self.kind} policy has no Lagrange multiplier")
        if self.ent_coef_final is not None and self.ent_coef is None:
            raise ValueError("ent_coef_final ends a schedule that starts at ent_coef: "
                             "give ent_coef too")
        if self.select == "best_validation" and self.checkpoint:
            raise ValueError("select: best_validation picks among a training's own weights; "
                             "with checkpoint, name the file to play (e.g. its policy_best.pt)")
        if self.history_encoder == "gru" and (self.select == "best_validation"
                                              or self.early_stop_patience is not None):
            what = ("select: best_validation" if self.select == "best_validation"
                    else "early_stop_patience")
            raise ValueError(f"{what} needs the validation returns, which a gru history "
                             "encoder has not (no batched path); use pool or flat")
        return self


class Sb3Cfg(_PolicyBase):
    """A saved Stable-Baselines3 model (sb3-contrib ``MaskablePPO`` or SB3 ``PPO``), played on
    the observation of the Gymnasium adapter with the action mask applied; loaded, never
    trained here (``rl.sb3_policy``; the ``sb3`` extra). A list: one model per training seed."""

    kind: Literal["sb3"]
    checkpoint: str | list[str]
    variant: Variant = "full"
    deterministic: bool = True
    train_seed: Seed = 0  # the label of the first file's training seed

    @property
    def is_learned(self) -> bool:
        return True

    @property
    def checkpoint_files(self) -> list[str]:
        c = self.checkpoint
        return [c] if isinstance(c, str) else list(c)

    @property
    def train_seeds(self) -> int:
        return len(self.checkpoint_files)

    # what code reading any learned entry asks of one: loaded, never trained here
    train_steps: ClassVar[None] = None
    randomize: ClassVar[None] = None
    select: ClassVar[str] = "last"

    @field_validator("checkpoint")
    @classmethod
    def _files(cls, v: str | list[str]) -> str | list[str]:
        if isinstance(v, list) and not v:
            raise ValueError("checkpoint: name at least one model file")
        return v


class TrainingCfg(Strict):
    """How learned policies train, beyond their own entries: domain randomisation."""

    #: ``--set`` path -> [low, high]: each training episode (train split) draws the value
    #: uniformly from ``RANDOMIZE_POINTS`` evenly spaced points of the range (the worlds are
    #: built once, not per episode); e.g. ``llm.latency.inflation: [1, 3]``.
    randomize: Ranges = {}

    @field_validator("randomize")
    @classmethod
    def _ranges(cls, v: Ranges) -> Ranges:
        return check_ranges(v)


#: Points of each ``training.randomize`` range (the grid of worlds training draws from).
RANDOMIZE_POINTS = 5


POLICY_MODELS = (NeverCfg, AlwaysCfg, FixedCfg, HeuristicCfg, StageRuleCfg, SwitchedRuleCfg,
                 LearnedCfg, Sb3Cfg)
PolicyCfg = Annotated[Union[POLICY_MODELS], Field(discriminator="kind")]  # type: ignore[valid-type]
