"""Rollout collection for ``rl.trainer``: an in-process pool of gymnasium envs with manual
resets (the final observation of a truncated episode is kept for bootstrapping) and the
preallocated rollout buffer."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
import torch

from rarrl_des.rl.networks import HistorySpec
from rarrl_des.rl.ppo import compute_gae
from rarrl_des.sim.actions import ACT, N_ACTIONS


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


def nanmean(xs: list[float]) -> float:
    arr = np.asarray(xs, dtype=np.float64)
    return math.nan if arr.size == 0 or np.isnan(arr).all() else float(np.nanmean(arr))


@dataclass(kw_only=True)
class RolloutArrays:
    """One rollout's transitions as arrays, what both trainers' updates read: [T, N] for the
    in-process envs (``RolloutBuffer``), flat in decision order for a fleet
    (``rl.fleet_batch.FleetBatch``). ``t`` holds flat torch views of the update's arrays;
    ``gae`` computes advantages and returns, each kind along its own trajectories (an env's
    column, a robot's transitions)."""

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

    def __len__(self) -> int:
        return self.rewards.size

    def gae(self, rewards: np.ndarray, gammas: np.ndarray | float,
            lam: float) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - abstract
        """``(advantages, returns)`` of these transitions for ``rewards`` and ``gammas``."""
        raise NotImplementedError


@dataclass(kw_only=True)
class RolloutBuffer(RolloutArrays):
    """Preallocated [T, N] arrays of one rollout; torch tensors share their memory."""

    def gae(self, rewards: np.ndarray, gammas: np.ndarray | float,
            lam: float) -> tuple[np.ndarray, np.ndarray]:
        return compute_gae(rewards, self.values, self.last_values, self.terminated,
                           self.truncated, self.final_values, gammas, lam)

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


