"""Shared settings for the RL tests: small, fast PPO configurations for the probe envs."""

from __future__ import annotations

import pytest
import torch

from rarrl_des.rl.ppo import PPOConfig


def small_config(**overrides) -> PPOConfig:
    """A PPO config sized for probe envs (seconds on one core); defaults elsewhere."""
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


@pytest.fixture
def config_factory():
    return small_config


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """The tests are timed on 2 shared cores: one intra-op thread, restored afterwards."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
