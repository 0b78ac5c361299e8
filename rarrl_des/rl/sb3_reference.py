"""An independent reference learner: sb3-contrib ``MaskablePPO`` on the Gymnasium adapter.

``train_reference(scn, settings, steps, seed, out_dir)`` trains one model on the environment
a Gymnasium id builds (``rl.env.make_env`` of the scenario's nominal world, split ``train``;
with the scenario's ``training.randomize`` each episode's world is drawn from the same grid
our trainer uses, ``rl.train.training_worlds``), env ``i`` seeded ``seed * 1000 + i`` as ours,
masking infeasible actions through ``action_masks()``. ``settings``:

- ``sb3_defaults``: ``MaskablePPO("MlpPolicy", env)`` as a new user would write it, one env
  (n_steps 2048, minibatch 64, 10 epochs, entropy 0, lr 3e-4 constant, 2 x 64 tanh);
- ``ours``: this project's PPO settings (``rl.spec.DEFAULT_PPO`` over ``rl.ppo.PPOConfig``:
  8 envs x 256 steps, minibatch 512, 4 epochs, entropy 0.01, lr 3e-4 annealed to
  ``lr_floor`` x lr, gamma, GAE lambda, clip 0.2 and the value clip, grad-norm 0.5, Adam eps,
  3 x 256 ReLU actor and critic). What still differs: SB3's flat 7-way categorical against our
  factored head (both start uniform over the 7 actions, ``think_prior: uniform``), and SB3's
  value loss (the clipped prediction's squared error, no 0.5: twice our weight at the same
  ``vf_coef``) against ours (0.5 x the larger of the clipped and unclipped squared errors).

Steps are rounded down to whole rollouts (``n_envs x n_steps``), as ours are. The learning
curve: at the first rollout after every ``eval_every`` steps and after the last update, the
model plays the first ``episodes`` validation episodes of the scenario's ``base_seed``
greedily, through the same decider as ``kind: sb3`` in a run (the episodes and the columns of
our ``train_log.csv``'s ``val_return`` / ``val_tsr`` / ``val_tokens``, plus ``val_thinks``).
Writes ``model.zip``, ``model.json`` (steps, seed, settings: what a run's ``run.json`` reads
of a checkpoint) and ``curve.csv`` into ``out_dir``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pandas as pd
import torch
from sb3_contrib import MaskablePPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv

from .._io import atomic_write_text
from ..policies.learned import LearnedDecider
from ..scenario import Scenario, nominal_scenario, world_config
from ..sim.rng import episode_seed_key
from ..sim.world import World
from .env import make_env
from .ppo import PPOConfig
from .sb3_policy import Sb3Policy
from .spec import DEFAULT_PPO
from .train import VALIDATION_EPISODES, VALIDATION_EVERY, training_worlds

__all__ = ["SETTINGS", "algo_settings", "train_reference", "validation_play"]

#: The two ways the reference learner is configured (see the module docstring).
SETTINGS = ("sb3_defaults", "ours")


def algo_settings(settings: str, steps: int) -> tuple[int, dict[str, Any]]:
    """``(n_envs, MaskablePPO keywords)`` of ``settings`` for a training of ``steps``."""
    if settings == "sb3_defaults":
        return 1, {}
    if settings != "ours":
        raise ValueError(f"settings must be one of {SETTINGS}, got {settings!r}")
    cfg = PPOConfig(**DEFAULT_PPO)
    updates = max(1, steps // (cfg.num_envs * cfg.n_steps))

    def lr(progress_remaining: float) -> float:
        # ours at update u (1..N): lr x (1 - (1 - floor) x (u - 1) / N); SB3 asks at update u
        # with progress_remaining = 1 - u / N
        done = max(0.0, 1.0 - progress_remaining - 1.0 / updates)
        return cfg.lr * (1.0 - (1.0 - cfg.lr_floor) * done) if cfg.anneal_lr else cfg.lr

    return cfg.num_envs, dict(
        n_steps=cfg.n_steps, batch_size=cfg.minibatch_size, n_epochs=cfg.n_epochs,
        learning_rate=lr, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda, clip_range=cfg.clip,
        clip_range_vf=cfg.clip if cfg.clip_vloss else None, ent_coef=cfg.ent_coef,
        vf_coef=cfg.vf_coef, max_grad_norm=cfg.max_grad_norm, target_kl=cfg.target_kl,
        normalize_advantage=cfg.norm_adv,
        policy_kwargs=dict(net_arch=dict(pi=list(cfg.actor_hidden), vf=list(cfg.critic_hidden)),
                           activation_fn=torch.nn.ReLU, optimizer_kwargs=dict(eps=cfg.adam_eps)))


def validation_play(model: Any, cfg: Any, base_seed: int,
                    episodes: int = VALIDATION_EPISODES) -> dict[str, float]:
    """Mean return, TSR, tokens and THINKs of ``model``'s greedy play (``kind: sb3``'s decider)
    on the first ``episodes`` validation episodes of ``base_seed``."""
    policy = Sb3Policy(model)
    recs = [r for e in range(episodes)
            for r in World(cfg, episode_seed_key("validation", base_seed, e),
                           [LearnedDecider(policy, "sb3")]).run()]
    return {"val_return": float(np.mean([r.return_ for r in recs])),
            "val_tsr": float(np.mean([r.success for r in recs])),
            "val_tokens": float(np.mean([r.tokens for r in recs])),
            "val_thinks": float(np.mean([r.ri for r in recs]))}


class _Curve(BaseCallback):
    """The learning curve: a validation play at the first rollout after every ``every`` steps."""

    def __init__(self, play: Callable[[Any], dict[str, float]], every: int,
                 on_row: Callable[[dict[str, float]], None] | None) -> None:
        super().__init__()
        self.play, self.every, self.on_row = play, every, on_row
        self.rows: list[dict[str, float]] = []
        self.next_at = 0
        self.t0 = time.process_time()

    def record(self) -> None:
        row = {"global_step": float(self.model.num_timesteps), **self.play(self.model),
               "cpu_s": time.process_time() - self.t0}
        self.rows.append(row)
        if self.on_row is not None:
            self.on_row(row)

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps >= self.next_at:
            self.record()
            self.next_at = self.model.num_timesteps + self.every

    def _on_step(self) -> bool:
        return True


def _ours() -> dict[str, Any]:
    """The PPOConfig the ``ours`` settings are read from (less its per-training fields)."""
    d = asdict(PPOConfig(**DEFAULT_PPO))
    for k in ("total_steps", "seed", "constrained", "cost_limit", "lagrange_lr", "lagrange_init"):
        d.pop(k, None)
    return d


def _envs(nominal: Scenario, seed: int, n_envs: int) -> DummyVecEnv:
    rnd = sorted(nominal.training.randomize.items())
    worlds = training_worlds(nominal, SimpleNamespace(
        randomize=tuple((k, float(lo), float(hi)) for k, (lo, hi) in rnd)))
    cfgs = [world_config(w) for w in worlds] if len(worlds) > 1 else []
    return DummyVecEnv([lambda i=i: make_env(nominal, split="train", seed=seed * 1000 + i,
                                             worlds=cfgs) for i in range(n_envs)])


def train_reference(scn: Scenario, settings: str, steps: int, seed: int, out_dir: Path, *,
                    eval_every: int | None = None, episodes: int = VALIDATION_EPISODES,
                    on_row: Callable[[dict[str, float]], None] | None = None) -> pd.DataFrame:
    """Train one ``MaskablePPO`` (see the module docstring); returns its learning curve.

    ``eval_every``: environment steps between validation plays (default: every
    ``VALIDATION_EVERY`` rollouts, where our ``train_log.csv`` validates); ``on_row`` is
    called with each row of the curve as it is played.
    """
    torch.set_num_threads(1)
    nominal = nominal_scenario(scn)
    n_envs, kw = algo_settings(settings, steps)
    venv = _envs(nominal, seed, n_envs)
    model = MaskablePPO("MlpPolicy", venv, seed=seed, device="cpu", verbose=0, **kw)
    rollout = n_envs * model.n_steps
    total = max(1, steps // rollout) * rollout
    cfg = world_config(nominal)
    curve = _Curve(lambda m: validation_play(m, cfg, nominal.evaluation.base_seed, episodes),
                   eval_every or VALIDATION_EVERY * rollout, on_row)
    model.learn(total, callback=curve)
    curve.record()  # after the last update
    venv.close()
    out_dir.mkdir(parents=True, exist_ok=True)
    model.save(out_dir / "model.zip")
    meta = {"algorithm": "MaskablePPO", "settings": settings, "seed": seed,
            "training_steps": int(model.num_timesteps), "n_envs": n_envs,
            "scenario": scn.source, "created_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "hyperparameters": {k: v for k, v in kw.items() if not callable(v) and k != "policy_kwargs"}
            | ({"our_ppo_config": _ours()} if settings == "ours" else {})}
    atomic_write_text(out_dir / "model.json", json.dumps(meta, indent=1, default=str))
    df = pd.DataFrame(curve.rows).assign(settings=settings, seed=seed)
    atomic_write_text(out_dir / "curve.csv", df.to_csv(index=False))
    return df
