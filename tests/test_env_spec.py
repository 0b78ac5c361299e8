"""Issue 16: ``check_env`` of an adapter built directly (``rl.env.make_env``, or the
``OrchestrationEnv`` class) has nothing to warn about: the adapter carries a spec that remakes
it, as the checker expects (before: "Not able to test alternative render modes due to the
environment not having a spec")."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
from conftest import SCENARIOS
from gymnasium.utils.env_checker import check_env

from rarrl_des.rl.env import SPEC_ID, OrchestrationEnv, make_env
from rarrl_des.scenario import load_scenario, world_config


def _checked(env) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning of the checker fails the test
        check_env(env)


def test_check_env_of_make_env_and_of_the_class_warns_nothing():
    env = make_env(SCENARIOS / "runtime_delivery.yaml")
    _checked(env)
    assert env.spec is not None and env.spec.id == SPEC_ID
    cfg = world_config(load_scenario(SCENARIOS / "abstract_decomposition.yaml"))
    _checked(OrchestrationEnv(cfg, split="validation", seed=3))


def test_the_spec_remakes_the_same_adapter():
    env = make_env(SCENARIOS / "runtime_delivery.yaml", split="test", seed=5)
    again = env.spec.make().unwrapped
    assert isinstance(again, OrchestrationEnv) and again.split == "test"
    assert again.feature_names == env.feature_names
    a, _ = env.reset(seed=11)
    b, _ = again.reset(seed=11)
    np.testing.assert_array_equal(a, b)
    for _ in range(5):
        action = 0  # ACT is always allowed
        ra, rb = env.step(action), again.step(action)
        np.testing.assert_array_equal(ra[0], rb[0])
        assert ra[1:4] == rb[1:4]
        if ra[2] or ra[3]:
            break
    # A registered id keeps its own spec.
    import rarrl_des.envs  # noqa: F401 - registers the ids

    assert gym.make("rarrl-des/Delivery-v0").unwrapped.spec.id == "rarrl-des/Delivery-v0"
