"""The PPO training loop (``PPOLoop``, shared with ``rl.fleet.FleetPPOTrainer``) and
``PPOTrainer`` over a pool of single-robot gymnasium envs.

Driving it::

    trainer = PPOTrainer(make_env, PPOConfig(total_steps=200_000, seed=1), callback=log_row)
    policy = trainer.train()      # callback(diag) once per update; return False to stop early
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from rarrl_des.rl.fast import RolloutSampler
from rarrl_des.rl.networks import HistorySpec, OrchestrationPolicy, set_think_prior
from rarrl_des.rl.ppo import (
    PPOConfig,
    explained_variance,
    lagrange_update,
    make_optimizer,
    ppo_update,
)
from rarrl_des.rl.rollout import (
    EnvPool,
    EpisodeStats,
    RolloutArrays,
    RolloutBuffer,
    env_history_spec,
    nanmean,
)


class PPOLoop:
    """The update loop both trainers share (``PPOTrainer``, ``rl.fleet.FleetPPOTrainer``):
    lr schedule, rollout, dual step of constrained PPO, advantages, PPO update, diagnostics.

    A subclass sets ``config``, ``callback``, ``policy``, ``optimizer`` and ``torch_gen``, calls
    ``_init_loop()``, and provides ``collect_rollout()`` (the finished episodes) and
    ``rollout`` (the arrays of the last rollout, ``RolloutArrays``).
    """

    config: PPOConfig
    callback: Callable[[dict[str, float]], bool | None] | None
    policy: OrchestrationPolicy
    optimizer: torch.optim.Optimizer
    torch_gen: torch.Generator

    def _init_loop(self) -> None:
        cfg = self.config
        self.lagrange_lambda = float(cfg.lagrange_init)
        self.ep_cost_estimate: float | None = None
        self.global_step = 0
        self.update_idx = 0
        self.episodes = 0
        self._started = False
        self._t0 = time.perf_counter()
        self.diag_keys: tuple[str, ...] = (
            "global_step", "update", "episodes", "return_mean", "tsr", "tokens_mean",
            "cost_mean", "ep_len_mean", "policy_loss", "value_loss", "entropy", "approx_kl",
            "clipfrac", "explained_variance", "lr", "sps",
        ) + (("lagrange_lambda", "ep_cost_mean") if cfg.constrained else ())  # fmt: skip

    @property
    def num_updates(self) -> int:
        return self.config.num_updates

    def collect_rollout(self) -> list[EpisodeStats]:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def rollout(self) -> RolloutArrays:  # pragma: no cover - abstract
        raise NotImplementedError

    def compute_advantages(self) -> None:
        """GAE on ``r - lambda * cost`` (constrained) or ``r``, into the rollout's arrays."""
        data = self.rollout
        rewards, gammas = self.gae_inputs(data.rewards, data.costs, data.dts)
        adv, ret = data.gae(rewards, gammas, self.config.gae_lambda)
        data.advantages[:] = adv
        data.returns[:] = ret

    def rollout_batch(self) -> tuple[dict[str, torch.Tensor], int, np.ndarray, np.ndarray]:
        """The rollout's flat tensors, their number, and its values and returns."""
        data = self.rollout
        return data.t, len(data), data.values, data.returns

    def gae_inputs(self, rewards: np.ndarray, costs: np.ndarray,
                   dts: np.ndarray) -> tuple[np.ndarray, np.ndarray | float]:
        """The rewards GAE runs on (``r - lambda * cost`` when constrained, else ``r``) and the
        discount of each step (``gamma ** dt`` with ``per_second_discount``, else ``gamma``)."""
        cfg = self.config
        if cfg.constrained:
            rewards = rewards - self.lagrange_lambda * costs
        gammas = cfg.gamma ** dts.astype(np.float64) if cfg.per_second_discount else cfg.gamma
        return rewards, gammas

    def update(self) -> dict[str, float]:
        """``ppo_update`` over the rollout's transitions; loss statistics. With
        ``ent_coef_final`` the entropy weight moves linearly from ``ent_coef`` (first update)
        to it (last update)."""
        tensors, n, _, _ = self.rollout_batch()
        cfg = self.config
        if cfg.ent_coef_final is not None:
            done = (self.update_idx - 1) / max(1, cfg.num_updates - 1)
            cfg = replace(cfg, ent_coef=cfg.ent_coef + (cfg.ent_coef_final - cfg.ent_coef) * done)
        return ppo_update(self.policy, self.optimizer, tensors, n, cfg, self.torch_gen)

    def train_one_update(self) -> dict[str, float]:
        """Rollout, (dual update), advantages, PPO update; the diagnostics dict.

        Sets torch's thread count (1 for the rollout, ``torch_threads`` for the update);
        ``train()`` restores the caller's afterwards.
        """
        cfg = self.config
        self.update_idx += 1
        lr = cfg.lr
        if cfg.anneal_lr:
            done = (self.update_idx - 1) / cfg.num_updates
            lr = cfg.lr * (1.0 - (1.0 - cfg.lr_floor) * done)
        for group in self.optimizer.param_groups:
            group["lr"] = lr

        torch.set_num_threads(1)  # small batches: threads only add overhead
        episodes = self.collect_rollout()
        torch.set_num_threads(cfg.torch_threads)
        costs = [e.cost for e in episodes]
        if cfg.constrained:
            if costs:
                self.ep_cost_estimate = float(np.mean(costs))
            if self.ep_cost_estimate is not None:
                self.lagrange_lambda = lagrange_update(
                    self.lagrange_lambda, self.ep_cost_estimate, cfg.cost_limit, cfg.lagrange_lr
                )
        self.compute_advantages()
        stats = self.update()
        _, _, values, returns = self.rollout_batch()

        diag = {
            "global_step": self.global_step,
            "update": self.update_idx,
            "episodes": self.episodes,
            "return_mean": nanmean([e.ret for e in episodes]),
            "tsr": nanmean([e.success for e in episodes]),
            "tokens_mean": nanmean([e.tokens for e in episodes]),
            "cost_mean": nanmean(costs),
            "ep_len_mean": nanmean([e.length for e in episodes]),
            **stats,
            "explained_variance": explained_variance(values, returns),
            "lr": lr,
            "sps": self.global_step / max(time.perf_counter() - self._t0, 1e-9),
        }
        if cfg.constrained:
            diag["lagrange_lambda"] = self.lagrange_lambda
            est = self.ep_cost_estimate
            diag["ep_cost_mean"] = math.nan if est is None else est
        return {k: diag[k] for k in self.diag_keys}

    def train(self) -> OrchestrationPolicy:
        """Run ``num_updates`` updates (or until the callback returns False); the policy."""
        threads = torch.get_num_threads()
        self._t0 = time.perf_counter()
        try:
            self.policy.train()
            for _ in range(self.num_updates - self.update_idx):
                diag = self.train_one_update()
                if self.callback is not None and self.callback(diag) is False:
                    break
        finally:
            torch.set_num_threads(threads)
        self.policy.eval()
        return self.policy


