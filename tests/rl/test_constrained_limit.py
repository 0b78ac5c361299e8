"""Constrained PPO as issue 12 asks: the task reward without the token price (the Lagrangian
prices the cost alone), and C_max settable relative to Full Reasoning's spend."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from conftest import SCENARIOS

from rarrl_des.rl.env import make_env
from rarrl_des.rl.spec import rarrl_partner, spec_for
from rarrl_des.rl.train import (
    FULL_COST_EPISODES,
    full_reasoning_cost,
    train_policy,
    without_token_price,
)
from rarrl_des.scenario import condition_scenarios, load_scenario, scenario_from_dict
from rarrl_des.sim.actions import FULL_REASONING
from rarrl_des.sim.rng import episode_seed_sequence


def _scenario(cost_limit, lam_tokens: float = 0.5):
    d = load_scenario(SCENARIOS / "runtime_delivery.yaml").model_dump(mode="json")
    d["policies"] = [{"kind": "constrained_ppo", "train_steps": 2048, "cost_limit": cost_limit}]
    d["evaluation"]["reference"] = None
    d["conditions"] = []
    d["reward"]["lam_tokens"] = lam_tokens
    d["budget"]["tokens"] = 6000.0
    return scenario_from_dict(d, source=SCENARIOS / "runtime_delivery.yaml")


def test_a_relative_cost_limit_is_its_own_cache_key():
    half, full = _scenario({"relative_to_full": 0.5}), _scenario({"relative_to_full": 1.0})
    s_half = spec_for(half.policies[0], half)
    assert s_half.cost_limit is None and s_half.cost_limit_relative == 0.5
    assert s_half.key("w") != spec_for(full.policies[0], full).key("w")
    absolute = _scenario(2.0)
    s_abs = spec_for(absolute.policies[0], absolute)
    assert s_abs.cost_limit == 2.0 and s_abs.cost_limit_relative is None


def test_lagrange_lr_reaches_the_trainer_and_is_its_own_cache_key():
    from rarrl_des.errors import ScenarioError
    from rarrl_des.rl.ppo import PPOConfig
    from rarrl_des.rl.train import ppo_config

    base = _scenario(1.0)
    d = base.model_dump(mode="json")
    d["policies"][0]["lagrange_lr"] = 0.5
    fast = scenario_from_dict(d, source=SCENARIOS / "runtime_delivery.yaml")
    s_base, s_fast = spec_for(base.policies[0], base), spec_for(fast.policies[0], fast)
    # the default dual step (D66) is in the key, so no checkpoint of the old 0.01 (keyed
    # without it) is reused
    assert PPOConfig.lagrange_lr == 0.1
    assert s_base.lagrange_lr == 0.1 and s_fast.lagrange_lr == 0.5
    assert s_base.key("w") != s_fast.key("w")
    assert s_base.key("w") != replace(s_base, lagrange_lr=None).key("w")
    # a ppo entry has no dual step: its key is that of every training before lagrange_lr
    d_ppo = base.model_dump(mode="json")
    d_ppo["policies"][0]["kind"] = "ppo"
    ppo = scenario_from_dict(d_ppo, source=SCENARIOS / "runtime_delivery.yaml")
    s_ppo = spec_for(ppo.policies[0], ppo)
    assert s_ppo.lagrange_lr is None
    # the RARRL training whose cost is the C_max of a constrained entry without one is that
    # entry's ppo twin, dual step and all (not a training of its own)
    free = _scenario(None)
    assert rarrl_partner(spec_for(free.policies[0], free)).key("w") == s_ppo.key("w")
    assert ppo_config(s_fast, cost_limit=1.0).lagrange_lr == 0.5
    assert ppo_config(s_base, cost_limit=1.0).lagrange_lr == PPOConfig.lagrange_lr
    d["policies"][0]["kind"] = "ppo"
    with pytest.raises(ScenarioError, match="lagrange_lr"):
        scenario_from_dict(d, source=SCENARIOS / "runtime_delivery.yaml")


def test_full_reasoning_cost_is_always_thinkings_mean_cost_through_the_adapter():
    """The same train-split episodes played through the adapter with THINK(both, 2) always."""
    nominal = condition_scenarios(_scenario({"relative_to_full": 1.0}))[0][1]
    env = make_env(nominal, split="train")
    costs = []
    for e in range(FULL_COST_EPISODES):
        _, info = env.reset(options={"episode_seed": episode_seed_sequence("train", 0, e)})
        done = False
        while not done:
            _, _, term, trunc, info = env.step(FULL_REASONING)
            done = term or trunc
        costs.append(info["episode"]["cost"])
    assert full_reasoning_cost(nominal) == pytest.approx(float(np.mean(costs)), rel=1e-12)


def test_constrained_training_world_has_no_token_price():
    """Rewards of the same episode differ by exactly lam_tokens * tokens / B per step."""
    nominal = condition_scenarios(_scenario({"relative_to_full": 1.0}, lam_tokens=0.5))[0][1]
    priced, unpriced = make_env(nominal), make_env(without_token_price(nominal))
    assert without_token_price(nominal).reward.lam_tokens == 0.0
    ss = episode_seed_sequence("train", 0, 3)
    for env in (priced, unpriced):
        env.reset(options={"episode_seed": ss})
    done, diffs, tokens = False, [], []
    while not done:
        _, r1, term, trunc, info = priced.step(FULL_REASONING)
        _, r2, *_ = unpriced.step(FULL_REASONING)
        diffs.append(r2 - r1)
        tokens.append(info["tokens"])
        done = term or trunc
    np.testing.assert_allclose(diffs, 0.5 * np.array(tokens) / 6000.0, rtol=1e-9, atol=1e-12)
    assert sum(tokens) > 0


@pytest.mark.slow
def test_training_with_a_relative_limit_uses_that_multiple_of_full_reasonings_cost(tmp_path):
    scn = _scenario({"relative_to_full": 0.5})
    spec = spec_for(scn.policies[0], scn)
    trained = train_policy(scn, spec, tmp_path / "t")
    used = json.loads((trained.checkpoint.parent / "train_spec.json").read_text())
    nominal = condition_scenarios(scn)[0][1]
    assert used["cost_limit_used"] == pytest.approx(0.5 * full_reasoning_cost(nominal), rel=1e-12)
    assert used["cost_limit_used"] > 0
