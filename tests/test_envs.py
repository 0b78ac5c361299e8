"""Gymnasium registration: one id per shipped task; check_env has nothing to warn about; the
registering import loads no torch."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium as gym
import pytest
from gymnasium.utils.env_checker import check_env

import rarrl_des.envs as envs


@pytest.mark.parametrize("env_id", sorted(envs.ENV_IDS))
def test_every_shipped_task_has_an_id_that_passes_check_env(env_id):
    env = gym.make(env_id)
    assert env.spec is not None and env.spec.id == env_id
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)


@pytest.mark.slow
def test_the_module_prefix_registers_without_an_import_and_without_torch():
    code = ("import sys, gymnasium as gym; env = gym.make('rarrl_des.envs:rarrl-des/Delivery-v0');"
            " env.reset(seed=0); print(env.spec.id, 'torch' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["rarrl-des/Delivery-v0", "False"]
