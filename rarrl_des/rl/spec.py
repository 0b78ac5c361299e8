"""What identifies a trained policy: its ``TrainSpec``, and where its checkpoint is cached.

A checkpoint is cached under a key of everything that defines it (the spec, the nominal
world's hash, the PPO settings and ``TRAINER_VERSION``), so a scenario's learned policies are
trained once and reused by every run and study. No torch here: a process that only needs a
path (a worker of a baseline run, ``rarrl-des --help``) does not load it.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from ..errors import ScenarioError
from ..scenario import (
    LEARNED_KINDS,
    Scenario,
    nominal_scenario,
    scenario_from_dict,
    set_path,
)
from ..sim.actions import ACTION_NAMES
from ..sim.tokens import COST_UNIT_TOKENS  # per-episode reasoning cost unit: kilo-tokens
from .cache_dir import cache_root

__all__ = ["BEST_WEIGHTS_NAME", "COST_UNIT_TOKENS", "DEFAULT_PPO", "TRAINER_VERSION",
           "TRAIN_STEPS_PER_CPU_S", "TrainSpec", "cache_root", "cached_checkpoint",
           "check_randomize", "rarrl_partner", "rollout_steps", "rule_source",
           "selected_weights", "spec_for", "with_train_seeds"]

#: PPO settings used for orchestration training (the paper's: clip 0.2, lr 3e-4, GAE 0.95,
#: gamma 0.99, 3 x 256 ReLU MLPs); rollouts of 8 envs x 256 steps, 4 epochs, minibatch 512.
DEFAULT_PPO = dict(num_envs=8, n_steps=256, n_epochs=4, minibatch_size=512, ent_coef=0.01)

#: Part of every cache key: bumped whenever the trainer's results change for the same seed
#: (2: rollout sampling in numpy, ``RolloutSampler``; 3: time limits terminal when the time is
#: observed, constrained PPO without the token price), so no stale checkpoint is reused.
TRAINER_VERSION = 3


#: Beside ``policy.pt`` (the last update's weights) every training that validates writes the
#: weights of its best validation return (``policy_best.pt`` + ``policy_best.json``): what a
#: learned entry with ``select: best_validation`` plays. Not part of the cache key: both
#: come from one training.
BEST_WEIGHTS_NAME = "policy_best.pt"


def selected_weights(path: Path, select: str) -> Path:
    """The weights file of a training folder's ``policy.pt`` that ``select`` picks: itself
    (``last``) or ``policy_best.pt`` beside it (``best_validation``)."""
    return path.with_name(BEST_WEIGHTS_NAME) if select == "best_validation" else path


def rollout_steps(steps: int) -> int:
    """The environment steps a training of ``steps`` runs: whole rollouts of ``num_envs x
    n_steps`` (at least one), as ``PPOConfig.num_updates`` counts them."""
    batch = DEFAULT_PPO["num_envs"] * DEFAULT_PPO["n_steps"]
    return max(1, steps // batch) * batch


#: Environment steps one training does per CPU second, for estimates of training time (the run
#: plan). Measured on runtime_delivery, 8 worlds, on an Intel Xeon @ 2.00GHz (AVX2 + AVX512F,
#: no AVX512-BF16) at load 6-8 on 2 cores: 1,323-1,599 (``python benchmarks/bench_worlds.py
#: --steps 16384 --repeats 2``, N = 8), 1,488 (``bench_training.py --steps 16384``); an idle
#: Zen 4 gave 4,410 (docs/benchmarks.md 3). The figure of a loaded 2-core machine, rounded.
TRAIN_STEPS_PER_CPU_S = 1400


@dataclass(frozen=True)
class TrainSpec:
    """Everything that defines a trained policy (its cache key)."""

    kind: str  # "ppo" or "constrained_ppo"
    variant: str
    steps: int
    seed: int
    history_encoder: str = "pool"
    cost_limit: float | None = None  # constrained only; None: see cost_limit_relative
    cost_limit_relative: float | None = None  # C_max / Full Reasoning's cost; both None: RARRL's
    per_second_discount: bool = False
    update_dtype: str = "float32"
    randomize: tuple[tuple[str, float, float], ...] = ()  # the entry's or scenario's randomize
    early_stop_patience: int | None = None  # validations without a new best before it stops
    think_prior: str = "uniform"  # a fresh policy's P(think): networks.THINK_PRIORS (D65)
    lagrange_lr: float | None = None  # constrained: the dual step (None: not constrained)
    early_stop_margin: float = 0.0  # by how much a validation return must beat the best
    init: str = "fresh"  # "fresh" or "stage_rule" (rl.warm_start)
    #: init stage_rule: what decides the rule (the scenario's stage_rule entry and validation
    #: episodes, as JSON: ``rule_source``); "" otherwise
    init_rule: str = ""
    ent_coef: float | None = None  # None: PPOConfig's
    ent_coef_final: float | None = None  # None: constant
    validation_episodes: int = 32  # the greedy validation every 5 updates (train.VALIDATION_*)

    #: Fields left out of the key at these values: the keys of trainings made before them.
    _KEY_DEFAULTS = (("early_stop_patience", None), ("think_prior", "even"),
                     ("lagrange_lr", None), ("early_stop_margin", 0.0), ("init", "fresh"),
                     ("init_rule", ""), ("ent_coef", None), ("ent_coef_final", None),
                     ("validation_episodes", 32))

    def key(self, world_hash: str) -> str:
        d = dict(self.__dict__, world=world_hash, ppo=DEFAULT_PPO, format=TRAINER_VERSION)
        for name, default in self._KEY_DEFAULTS:
            if d[name] == default:
                del d[name]
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def spec_for(pcfg: Any, scn: Scenario) -> TrainSpec:
    """The training spec of a scenario's learned-policy entry. A constrained entry's dual step
    is always in its key (PPOConfig's when the entry names none: the 0.01 of the trainings
    before D66 had no key entry, so they are not reused at the 0.1 of today)."""
    constrained = pcfg.kind == "constrained_ppo"
    limit = pcfg.cost_limit if constrained else None
    relative = getattr(limit, "relative_to_full", None)
    lagrange_lr = pcfg.lagrange_lr
    if constrained and lagrange_lr is None:
        from .ppo import PPOConfig  # (torch: only where a constrained entry is)

        lagrange_lr = PPOConfig.lagrange_lr
    randomize = pcfg.randomize if pcfg.randomize is not None else scn.training.randomize
    return TrainSpec(kind=pcfg.kind, variant=pcfg.variant, steps=pcfg.train_steps,
                     seed=pcfg.train_seed, history_encoder=pcfg.history_encoder,
                     cost_limit=None if relative is not None else limit,
                     cost_limit_relative=relative,
                     per_second_discount=scn.reward.per_second_discount,
                     update_dtype=pcfg.update_dtype,
                     early_stop_patience=pcfg.early_stop_patience,
                     think_prior=pcfg.think_prior,
                     lagrange_lr=lagrange_lr,
                     early_stop_margin=pcfg.early_stop_margin,
                     init=pcfg.init,
                     init_rule=rule_source(scn) if pcfg.init == "stage_rule" else "",
                     ent_coef=pcfg.ent_coef, ent_coef_final=pcfg.ent_coef_final,
                     validation_episodes=pcfg.validation_episodes,
                     randomize=tuple((k, float(lo), float(hi))
                                     for k, (lo, hi) in sorted(randomize.items())))


def rule_source(scn: Scenario) -> str:
    """What decides the rule an ``init: stage_rule`` training clones, as JSON (part of its
    key): the scenario's first ``stage_rule`` entry (its table, or its search's actions and
    sweeps; none: every action, 3 sweeps) and the validation episodes it is tuned on."""
    rules = [p for p in scn.policies if p.kind == "stage_rule"]
    ev = scn.evaluation
    d: dict[str, Any] = {"validation": [ev.base_seed, ev.validation_seeds, ev.validation_episodes],
                         "table": None, "actions": list(ACTION_NAMES), "max_sweeps": 3}
    if rules:
        r = rules[0]
        d.update(table=None if r.table is None else dict(r.table), actions=list(r.actions),
                 max_sweeps=r.max_sweeps)
    return json.dumps(d, sort_keys=True)


def rarrl_partner(spec: TrainSpec) -> TrainSpec:
    """The RARRL training whose cost is a constrained ``spec``'s C_max when it sets none: the
    same world, variant, seed, steps and randomisation, as ``ppo`` (no limit, no dual step)."""
    return replace(spec, kind="ppo", cost_limit=None, cost_limit_relative=None, lagrange_lr=None)


def cached_checkpoint(scn: Scenario, spec: TrainSpec, *, nominal: Scenario | None = None) -> Path:
    """Path of the cached checkpoint for ``spec`` on ``scn``'s nominal world.

    ``nominal``: ``scn``'s first condition, when the caller has resolved it already.
    """
    if nominal is None:
        nominal = nominal_scenario(scn)
    name = f"{scn.task.kind}-{spec.kind}-{spec.variant}-{spec.key(nominal.world_hash())}"
    return cache_root() / "checkpoints" / name / "policy.pt"


def with_train_seeds(scn: Scenario, n: int) -> Scenario:
    """``scn`` with every learned entry trained with ``n`` seeds (``--train-seeds``), validated."""
    d = scn.model_dump(mode="json")
    for p in d["policies"]:
        if p["kind"] in LEARNED_KINDS:
            p["train_seeds"] = n
    return scenario_from_dict(d, source=scn.source)


def check_randomize(scn: Scenario) -> None:
    """Fail before training if a ``training.randomize`` (or a learned entry's ``randomize``)
    path or end is not a valid scenario value (a ``ScenarioError`` naming the file and key)."""
    base = scn.model_dump(mode="json")
    src = scn.source or "<scenario>"
    ranges = [("training.randomize", scn.training.randomize)]
    ranges += [(f"policies[{p.label}].randomize", p.randomize) for p in scn.policies
               if p.is_learned and p.randomize]
    for key, rng in ranges:
        for path, ends in rng.items():
            for v in ends:
                d = json.loads(json.dumps(base))
                set_path(d, path, float(v), where=f"{src}: {key}")
                d["training"] = {}
                try:
                    scenario_from_dict(d, source=scn.source)
                except ScenarioError as e:  # say which range and end, not only the key
                    msg = str(e).removeprefix(f"{src}: ")
                    raise ScenarioError(f"{src}: {key}: {path} = {float(v):g}: {msg}") from None
