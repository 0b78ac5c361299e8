"""Training an orchestration policy on a scenario: PPO (RARRL) or constrained PPO.

Trains through the step-level adapter on the scenario's nominal world (its first condition),
on ``train`` seeds, and writes a checkpoint (state_dict + JSON sidecar), ``train_log.csv`` and
``train_spec.json`` into a folder; returns the checkpoint and the training log (one row per
update: the trainer's diagnostics plus ``val_return`` / ``val_tsr`` / ``val_tokens``, the
policy's deterministic return, TSR and tokens on validation-seed episodes every ``VALIDATION_EVERY`` updates
and after the last, NaN between, and ``selected``, true on the row of the best ``val_return``;
the caller that owns the folder draws the learning curve). The weights of that row are kept
too (``BestSoFar``): ``policy_best.pt`` beside ``policy.pt``, which a ``select:
best_validation`` entry plays; keeping them changes no weight of the training. With
``early_stop_patience`` the training ends after that many validations without a new best.
Which policies exist already and training the missing ones is ``rl.cache``'s job; what
identifies one is ``rl.spec``.
"""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pandas as pd
import torch

from .._io import commit_dir, remove_stale_temporaries, stage_dir
from ..policies.baselines import AlwaysDecider
from ..policies.learned import run_batched
from ..scenario import Scenario, nominal_scenario, world_config
from ..sim.rng import episode_seed_key
from ..sim.world import World
from .checkpoint import CheckpointMeta, SelectionMeta, load_checkpoint, save_checkpoint
from .env import make_env
from .fleet import FleetPPOTrainer
from .networks import THINK_PRIORS, OrchestrationPolicy
from .ppo import PPOConfig
from .rollout import env_history_spec

# ``cached_checkpoint`` and ``spec_for`` live in ``rl.spec``; they are named here too for the
# callers that import them from this module (tests/test_golden.py).
from .spec import (
    BEST_WEIGHTS_NAME,
    COST_UNIT_TOKENS,
    DEFAULT_PPO,
    TrainSpec,
    cached_checkpoint,
    spec_for,
)
from .trainer import PPOTrainer
from .warm_start import clone_rule, rule_samples, rule_table
from .worlds import ScenarioGrid, WorldGrid

__all__ = ["BestSoFar", "Trained", "TrainSpec", "cached_checkpoint", "load_policy", "ppo_config",
           "spec_for", "train_policy"]


class Trained(NamedTuple):
    """What ``train_policy`` returns: the checkpoint written and the training log."""

    checkpoint: Path
    log: pd.DataFrame


class BestSoFar:
    """The weights at the best ``val_return`` of a training so far (ties: the earlier row),
    and that row. A copy of the state_dict: reading it changes nothing in the training."""

    def __init__(self) -> None:
        self.state: dict[str, Any] | None = None
        self.row: dict[str, float] | None = None

    def offer(self, policy: Any, diag: dict[str, float], margin: float = 0.0) -> bool:
        """Keep ``policy``'s weights if ``diag``'s validation return beats the best so far;
        True if it beat it by more than ``margin`` (an improvement for early stopping)."""
        v = diag["val_return"]
        if not math.isfinite(v) or (self.row is not None and v <= self.row["val_return"]):
            return False
        improved = self.row is None or v > self.row["val_return"] + margin
        self.state = {k: t.detach().clone() for k, t in policy.state_dict().items()}
        self.row = dict(diag)
        return improved

    def policy(self, like: Any) -> Any:
        """A policy of ``like``'s network holding the kept weights (None: nothing kept)."""
        if self.state is None:
            return None
        out = OrchestrationPolicy.from_config(like.config)
        out.load_state_dict(self.state, strict=True)
        return out.eval()

    def selection(self, of_updates: int) -> SelectionMeta | None:
        if self.row is None:
            return None
        r = self.row
        return SelectionMeta(update=int(r["update"]), global_step=int(r["global_step"]),
                             val_return=r["val_return"], val_tsr=r["val_tsr"],
                             val_tokens=r["val_tokens"], of_updates=of_updates)


def ppo_config(spec: TrainSpec, cost_limit: float = 0.0, **overrides: Any) -> PPOConfig:
    kw = dict(DEFAULT_PPO)
    kw.update(total_steps=spec.steps, seed=spec.seed, history_encoder=spec.history_encoder,
              per_second_discount=spec.per_second_discount, update_dtype=spec.update_dtype,
              constrained=spec.kind == "constrained_ppo", cost_limit=cost_limit,
              think_prior=THINK_PRIORS[spec.think_prior])
    if spec.lagrange_lr is not None:
        kw.update(lagrange_lr=spec.lagrange_lr)
    if spec.ent_coef is not None:
        kw.update(ent_coef=spec.ent_coef, ent_coef_final=spec.ent_coef_final)
    kw.update(overrides)
    return PPOConfig(**kw)


#: Episodes (train split) over which Full Reasoning's mean cost is measured for a relative C_max.
FULL_COST_EPISODES = 200


