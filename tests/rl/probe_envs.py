"""Tiny environments with known answers, shaped like the rarrl-des adapter.

Each has a float32 Box observation, ``Discrete(7)`` actions, ``info["action_mask"]`` on reset
and step, ``action_masks()``, ``info["dt"|"cost"|"tokens"]`` on every step and
``info["episode"]`` at the end. The last observation feature is a constant 1 (a zero
observation would leave only the biases to learn). A masked action is executed as ACT and counted in
``masked_taken`` (a learner that respects masks leaves it at 0).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from rarrl_des.rl.ppo import PPOConfig
from rarrl_des.sim.actions import ACT, N_ACTIONS


class ProbeEnv(gym.Env):
    """Bookkeeping shared by the probes; subclasses define the state, reward and end."""

    metadata = {"render_modes": []}
    obs_dim = 4

    def __init__(self) -> None:
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (self.obs_dim,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(N_ACTIONS)
        self.masked_taken = 0
        self.action_counts = np.zeros(N_ACTIONS, dtype=np.int64)
        self._mask = np.ones(N_ACTIONS, dtype=bool)
        self._obs = np.zeros(self.obs_dim, dtype=np.float32)
        self.t = 0

    # subclass hooks ----------------------------------------------------------------------------
    def _start(self) -> None:
        """Draw the first state into ``self._obs`` / ``self._mask``."""

    def _transition(self, action: int) -> tuple[float, bool, bool, float, float]:
        """Apply ``action``; return (reward, terminated, truncated, dt, cost)."""
        raise NotImplementedError

    # gymnasium API -----------------------------------------------------------------------------
    def action_masks(self) -> np.ndarray:
        return self._mask.copy()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.t = 0
        self._ret = self._cost = self._tokens = 0.0
        self._mask = np.ones(N_ACTIONS, dtype=bool)
        self._obs = np.zeros(self.obs_dim, dtype=np.float32)
        self._obs[-1] = 1.0
        self._start()
        return self._obs.copy(), {"action_mask": self._mask.copy()}

    def step(self, action):
        action = int(action)
        if not self._mask[action]:
            self.masked_taken += 1
            action = ACT
        self.action_counts[action] += 1
        reward, terminated, truncated, dt, cost = self._transition(action)
        self.t += 1
        tokens = 256.0 * cost
        self._ret += reward
        self._cost += cost
        self._tokens += tokens
        info = {"action_mask": self._mask.copy(), "dt": dt, "cost": cost, "tokens": tokens}
        if terminated or truncated:
            info["episode"] = {
                "return": self._ret,
                "length": self.t,
                "r": self._ret,  # the keys SB3's logger reads
                "l": self.t,
                "success": float(terminated),
                "tokens": self._tokens,
                "cost": self._cost,
            }
        return self._obs.copy(), float(reward), terminated, truncated, info


class ConstantRewardEnv(ProbeEnv):
    """One step, constant observation, reward 1: V = 1."""

    def _transition(self, action):
        return 1.0, True, False, 1.0, 0.0


class ObsDependentRewardEnv(ProbeEnv):
    """One step; observation ``[s, 0, 0, 1]`` with s = +-1 at random; reward s: V(s) = s."""

    def _start(self):
        self._obs[0] = 1.0 if self.np_random.random() < 0.5 else -1.0

    def _transition(self, action):
        return float(self._obs[0]), True, False, 1.0, 0.0


class TwoStepEnv(ProbeEnv):
    """Step 0 (obs ``[0, ...]``) pays 0 and lasts ``dt0`` s; step 1 (obs ``[1, ...]``) pays 1.

    V(s0) = gamma * 1 with per-step discounting, gamma ** dt0 with per-second discounting.
    """

    dt0 = 2.0

    def _transition(self, action):
        if self.t == 0:
            self._obs[0] = 1.0
            return 0.0, False, False, self.dt0, 0.0
        return 1.0, True, False, 0.5, 0.0


class TruncatedEnv(ProbeEnv):
    """Reward 1 every step, constant observation, never terminates, truncated after 3 steps.

    Bootstrapping the truncation with V(final obs) makes V = 1 / (1 - gamma) everywhere;
    treating the truncation as terminal would give a smaller value.
    """

    horizon = 3

    def _transition(self, action):
        return 1.0, False, self.t + 1 >= self.horizon, 1.0, 0.0


class TimeLimitEnv(ProbeEnv):
    """Reward 1 every step for 3 steps; observation ``[t / 3, ...]`` shows the time, so the
    time limit is the MDP's end: the adapter's rule (``rl.env.episode_end``) makes it terminal
    and the correct value at the limit is 0: V(t) = sum of the rewards left, V(2/3) = 1.
    (Bootstrapped, the last step's target would be 1 + gamma * V(limit) instead.)"""

    horizon = 3

    def _transition(self, action):
        from types import SimpleNamespace

        from rarrl_des.rl.env import episode_end

        self._obs[0] = (self.t + 1) / self.horizon
        cut = self.t + 1 >= self.horizon  # the world's record: the task did not end, time ran out
        rec = SimpleNamespace(terminated=False, truncated=cut)
        terminated, truncated = episode_end(rec, time_observed=True)
        return 1.0, terminated, truncated, 1.0, 0.0


class ActionDependentRewardEnv(ProbeEnv):
    """One step; ``REWARDS[action]``. With obs ``[1, ...]`` (half the episodes) the best action
    6 is masked, so the best feasible one is 5; with obs ``[0, ...]`` it is 6."""

    REWARDS = np.array([0.0, 0.1, 0.2, 0.3, 0.4, 0.8, 1.0])

    def _start(self):
        if self.np_random.random() < 0.5:
            self._obs[0] = 1.0
            self._mask[6] = False

    def _transition(self, action):
        return float(self.REWARDS[action]), True, False, 1.0, 0.0


class CostlyThinkingEnv(ProbeEnv):
    """Five steps; observation ``[t / 5, ...]``. Any THINK pays reward 0.2 and cost 1, ACT pays
    0 and costs 0, so the unconstrained optimum thinks every step (episode cost 5)."""

    horizon = 5

    def _start(self):
        self._obs[0] = 0.0

    def _transition(self, action):
        think = action != ACT
        self._obs[0] = (self.t + 1) / self.horizon
        done = self.t + 1 >= self.horizon
        return (0.2 if think else 0.0), done, False, 1.0, (1.0 if think else 0.0)


ALL_PROBES = (
    ConstantRewardEnv,
    ObsDependentRewardEnv,
    TwoStepEnv,
    TruncatedEnv,
    TimeLimitEnv,
    ActionDependentRewardEnv,
    CostlyThinkingEnv,
)


def small_config(**overrides) -> PPOConfig:
    """A PPO config sized for the probe envs (about a second on one core); defaults elsewhere."""
    kw = dict(
        total_steps=4 * 32 * 20,
        num_envs=4,
        n_steps=32,
        minibatch_size=64,
        actor_hidden=(64, 64),
        critic_hidden=(64, 64),
        lr=1e-3,
        seed=0,
    )
    kw.update(overrides)
    return PPOConfig(**kw)