class PPOTrainer(PPOLoop):
    """Owns the env pool, the policy, the optimiser and the Lagrange multiplier.

    ``make_env(i)`` builds env ``i`` of the pool. ``history`` (a ``HistorySpec``) says where the
    history slice lies in the observation; if None, the env's ``history_spec`` or
    ``history_slice`` attribute is used when it has one (``env_history_spec``). ``callback(diag)`` is called after every update with the diagnostics
    dict (keys: ``diag_keys``, described in ``DIAGNOSTICS``); returning False stops training.
    """

    def __init__(
        self,
        make_env: Callable[[int], gym.Env],
        config: PPOConfig,
        callback: Callable[[dict[str, float]], bool | None] | None = None,
        history: HistorySpec | Any | None = None,
        policy: OrchestrationPolicy | None = None,
    ):
        cfg = self.config = config
        self.callback = callback

        # Seeding, in one block: torch's global RNG (network init), a torch generator
        # (minibatch shuffles), a numpy generator (the seed of every env episode) and another
        # (action sampling in the rollouts).
        torch.manual_seed(cfg.seed)
        self.torch_gen = torch.Generator().manual_seed(cfg.seed)
        self.seed_rng = np.random.default_rng(cfg.seed)
        self.action_rng = np.random.default_rng([cfg.seed, 1])

        self.pool = EnvPool([make_env(i) for i in range(cfg.num_envs)], self.seed_rng)
        self.envs = self.pool.envs
        if history is None:
            history = env_history_spec(self.envs[0])
        if policy is None:
            policy = OrchestrationPolicy(
                self.pool.obs_dim,
                history=history,
                encoder=cfg.history_encoder,
                actor_hidden=cfg.actor_hidden,
                critic_hidden=cfg.critic_hidden,
                gru_hidden=cfg.gru_hidden,
            )
            set_think_prior(policy, cfg.think_prior)
        if policy.config.obs_dim != self.pool.obs_dim:
            raise ValueError(
                f"policy expects obs_dim {policy.config.obs_dim}, env gives {self.pool.obs_dim}"
            )
        self.policy = policy
        self.optimizer = make_optimizer(policy, cfg)
        self.buf = RolloutBuffer.allocate(cfg.n_steps, cfg.num_envs, self.pool.obs_dim)
        self._init_loop()

    # -- rollout --------------------------------------------------------------------------------

    def collect_rollout(self) -> list[EpisodeStats]:
        """Fill the buffer with ``n_steps`` steps of every env; return the finished episodes."""
        cfg, buf, pool, policy = self.config, self.buf, self.pool, self.policy
        if not self._started:
            pool.reset_all()
            self._started = True
        pool.finished = []
        buf.final_values.fill(0.0)
        sampler = RolloutSampler(policy, self.action_rng)  # the parameters of this update
        for t in range(cfg.n_steps):
            buf.obs[t] = pool.obs
            buf.masks[t] = pool.masks
            actions, buf.logp[t], buf.values[t] = sampler.act(pool.obs, pool.masks)
            buf.actions[t] = actions
            pool.step(actions)
            buf.rewards[t] = pool.rewards
            buf.costs[t] = pool.costs
            buf.dts[t] = pool.dts
            buf.terminated[t] = pool.terminated
            buf.truncated[t] = pool.truncated & ~pool.terminated
            if pool.truncated_idx:
                idx = pool.truncated_idx
                buf.final_values[t, idx] = sampler.value(pool.final_obs[idx])
        buf.last_values[:] = sampler.value(pool.obs)
        self.global_step += cfg.batch_size
        self.episodes += len(pool.finished)
        return pool.finished

    @property
    def rollout(self) -> RolloutBuffer:
        return self.buf

    def close(self) -> None:
        self.pool.close()