def full_reasoning_cost(nominal: Scenario) -> float:
    """Full Reasoning's (``always``) mean episode cost in kilo-tokens on the nominal world,
    over ``FULL_COST_EPISODES`` fixed train-split episodes (C_max = x times this)."""
    cfg = world_config(nominal)
    costs = [sum(r.tokens for r in World(cfg, episode_seed_key("train", 0, e),
                                          [AlwaysDecider() for _ in range(cfg.robots)]).run())
             for e in range(FULL_COST_EPISODES)]
    return float(np.mean(costs)) / COST_UNIT_TOKENS / cfg.robots


#: Every this many updates (and after the last), the policy plays ``VALIDATION_EPISODES``
#: validation-seed episodes deterministically: the ``val_return`` / ``val_tsr`` /
#: ``val_tokens`` columns of ``train_log.csv`` (NaN between), which the learning curve draws.
#: They change no weight.
VALIDATION_EVERY = 5
VALIDATION_EPISODES = 32


def validation_return(policy: Any, cfg: Any, base_seed: int,
                      episodes: int = VALIDATION_EPISODES) -> tuple[float, float, float]:
    """(mean return, TSR, mean tokens) of ``policy``'s deterministic decisions on the first
    ``episodes`` validation episodes of seed ``base_seed``, each a mean over robot-episodes
    (one row of ``episodes.parquet`` each), NaN for a policy without a numpy actor."""
    if policy.fast_actor() is None:  # a GRU encoder: no batched path
        return math.nan, math.nan, math.nan
    seeds = [episode_seed_key("validation", base_seed, e) for e in range(episodes)]
    recs = [r for ep in run_batched(cfg, seeds, policy) for r in ep]
    return (float(np.mean([r.return_ for r in recs])),
            float(np.mean([r.success for r in recs])),
            float(np.mean([r.tokens for r in recs])))


def training_worlds(world: Scenario, spec: TrainSpec) -> list[Scenario] | ScenarioGrid:
    """The worlds training draws its episodes from: ``[world]``, or for ``training.randomize``
    the grid of ``RANDOMIZE_POINTS`` evenly spaced values of each range (all combinations),
    each built when it is drawn (``rl.worlds``)."""
    if not spec.randomize:
        return [world]
    return ScenarioGrid(world, spec.randomize)


def without_token_price(nominal: Scenario) -> Scenario:
    """The world constrained PPO trains on: the task reward without ``lam_tokens`` (the cost is
    priced by the Lagrangian alone, not twice)."""
    return nominal.model_copy(update={"reward": nominal.reward.model_copy(
        update={"lam_tokens": 0.0})})


def train_policy(
    scn: Scenario,
    spec: TrainSpec,
    out_dir: Path,
    *,
    progress: Callable[[dict[str, float]], None] | None = None,
    cost_limit: float | None = None,
    **ppo_overrides: Any,
) -> Trained:
    """Train and write ``policy.pt``, ``policy.json``, ``train_log.csv``, ``train_spec.json``
    (and ``policy_best.pt`` / ``policy_best.json`` when it validated: ``BestSoFar``).

    Written into a temporary folder renamed to ``out_dir`` at the end (atomic). Returns the
    checkpoint path and the log (one row per update: the diagnostics ``progress`` sees).
    """
    remove_stale_temporaries(Path(out_dir))  # left by a training killed outright (kill -9)
    nominal = nominal_scenario(scn)
    limit = cost_limit if cost_limit is not None else spec.cost_limit
    if limit is None and spec.cost_limit_relative is not None:
        limit = spec.cost_limit_relative * full_reasoning_cost(nominal)
    limit = limit or 0.0
    cfg = ppo_config(spec, cost_limit=limit, **ppo_overrides)
    world = nominal if spec.kind != "constrained_ppo" else without_token_price(nominal)
    rows: list[dict[str, float]] = []
    val_cfg = world_config(world, variant=spec.variant)
    best = BestSoFar()
    stale = [0]  # validations since the last new best

    def callback(diag: dict[str, float]) -> bool:
        diag = dict(diag)
        last = diag["update"] >= cfg.num_updates
        diag["val_return"] = diag["val_tsr"] = diag["val_tokens"] = math.nan
        if diag["update"] % VALIDATION_EVERY == 0 or last:
            diag["val_return"], diag["val_tsr"], diag["val_tokens"] = validation_return(
                trainer.policy, val_cfg, nominal.evaluation.base_seed, spec.validation_episodes)
            stale[0] = 0 if best.offer(trainer.policy, diag, spec.early_stop_margin) \
                else stale[0] + 1
        rows.append(diag)
        if progress is not None:
            progress(diag)
        return spec.early_stop_patience is None or stale[0] < spec.early_stop_patience

    trainer = _trainer(world, spec, cfg, callback, nominal)
    try:
        policy = trainer.train()
        feature_names = (trainer.feature_names if nominal.fleet.robots > 1
                         else trainer.envs[0].feature_names)
    finally:
        trainer.close()
    meta = CheckpointMeta.for_policy(
        policy, obs_features=list(feature_names), policy_kind=spec.kind,
        scenario_hash=nominal.world_hash(), training_steps=trainer.global_step,
        seed=spec.seed, ppo_config=cfg.to_dict(),
        stopped_early_at_update=(int(rows[-1]["update"]) if rows and rows[-1]["update"]
                                 < cfg.num_updates else None),
    )
    log, kept = _with_selection(rows, best, policy, meta)
    path = _write(Path(out_dir), policy, meta, log, dict(spec.__dict__, cost_limit_used=limit),
                  best=kept)
    return Trained(path, log)


