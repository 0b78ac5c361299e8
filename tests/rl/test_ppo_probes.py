"""Learning tests on probe envs with known answers (the SB3 probe-env idea), and env checks."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from rarrl_des.rl.trainer import PPOTrainer

from .probe_envs import (
    ALL_PROBES,
    ActionDependentRewardEnv,
    ConstantRewardEnv,
    ObsDependentRewardEnv,
    TimeLimitEnv,
    TruncatedEnv,
    TwoStepEnv,
    small_config,
)


def obs(*first: float, dim: int = 4) -> torch.Tensor:
    """Probe observations ``[x, 0, ..., 1]`` for each x."""
    o = torch.zeros(len(first), dim)
    o[:, 0] = torch.tensor(first)
    o[:, -1] = 1.0
    return o


def train(env_cls, **overrides) -> PPOTrainer:
    trainer = PPOTrainer(lambda i: env_cls(), small_config(**overrides))
    trainer.train()
    return trainer


def values(trainer: PPOTrainer, o: torch.Tensor) -> np.ndarray:
    with torch.no_grad():
        return trainer.policy.value(o).numpy()


@pytest.mark.parametrize("env_cls", ALL_PROBES, ids=lambda c: c.__name__)
def test_probe_envs_pass_the_gymnasium_and_sb3_checkers(env_cls):
    from gymnasium.utils.env_checker import check_env as gym_check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # advisory warnings (e.g. unnormalised spaces)
        gym_check_env(env_cls(), skip_render_check=True)
        sb3_check_env(env_cls(), warn=True)
    env = env_cls()
    o, info = env.reset(seed=0)
    assert o.dtype == np.float32 and env.observation_space.contains(o)
    assert info["action_mask"].dtype == bool and info["action_mask"][0]
    for _ in range(10):
        o, r, term, trunc, info = env.step(0)
        assert {"action_mask", "dt", "cost", "tokens"} <= info.keys()
        if term or trunc:
            assert {"return", "length", "success", "tokens", "cost"} <= info["episode"].keys()
            o, info = env.reset()


def test_constant_reward_value():
    t = train(ConstantRewardEnv)
    assert values(t, obs(0.0))[0] == pytest.approx(1.0, abs=0.02)


@pytest.mark.parametrize("update_dtype", ["float32", "bfloat16"])
def test_observation_dependent_value(update_dtype):
    t = train(ObsDependentRewardEnv, update_dtype=update_dtype)
    np.testing.assert_allclose(values(t, obs(1.0, -1.0)), [1.0, -1.0], atol=0.02)


def test_two_step_discounting_per_step():
    t = train(TwoStepEnv, gamma=0.9)
    v0, v1 = values(t, obs(0.0, 1.0))
    assert v1 == pytest.approx(1.0, abs=0.02)
    assert v0 == pytest.approx(0.9 * 1.0, abs=0.02)


def test_two_step_discounting_per_second():
    t = train(TwoStepEnv, gamma=0.9, per_second_discount=True)
    v0, v1 = values(t, obs(0.0, 1.0))
    assert v1 == pytest.approx(1.0, abs=0.02)
    assert v0 == pytest.approx(0.9**TwoStepEnv.dt0, abs=0.02)  # 0.81, not 0.9


def test_truncation_is_bootstrapped():
    """Reward 1 forever, cut at 3 steps: V = 1/(1-gamma) = 2 (treated as terminal: ~1.4)."""
    t = train(TruncatedEnv, gamma=0.5)
    assert values(t, obs(0.0))[0] == pytest.approx(2.0, abs=0.05)


@pytest.mark.slow
def test_a_time_limit_the_observation_shows_is_terminal_and_valued_0():
    """Reward 1 for 3 steps, time in the observation, gamma 0.5: V = 1.75, 1.5, 1 (the value
    at the limit is 0: no bootstrap). Every ended step's GAE target is its reward exactly."""
    t = train(TimeLimitEnv, gamma=0.5, total_steps=4 * 32 * 80)
    np.testing.assert_allclose(values(t, obs(0.0, 1 / 3, 2 / 3)), [1.75, 1.5, 1.0], atol=0.05)
    t.collect_rollout()
    t.compute_advantages()
    buf = t.buf
    ended = buf.terminated
    assert ended.any() and not buf.truncated.any()
    np.testing.assert_allclose(buf.returns[ended], buf.rewards[ended], rtol=0, atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("update_dtype", ["float32", "bfloat16"])
def test_action_dependent_reward_learns_the_best_feasible_action(update_dtype):
    t = train(ActionDependentRewardEnv, total_steps=4 * 32 * 40, update_dtype=update_dtype)
    o = obs(0.0, 1.0)
    mask = torch.ones(2, 7, dtype=torch.bool)
    mask[1, 6] = False  # what the env masks when obs[0] == 1
    with torch.no_grad():
        p = t.policy.joint_logits(o, mask).exp().numpy()
    assert p[0, 6] > 0.95  # best action when feasible
    assert p[1, 5] > 0.95 and p[1, 6] == 0.0  # best feasible one when 6 is masked
    assert sum(env.masked_taken for env in t.envs) == 0  # never sampled a masked action
    assert sum(env.action_counts[6] for env in t.envs) > 0
