"""Training an orchestration policy on a scenario: PPO (RARRL) or constrained PPO.

Trains through the step-level adapter on the scenario's nominal world (its first condition),
on ``train`` seeds, and writes a checkpoint (state_dict + JSON sidecar), ``train_log.csv`` and
a learning-curve PNG. Checkpoints are cached by a key of everything that defines them, so a
scenario's learned policies are trained once and reused by every run and study.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from .._io import commit_dir, stage_dir
from ..scenario import condition_scenarios
from ..sim.tokens import COST_UNIT_TOKENS  # noqa: F401  (the cost unit: kilo-tokens)
from .checkpoint import CheckpointMeta, load_checkpoint, save_checkpoint
from .env import make_env
from .ppo import PPOConfig, PPOTrainer

#: PPO settings used for orchestration training (the paper's: clip 0.2, lr 3e-4, GAE 0.95,
#: gamma 0.99, 3 x 256 ReLU MLPs); rollouts of 8 envs x 256 steps, 4 epochs, minibatch 512.
DEFAULT_PPO = dict(num_envs=8, n_steps=256, n_epochs=4, minibatch_size=512, ent_coef=0.01)

#: Part of every cache key: bumped whenever the trainer's results change for the same seed
#: (2: rollout sampling in numpy, ``RolloutSampler``), so no stale checkpoint is reused.
TRAINER_VERSION = 2


def cache_root() -> Path:
    """Where trained policies are cached (``$RARRL_DES_CACHE`` or ~/.cache/rarrl-des)."""
    env = os.environ.get("RARRL_DES_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "rarrl-des"


@dataclass(frozen=True)
class TrainSpec:
    """Everything that defines a trained policy (its cache key)."""

    kind: str  # "ppo" or "constrained_ppo"
    variant: str
    steps: int
    seed: int
    history_encoder: str = "pool"
    cost_limit: float | None = None  # constrained only; None: RARRL's own cost
    per_second_discount: bool = False
    update_dtype: str = "float32"

    def key(self, world_hash: str) -> str:
        d = dict(self.__dict__, world=world_hash, ppo=DEFAULT_PPO, format=TRAINER_VERSION)
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def spec_for(pcfg: Any, scn: Any) -> TrainSpec:
    """The training spec of a scenario's learned-policy entry."""
    return TrainSpec(kind=pcfg.kind, variant=pcfg.variant, steps=pcfg.train_steps,
                     seed=pcfg.train_seed, history_encoder=pcfg.history_encoder,
                     cost_limit=pcfg.cost_limit if pcfg.kind == "constrained_ppo" else None,
                     per_second_discount=scn.reward.per_second_discount,
                     update_dtype=pcfg.update_dtype)


def cached_checkpoint(scn: Any, spec: TrainSpec) -> Path:
    """Path of the cached checkpoint for ``spec`` on ``scn``'s nominal world."""
    nominal = condition_scenarios(scn)[0][1]
    name = f"{scn.task.kind}-{spec.kind}-{spec.variant}-{spec.key(nominal.world_hash())}"
    return cache_root() / "checkpoints" / name / "policy.pt"


def ppo_config(spec: TrainSpec, cost_limit: float = 0.0, **overrides: Any) -> PPOConfig:
    kw = dict(DEFAULT_PPO)
    kw.update(total_steps=spec.steps, seed=spec.seed, history_encoder=spec.history_encoder,
              per_second_discount=spec.per_second_discount, update_dtype=spec.update_dtype,
              constrained=spec.kind == "constrained_ppo", cost_limit=cost_limit)
    kw.update(overrides)
    return PPOConfig(**kw)


def train_policy(
    scn: Any,
    spec: TrainSpec,
    out_dir: Path,
    *,
    progress: Callable[[dict[str, float]], None] | None = None,
    cost_limit: float | None = None,
    **ppo_overrides: Any,
) -> Path:
    """Train and write ``policy.pt``, ``policy.json``, ``train_log.csv``, ``learning_curve.png``.

    Written into a temporary folder renamed to ``out_dir`` at the end (atomic). Returns the
    checkpoint path.
    """
    from ..report.figures import plot_lines

    nominal = condition_scenarios(scn)[0][1]
    limit = cost_limit if cost_limit is not None else (spec.cost_limit or 0.0)
    cfg = ppo_config(spec, cost_limit=limit, **ppo_overrides)
    rows: list[dict[str, float]] = []

    def callback(diag: dict[str, float]) -> None:
        rows.append(dict(diag))
        if progress is not None:
            progress(diag)

    def make(i: int):
        return make_env(nominal, variant=spec.variant, split="train", seed=spec.seed * 1000 + i)

    if nominal.fleet.robots > 1:  # robots decide at their own instants: the fleet trainer
        from ..scenario import world_config
        from .fleet import FleetPPOTrainer

        trainer = FleetPPOTrainer(world_config(nominal, variant=spec.variant), cfg,
                                  callback=callback)
    else:
        trainer = PPOTrainer(make, cfg, callback=callback)
    try:
        policy = trainer.train()
        feature_names = (trainer.feature_names if nominal.fleet.robots > 1
                         else trainer.envs[0].feature_names)
    finally:
        trainer.close()
    out_dir = Path(out_dir)
    tmp = stage_dir(out_dir, overwrite=True, what="training folder")
    try:
        meta = CheckpointMeta.for_policy(
            policy, obs_features=list(feature_names), policy_kind=spec.kind,
            scenario_hash=nominal.world_hash(), training_steps=trainer.global_step,
            seed=spec.seed, ppo_config=cfg.to_dict(),
        )
        save_checkpoint(tmp / "policy.pt", policy, meta)
        log = pd.DataFrame(rows)
        log.to_csv(tmp / "train_log.csv", index=False)
        if len(log) >= 1:
            curve = log.melt(id_vars=["global_step"], value_vars=["tsr"], var_name="metric")
            plot_lines(curve, "global_step", "value", "metric", tmp / "learning_curve.png",
                       "environment steps", "training TSR (%)", yscale=100.0,
                       title=f"{spec.kind} ({spec.variant}) on {scn.name}")
        (tmp / "train_spec.json").write_text(json.dumps(dict(spec.__dict__, cost_limit_used=limit)))
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return commit_dir(tmp, out_dir, "train", overwrite=True) / "policy.pt"


def final_cost(checkpoint: Path) -> float:
    """Mean episode cost (kilo-tokens) over the last quarter of a training run's log."""
    log = pd.read_csv(Path(checkpoint).parent / "train_log.csv")
    tail = log.tail(max(1, len(log) // 4))
    c = float(tail["cost_mean"].mean())
    return c if math.isfinite(c) else 0.0


def load_policy(path: Path, scn: Any, variant: str = "full", include_latency: bool | None = None):
    """Load a checkpoint and check that it fits the scenario's observation and actions."""
    from ..scenario import world_config  # (any fleet size: the features are per robot)

    names = world_config(condition_scenarios(scn)[0][1], variant=variant,
                         include_latency=include_latency).feature_names()
    return load_checkpoint(path, expected_obs_dim=len(names), expected_obs_features=names)