def _with_selection(rows: list[dict[str, float]], best: BestSoFar, policy: Any,
                    meta: CheckpointMeta) -> tuple[pd.DataFrame, tuple[Any, Any]]:
    """The training log with its ``selected`` column, and the best-validation policy with its
    sidecar (``(None, None)`` when nothing validated)."""
    log = pd.DataFrame(rows)
    log["selected"] = (log["update"] == best.row["update"]) if best.row else False
    chosen = best.selection(int(log["update"].iloc[-1])) if len(log) else None
    if chosen is None:
        return log, (None, None)
    return log, (best.policy(policy), meta.model_copy(
        update={"selection": chosen, "training_steps": chosen.global_step}))


def _trainer(world: Scenario, spec: TrainSpec, cfg: PPOConfig,
             callback: Callable[[dict[str, float]], bool], nominal: Scenario) -> Any:
    """The trainer of ``spec`` on ``world`` (its ``training.randomize`` grid, if any);
    ``callback`` after every update, False to stop. With ``init: stage_rule`` its network
    starts as ``nominal``'s stage rule (one robot)."""
    worlds = training_worlds(world, spec)
    world = worlds[0] if len(worlds) == 1 else world  # ranges of one value each: that world
    cfgs = WorldGrid(worlds, spec.variant) if len(worlds) > 1 else []
    if world.fleet.robots > 1:  # robots decide at their own instants: the fleet trainer
        # (with training.randomize: the grid's worlds, one per fleet world in turn: the
        # first num_envs of them)
        return FleetPPOTrainer(cfgs[:cfg.num_envs] or world_config(world, variant=spec.variant),
                               cfg, callback=callback)

    def make(i: int):
        return make_env(world, variant=spec.variant, split="train", seed=spec.seed * 1000 + i,
                        worlds=cfgs)

    rule = rule_table(nominal, spec.init_rule) if spec.init == "stage_rule" else None
    return PPOTrainer(make, cfg, callback=callback,
                      policy=None if rule is None else _clone(world, spec, cfg, rule))


#: ``make_env``'s seed of the episodes a warm start's rule plays: apart from every training's
#: own (``seed * 1000 + i``).
CLONE_ENV_SEED = 2**31


def _clone(world: Scenario, spec: TrainSpec, cfg: PPOConfig, rule: dict[str, str]
           ) -> OrchestrationPolicy:
    """A fresh network of the training's seed with ``rule`` cloned into it (``rl.warm_start``),
    from the rule's decisions on train-split episodes of ``world``."""
    def make(i: int):
        return make_env(world, variant=spec.variant, split="train",
                        seed=CLONE_ENV_SEED + spec.seed * 1000 + i)

    env = make(0)
    try:
        obs_dim, history = env.observation_space.shape[0], env_history_spec(env)
    finally:
        env.close()
    torch.manual_seed(cfg.seed)  # the network's initial weights, as the trainer's own
    policy = OrchestrationPolicy(obs_dim, history=history, encoder=cfg.history_encoder,
                                 actor_hidden=cfg.actor_hidden, critic_hidden=cfg.critic_hidden,
                                 gru_hidden=cfg.gru_hidden)
    samples = rule_samples(make, rule, cfg.gamma, cfg.per_second_discount)
    clone_rule(policy, samples, cfg.seed)
    return policy


def _write(out_dir: Path, policy: Any, meta: CheckpointMeta, log: pd.DataFrame,
           spec: dict[str, Any], best: tuple[Any, CheckpointMeta | None] = (None, None)) -> Path:
    """The training folder, written atomically; returns its ``policy.pt``. ``best``: the
    best-validation policy and its sidecar (``policy_best.pt``; none: not written)."""
    tmp = stage_dir(out_dir, overwrite=True, what="training folder", kind="train")
    try:
        save_checkpoint(tmp / "policy.pt", policy, meta)
        if best[0] is not None and best[1] is not None:
            save_checkpoint(tmp / BEST_WEIGHTS_NAME, best[0], best[1])
        log.to_csv(tmp / "train_log.csv", index=False)
        (tmp / "train_spec.json").write_text(json.dumps(spec))
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return commit_dir(tmp, out_dir, "train", overwrite=True) / "policy.pt"


def load_policy(path: Path, scn: Scenario, variant: str = "full",
                include_latency: bool | None = None):
    """Load a checkpoint and check that it fits the scenario's observation and actions."""
    # (any fleet size: the features are per robot)
    names = world_config(nominal_scenario(scn), variant=variant,
                         include_latency=include_latency).feature_names()
    return load_checkpoint(path, expected_obs_dim=len(names), expected_obs_features=names)
