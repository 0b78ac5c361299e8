"""PPO (and Lagrangian constrained PPO) for the orchestration policy, CleanRL style.

Every detail is in this file: an in-process pool of ``num_envs`` environments with manual
resets (the final observation of a truncated episode is kept and bootstrapped with its value),
one batched forward per step (``RolloutSampler``: numpy, the parameters of the update),
preallocated rollout buffers, GAE with per-step or per-second discounting, shuffled
minibatches, clipped surrogate, clipped value loss, entropy bonus, advantage normalisation,
grad-norm clip, optional target-KL stop, lr annealing, the update's matrix products in
float32 or bfloat16 (``update_dtype``), and the dual update
``lambda <- max(0, lambda + lr_lambda * (E[C] - C_max))`` of constrained PPO.

Driving it::

    trainer = PPOTrainer(make_env, PPOConfig(total_steps=200_000, seed=1), callback=log_row)
    policy = trainer.train()      # callback(diag) once per update; return False to stop early
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
import torch

from rarrl_des.rl.networks import ENCODERS, HistorySpec, OrchestrationPolicy, RolloutSampler
from rarrl_des.sim.actions import ACT, N_ACTIONS

#: The diagnostics of one update (the keys of ``callback(diag)``, the columns of a training log).
#: Episode statistics are over the episodes that finished during that update's rollout (NaN
#: if none did); losses are means over the update's minibatches.
DIAGNOSTICS: dict[str, str] = {
    "global_step": "environment steps collected so far (all envs)",
    "update": "index of this update, from 1",
    "episodes": "episodes finished so far (all envs)",
    "return_mean": "mean undiscounted episode return (the env's reward, not r - lambda * cost)",
    "tsr": "task success rate: mean of info['episode']['success']",
    "tokens_mean": "mean tokens per episode",
    "cost_mean": "mean reasoning cost per episode (info['episode']['cost'])",
    "ep_len_mean": "mean decision steps per episode",
    "policy_loss": "clipped surrogate loss",
    "value_loss": "(clipped) value loss, 0.5 * squared error",
    "entropy": "entropy of the masked 7-action distribution",
    "approx_kl": "KL(old || new) estimate, (ratio - 1) - log ratio, over the last epoch run",
    "clipfrac": "fraction of samples whose ratio left [1 - clip, 1 + clip]",
    "explained_variance": "1 - Var[returns - values] / Var[returns] of the rollout",
    "lr": "learning rate used in this update",
    "sps": "environment steps per second of wall-clock time since train() started",
    "lagrange_lambda": "(constrained) Lagrange multiplier after this update's dual step",
    "ep_cost_mean": "(constrained) E[C] used by the dual step (the last known if none finished)",
}


#: ``PPOConfig.update_dtype`` -> the autocast dtype of the update's forward (None: float32).
UPDATE_DTYPES: dict[str, torch.dtype | None] = {"float32": None, "bfloat16": torch.bfloat16}


def update_precision(cfg: PPOConfig) -> contextlib.AbstractContextManager:
    """The context the update's loss is computed in (``update_dtype``); backward runs outside."""
    dtype = UPDATE_DTYPES[cfg.update_dtype]
    return contextlib.nullcontext() if dtype is None else torch.autocast("cpu", dtype=dtype)


