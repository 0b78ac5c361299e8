"""PPO (and Lagrangian constrained PPO) for the orchestration policy, CleanRL style.

The arithmetic lives here: the config, GAE, the clipped losses, the update over shuffled
minibatches and the dual step; ``rl.rollout`` holds the environment pool and the buffers, and
``rl.trainer`` the loop. Every detail, in those three files: an in-process pool of ``num_envs`` environments with manual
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
from dataclasses import asdict, dataclass
from typing import Any, NamedTuple

import numpy as np
import torch

from rarrl_des.rl.networks import ENCODERS, OrchestrationPolicy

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
    """Decay the learning rate linearly to ``lr_floor x lr`` over the updates."""
    lr_floor: float = 0.1
    """Where annealing ends, as a fraction of ``lr``: not 0, so the last updates still learn
    (issue 12: annealed to 0, training stopped before the plateau)."""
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
    ent_coef_final: float | None = None
    """Where the entropy weight ends, linearly over the updates from ``ent_coef`` (None:
    constant)."""
    think_prior: float = 6.0 / 7.0
    """A fresh policy's P(think) (``networks.set_think_prior``): 6/7 (``THINK_PRIORS["uniform"]``,
    the default, D65), a joint uniform over the 7 actions, or 0.5, the factored head's even start."""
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
    lagrange_lr: float = 0.1
    """eta_lambda: step size of the dual update (per update, costs in kilo-tokens; 0.1 meets
    C_max within a few per cent in 60k steps where 0.01 never binds: D66)."""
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


def make_optimizer(policy: torch.nn.Module, cfg: PPOConfig) -> torch.optim.Adam:
    """Adam; the fused CPU kernel (torch >= 2.4) where available, else the foreach one."""
    try:
        return torch.optim.Adam(policy.parameters(), lr=cfg.lr, eps=cfg.adam_eps, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(policy.parameters(), lr=cfg.lr, eps=cfg.adam_eps, foreach=True)