@dataclass
class PPOConfig:
    """Hyperparameters of PPO and constrained PPO (defaults: the paper / CleanRL)."""

    total_steps: int = 200_000
    """Environment steps to collect in total, summed over all envs (rounded down to whole
    updates of ``num_envs * n_steps``; at least one update)."""
    num_envs: int = 8
    """Environments stepped in-process, in lockstep (one batched forward per step)."""
    n_steps: int = 128
    """Rollout length per env; one update uses ``num_envs * n_steps`` transitions."""
    n_epochs: int = 4
    """Passes over each rollout."""
    minibatch_size: int = 256
    """Transitions per gradient step (the last minibatch of an epoch may be smaller)."""
    lr: float = 3e-4
    """Adam learning rate."""
    anneal_lr: bool = True
    """Decay the learning rate linearly to 0 over the updates."""
    gamma: float = 0.99
    """Discount per decision step (or per second of wall-clock time, see ``per_second_discount``)."""
    gae_lambda: float = 0.95
    """GAE lambda (per decision step)."""
    clip: float = 0.2
    """PPO ratio clip epsilon; also the value-clip range when ``clip_vloss``."""
    clip_vloss: bool = True
    """Clip the value update around the rollout's values (as in CleanRL / the PPO baselines)."""
    ent_coef: float = 0.01
    """Weight of the entropy bonus (entropy of the masked 7-action joint)."""
    vf_coef: float = 0.5
    """Weight of the value loss."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip."""
    target_kl: float | None = None
    """Stop the epochs of an update early once approx_kl exceeds this (None: never)."""
    norm_adv: bool = True
    """Normalise advantages per minibatch."""
    adam_eps: float = 1e-5
    """Adam epsilon."""
    per_second_discount: bool = False
    """False: gamma per step. True: gamma ** info["dt"] per step (semi-Markov, wall-clock)."""
    actor_hidden: tuple[int, ...] = (256, 256, 256)
    """Hidden layer sizes of the actor MLP."""
    critic_hidden: tuple[int, ...] = (256, 256, 256)
    """Hidden layer sizes of the critic MLP."""
    history_encoder: str = "pool"
    """How the history slice is encoded: "pool" (mean over pairs), "gru" or "flat"."""
    gru_hidden: int = 64
    """Hidden size of the GRU history encoder."""
    seed: int = 0
    """Seeds network init, action sampling, minibatch shuffles and every env episode seed."""
    update_dtype: str = "float32"
    """Precision of the update's matrix products: "float32", or "bfloat16" (``torch.autocast``:
    bfloat16 matrix products with float32 parameters, optimiser and losses). bfloat16 cuts the
    update's cost by about a third on CPUs with native bfloat16 (AVX512-BF16, AMX) and is much
    slower on CPUs without it; results differ from float32 runs."""
    torch_threads: int = 1
    """torch intra-op threads for the update phase of ``train()`` (restored afterwards). The
    rollout's forward passes (batches of ``num_envs`` rows) always run on one thread."""
    constrained: bool = False
    """Lagrangian constrained PPO on the expected episode reasoning cost (info["cost"])."""
    cost_limit: float = 0.0
    """C_max: the limit on the expected episode cost E[C]."""
    lagrange_lr: float = 0.01
    """eta_lambda: step size of the dual update."""
    lagrange_init: float = 0.0
    """Initial Lagrange multiplier."""

    def __post_init__(self) -> None:
        self.actor_hidden = tuple(int(h) for h in self.actor_hidden)
        self.critic_hidden = tuple(int(h) for h in self.critic_hidden)
        if self.num_envs < 1 or self.n_steps < 1 or self.n_epochs < 1:
            raise ValueError("num_envs, n_steps and n_epochs must be >= 1")
        if not 1 <= self.minibatch_size <= self.batch_size:
            raise ValueError(
                f"minibatch_size must be in [1, num_envs * n_steps = {self.batch_size}], "
                f"got {self.minibatch_size}"
            )
        if self.history_encoder not in ENCODERS:
            raise ValueError(f"history_encoder must be one of {ENCODERS}")
        if not 0.0 < self.gamma <= 1.0 or not 0.0 <= self.gae_lambda <= 1.0:
            raise ValueError("gamma must be in (0, 1] and gae_lambda in [0, 1]")
        if self.lagrange_lr < 0 or self.lagrange_init < 0:
            raise ValueError("lagrange_lr and lagrange_init must be >= 0")
        if self.update_dtype not in UPDATE_DTYPES:
            raise ValueError(
                f"update_dtype must be one of {sorted(UPDATE_DTYPES)}, got {self.update_dtype!r}")

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.n_steps

    @property
    def num_updates(self) -> int:
        return max(1, self.total_steps // self.batch_size)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["actor_hidden"] = list(self.actor_hidden)
        d["critic_hidden"] = list(self.critic_hidden)
        return d


# -- pure pieces (tested as arithmetic) ---------------------------------------------------------


def compute_gae(
    rewards: np.ndarray,
    values: np.ndarray,
    last_values: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    final_values: np.ndarray,
    gammas: np.ndarray | float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimates and returns for a [T, N] rollout.

    ``values[t]`` = V(s_t); ``last_values`` [N] = V of the observation after the last step;
    ``final_values[t]`` = V(final observation) where step t was truncated (ignored elsewhere);
    ``gammas`` = discount of each step (gamma, or gamma ** dt). The value after step t is
    0 if it terminated, V(final obs) if it was truncated, else V(s_{t+1}); the advantage
    recursion stops at every episode end. Returns ``(advantages, returns = advantages + values)``.
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    terminated = np.asarray(terminated, dtype=bool)
    truncated = np.asarray(truncated, dtype=bool)
    gammas = np.broadcast_to(np.asarray(gammas, dtype=np.float64), rewards.shape)
    next_values = np.concatenate((values[1:], np.asarray(last_values, np.float64)[None]), axis=0)
    next_values = np.where(truncated, final_values, next_values)
    next_values = np.where(terminated, 0.0, next_values)
    deltas = rewards + gammas * next_values - values
    carry = gammas * lam * ~(terminated | truncated)
    advantages = np.empty_like(deltas)
    last = np.zeros(rewards.shape[1:])
    for t in range(len(rewards) - 1, -1, -1):
        last = deltas[t] + carry[t] * last
        advantages[t] = last
    return advantages, advantages + values


def lagrange_update(lam: float, mean_cost: float, cost_limit: float, lr: float) -> float:
    """Projected dual ascent: ``max(0, lam + lr * (mean_cost - cost_limit))``."""
    return max(0.0, lam + lr * (mean_cost - cost_limit))


def explained_variance(y_pred: np.ndarray, y_true: np.ndarray) -> float:
    """1 - Var[y - y_pred] / Var[y]; NaN when Var[y] is 0."""
    var_y = float(np.var(y_true))
    return math.nan if var_y == 0 else 1.0 - float(np.var(y_true - y_pred)) / var_y


class LossTerms(NamedTuple):
    loss: torch.Tensor
    pg_loss: torch.Tensor
    v_loss: torch.Tensor
    entropy: torch.Tensor
    approx_kl: torch.Tensor
    clipfrac: torch.Tensor
    ratio: torch.Tensor


def ppo_loss(
    policy: OrchestrationPolicy,
    obs: torch.Tensor,
    masks: torch.Tensor,
    actions: torch.Tensor,
    old_logp: torch.Tensor,
    old_values: torch.Tensor,
    advantages: torch.Tensor,
    returns: torch.Tensor,
    cfg: PPOConfig,
) -> LossTerms:
    """Clipped surrogate + (clipped) value loss - entropy bonus for one minibatch."""
    new_logp, entropy, new_values = policy.evaluate_actions(obs, masks, actions)
    logratio = new_logp - old_logp
    ratio = logratio.exp()
    with torch.no_grad():
        approx_kl = ((ratio - 1) - logratio).mean()  # the low-variance k3 estimator
        clipfrac = ((ratio - 1.0).abs() > cfg.clip).float().mean()
    if cfg.norm_adv and len(advantages) > 1:
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    pg_loss = torch.max(
        -advantages * ratio, -advantages * ratio.clamp(1 - cfg.clip, 1 + cfg.clip)
    ).mean()
    if cfg.clip_vloss:
        v_clipped = old_values + (new_values - old_values).clamp(-cfg.clip, cfg.clip)
        v_loss = 0.5 * torch.max((new_values - returns) ** 2, (v_clipped - returns) ** 2).mean()
    else:
        v_loss = 0.5 * ((new_values - returns) ** 2).mean()
    ent = entropy.mean()
    loss = pg_loss - cfg.ent_coef * ent + cfg.vf_coef * v_loss
    return LossTerms(loss, pg_loss, v_loss, ent, approx_kl, clipfrac, ratio.detach())


def ppo_update(
    policy: OrchestrationPolicy,
    optimizer: torch.optim.Optimizer,
    batch: dict[str, torch.Tensor],
    n: int,
    cfg: PPOConfig,
    generator: torch.Generator,
) -> dict[str, float]:
    """``n_epochs`` passes of shuffled minibatches over the ``n`` transitions of ``batch``
    (flat tensors: obs, masks, actions, logp, values, advantages, returns); loss statistics
    (means over the minibatches; approx_kl over the last epoch run)."""
    sums = {"policy_loss": 0.0, "value_loss": 0.0, "entropy": 0.0, "clipfrac": 0.0}
    n_mb = 0
    epoch_kl: list[float] = []
    for _ in range(cfg.n_epochs):
        perm = torch.randperm(n, generator=generator)
        epoch_kl = []
        for start in range(0, n, cfg.minibatch_size):
            idx = perm[start : start + cfg.minibatch_size]
            with update_precision(cfg):
                terms = ppo_loss(
                    policy, batch["obs"][idx], batch["masks"][idx], batch["actions"][idx],
                    batch["logp"][idx], batch["values"][idx], batch["advantages"][idx],
                    batch["returns"][idx], cfg,
                )  # fmt: skip
            optimizer.zero_grad(set_to_none=True)
            terms.loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.max_grad_norm)
            optimizer.step()
            sums["policy_loss"] += terms.pg_loss.item()
            sums["value_loss"] += terms.v_loss.item()
            sums["entropy"] += terms.entropy.item()
            sums["clipfrac"] += terms.clipfrac.item()
            epoch_kl.append(terms.approx_kl.item())
            n_mb += 1
        if cfg.target_kl is not None and epoch_kl and epoch_kl[-1] > cfg.target_kl:
            break
    stats = {k: v / max(1, n_mb) for k, v in sums.items()}
    stats["approx_kl"] = float(np.mean(epoch_kl)) if epoch_kl else math.nan
    return stats


# -- environments -------------------------------------------------------------------------------


@dataclass
class EpisodeStats:
    """What one finished episode reports (``info["episode"]``, else the pool's own sums)."""

    ret: float
    length: int
    success: float
    tokens: float
    cost: float


class EnvPool:
    """``num_envs`` gymnasium envs stepped in-process, reset manually at each episode end.

    Step results land in preallocated arrays: ``obs`` / ``masks`` hold what the policy sees next
    (the reset observation after an episode ended), ``final_obs`` the last observation of
    episodes that were truncated in this step (listed in ``truncated_idx``) for bootstrapping.
    Every reset gets an explicit seed drawn from ``seed_rng``.
    """

    def __init__(self, envs: Sequence[gym.Env], seed_rng: np.random.Generator):
        self.envs = list(envs)
        self.seed_rng = seed_rng
        n = len(self.envs)
        space = self.envs[0].observation_space
        if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
            raise ValueError(f"observation space must be a 1-D Box, got {space}")
        act_space = self.envs[0].action_space
        if not isinstance(act_space, gym.spaces.Discrete) or act_space.n != N_ACTIONS:
            raise ValueError(f"action space must be Discrete({N_ACTIONS}), got {act_space}")
        self.obs_dim = int(space.shape[0])
        self.obs = np.zeros((n, self.obs_dim), dtype=np.float32)
        self.masks = np.ones((n, N_ACTIONS), dtype=bool)
        self.final_obs = np.zeros((n, self.obs_dim), dtype=np.float32)
        self.rewards = np.zeros(n, dtype=np.float32)
        self.costs = np.zeros(n, dtype=np.float32)
        self.dts = np.ones(n, dtype=np.float32)
        self.terminated = np.zeros(n, dtype=bool)
        self.truncated = np.zeros(n, dtype=bool)
        self.truncated_idx: list[int] = []
        self.finished: list[EpisodeStats] = []
        self._ret = np.zeros(n)
        self._len = np.zeros(n, dtype=np.int64)
        self._tok = np.zeros(n)
        self._cost = np.zeros(n)

    def _mask(self, i: int, info: dict) -> np.ndarray:
        mask = info.get("action_mask")
        if mask is None:
            env = self.envs[i]
            mask = env.action_masks() if hasattr(env, "action_masks") else np.ones(N_ACTIONS, bool)
        return mask

    def _reset(self, i: int) -> None:
        obs, info = self.envs[i].reset(seed=int(self.seed_rng.integers(0, 2**32)))
        self.obs[i] = obs
        self.masks[i] = self._mask(i, info)
        self._ret[i] = self._tok[i] = self._cost[i] = 0.0
        self._len[i] = 0

    def reset_all(self) -> None:
        for i in range(len(self.envs)):
            self._reset(i)
        if not self.masks[:, ACT].all():
            raise RuntimeError("env reported ACT as infeasible; ACT must always be feasible")

    def step(self, actions: np.ndarray) -> None:
        self.truncated_idx = []
        for i, env in enumerate(self.envs):
            obs, reward, terminated, truncated, info = env.step(int(actions[i]))
            cost = float(info.get("cost", 0.0))
            self.rewards[i], self.costs[i] = reward, cost
            self.dts[i] = info.get("dt", 1.0)
            self.terminated[i], self.truncated[i] = terminated, truncated
            self._ret[i] += reward
            self._len[i] += 1
            self._tok[i] += info.get("tokens", 0.0)
            self._cost[i] += cost
            if terminated or truncated:
                ep = info.get("episode") or {}
                self.finished.append(
                    EpisodeStats(
                        ret=float(ep.get("return", self._ret[i])),
                        length=int(ep.get("length", self._len[i])),
                        success=float(ep.get("success", math.nan)),
                        tokens=float(ep.get("tokens", self._tok[i])),
                        cost=float(ep.get("cost", self._cost[i])),
                    )
                )
                if truncated and not terminated:
                    self.final_obs[i] = obs
                    self.truncated_idx.append(i)
                self._reset(i)
            else:
                self.obs[i] = obs
                self.masks[i] = self._mask(i, info)
        if not self.masks[:, ACT].all():
            raise RuntimeError("env reported ACT as infeasible; ACT must always be feasible")

    def close(self) -> None:
        for env in self.envs:
            env.close()


# -- trainer ------------------------------------------------------------------------------------


def _nanmean(xs: list[float]) -> float:
    arr = np.asarray(xs, dtype=np.float64)
    return math.nan if arr.size == 0 or np.isnan(arr).all() else float(np.nanmean(arr))


@dataclass
class RolloutBuffer:
    """Preallocated [T, N] arrays of one rollout; torch tensors share their memory."""

    obs: np.ndarray
    masks: np.ndarray
    actions: np.ndarray
    logp: np.ndarray
    values: np.ndarray
    rewards: np.ndarray
    costs: np.ndarray
    dts: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    final_values: np.ndarray
    last_values: np.ndarray
    advantages: np.ndarray
    returns: np.ndarray
    t: dict[str, torch.Tensor] = field(default_factory=dict)

    @classmethod
    def allocate(cls, n_steps: int, num_envs: int, obs_dim: int) -> RolloutBuffer:
        shape = (n_steps, num_envs)
        f32 = dict(dtype=np.float32)
        buf = cls(
            obs=np.zeros((*shape, obs_dim), **f32),
            masks=np.ones((*shape, N_ACTIONS), dtype=bool),
            actions=np.zeros(shape, dtype=np.int64),
            logp=np.zeros(shape, **f32),
            values=np.zeros(shape, **f32),
            rewards=np.zeros(shape, **f32),
            costs=np.zeros(shape, **f32),
            dts=np.ones(shape, **f32),
            terminated=np.zeros(shape, dtype=bool),
            truncated=np.zeros(shape, dtype=bool),
            final_values=np.zeros(shape, **f32),
            last_values=np.zeros(num_envs, **f32),
            advantages=np.zeros(shape, **f32),
            returns=np.zeros(shape, **f32),
        )
        b = n_steps * num_envs
        buf.t = {  # flat [T*N, ...] views for the update, created once
            "obs": torch.from_numpy(buf.obs).view(b, obs_dim),
            "masks": torch.from_numpy(buf.masks).view(b, N_ACTIONS),
            "actions": torch.from_numpy(buf.actions).view(b),
            "logp": torch.from_numpy(buf.logp).view(b),
            "values": torch.from_numpy(buf.values).view(b),
            "advantages": torch.from_numpy(buf.advantages).view(b),
            "returns": torch.from_numpy(buf.returns).view(b),
        }
        return buf


def env_history_spec(env: gym.Env) -> HistorySpec | None:
    """The env's history layout: its ``history_spec`` or ``history_slice`` (offset, k, pair_dim)."""
    base = env.unwrapped
    for name in ("history_spec", "history_slice"):
        spec = getattr(base, name, None)
        if callable(spec):
            spec = spec()
        if spec is not None:
            return HistorySpec.coerce(spec)
    return None


def _adam(policy: torch.nn.Module, cfg: PPOConfig) -> torch.optim.Adam:
    """Adam; the fused CPU kernel (torch >= 2.4) where available, else the foreach one."""
    try:
        return torch.optim.Adam(policy.parameters(), lr=cfg.lr, eps=cfg.adam_eps, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(policy.parameters(), lr=cfg.lr, eps=cfg.adam_eps, foreach=True)


class PPOLoop:
    """The update loop both trainers share (``PPOTrainer``, ``rl.fleet.FleetPPOTrainer``):
    lr schedule, rollout, dual step of constrained PPO, advantages, PPO update, diagnostics.

    A subclass sets ``config``, ``callback``, ``policy``, ``optimizer`` and ``torch_gen``, calls
    ``_init_loop()``, and provides ``collect_rollout()`` (the finished episodes),
    ``compute_advantages()`` and ``rollout_batch()`` (the flat tensors of the rollout, their
    number, and the values and returns for the explained variance).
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

    def compute_advantages(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def rollout_batch(self) -> tuple[dict[str, torch.Tensor], int, np.ndarray, np.ndarray]:
        raise NotImplementedError  # pragma: no cover - abstract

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
        """``ppo_update`` over the rollout's transitions; loss statistics."""
        tensors, n, _, _ = self.rollout_batch()
        return ppo_update(self.policy, self.optimizer, tensors, n, self.config, self.torch_gen)

    def train_one_update(self) -> dict[str, float]:
        """Rollout, (dual update), advantages, PPO update; the diagnostics dict.

        Sets torch's thread count (1 for the rollout, ``torch_threads`` for the update);
        ``train()`` restores the caller's afterwards.
        """
        cfg = self.config
        self.update_idx += 1
        lr = cfg.lr
        if cfg.anneal_lr:
            lr = cfg.lr * (1.0 - (self.update_idx - 1) / cfg.num_updates)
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
            "return_mean": _nanmean([e.ret for e in episodes]),
            "tsr": _nanmean([e.success for e in episodes]),
            "tokens_mean": _nanmean([e.tokens for e in episodes]),
            "cost_mean": _nanmean(costs),
            "ep_len_mean": _nanmean([e.length for e in episodes]),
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
        if policy.config.obs_dim != self.pool.obs_dim:
            raise ValueError(
                f"policy expects obs_dim {policy.config.obs_dim}, env gives {self.pool.obs_dim}"
            )
        self.policy = policy
        self.optimizer = _adam(policy, cfg)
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

    def compute_advantages(self) -> None:
        """GAE on ``r - lambda * cost`` (constrained) or ``r``, into the buffer."""
        cfg, buf = self.config, self.buf
        rewards, gammas = self.gae_inputs(buf.rewards, buf.costs, buf.dts)
        adv, ret = compute_gae(
            rewards, buf.values, buf.last_values, buf.terminated, buf.truncated,
            buf.final_values, gammas, cfg.gae_lambda,
        )  # fmt: skip
        buf.advantages[:] = adv
        buf.returns[:] = ret

    def rollout_batch(self) -> tuple[dict[str, torch.Tensor], int, np.ndarray, np.ndarray]:
        """The buffer's flat tensors, their number, and its values and returns."""
        return self.buf.t, self.config.batch_size, self.buf.values, self.buf.returns

    def close(self) -> None:
        self.pool.close()
