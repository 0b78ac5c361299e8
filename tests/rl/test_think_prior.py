"""``think_prior`` (a learned entry's key): a fresh policy's P(think), "even" (1/2, the factored
head's zero-bias start, the default before D65) or "uniform" (6/7, the default: the initial
joint uniform over the 7 actions, as a flat 7-way categorical starts). It is part of the
training's cache key, and "even" keeps every key of before."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import SCENARIOS

from rarrl_des.errors import ScenarioError
from rarrl_des.rl.cache import training_jobs
from rarrl_des.rl.env import make_env
from rarrl_des.rl.networks import THINK_PRIORS
from rarrl_des.rl.ppo import PPOConfig
from rarrl_des.rl.spec import TrainSpec
from rarrl_des.rl.trainer import PPOTrainer
from rarrl_des.scenario import load_scenario, scenario_from_dict


def _trainer(prior: float) -> PPOTrainer:
    scn = load_scenario(SCENARIOS / "runtime_delivery.yaml")
    cfg = PPOConfig(total_steps=128, num_envs=2, n_steps=64, minibatch_size=64, seed=0,
                    think_prior=prior)
    return PPOTrainer(lambda i: make_env(scn, split="train", seed=i), cfg)


@pytest.mark.parametrize("name", ["even", "uniform"])
def test_a_fresh_policy_thinks_with_the_prior(name):
    tr = _trainer(THINK_PRIORS[name])
    obs = torch.as_tensor(np.random.default_rng(0).random((64, tr.pool.obs_dim)), dtype=torch.float32)
    with torch.no_grad():
        p = tr.policy.joint_logits(obs).exp()
    tr.close()
    think = p[:, 1:].sum(1)
    # the head's weights are orthogonal with gain 0.01: the prior holds to ~1e-2
    assert torch.allclose(think, torch.full_like(think, THINK_PRIORS[name]), atol=0.02)
    if name == "uniform":
        assert torch.allclose(p, torch.full_like(p, 1 / 7), atol=0.02)


def test_even_leaves_the_weights_as_they_were():
    a, b = _trainer(0.5), _trainer(THINK_PRIORS["even"])
    sa, sb = a.policy.state_dict(), b.policy.state_dict()
    a.close(), b.close()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert torch.count_nonzero(sa["policy_head.bias"]) == 0


def test_think_prior_is_in_the_cache_key_and_even_keeps_the_old_keys():
    assert TrainSpec(kind="ppo", variant="full", steps=2048, seed=0, think_prior="even").key(
        "abc") == "b7848b259a40f3d7"  # (the key from before think_prior existed)
    assert TrainSpec(kind="ppo", variant="full", steps=2048, seed=0).think_prior == "uniform"
    d = load_scenario(SCENARIOS / "runtime_delivery.yaml").model_dump(mode="json")
    d["policies"] = [{"kind": "ppo", "think_prior": "even"}, {"kind": "ppo", "name": "u"}]
    d["conditions"] = []
    d["evaluation"]["reference"] = "ppo"
    a, b = training_jobs(scenario_from_dict(d, source=SCENARIOS / "runtime_delivery.yaml"))
    assert b.spec.think_prior == "uniform" and a.checkpoint().parent != b.checkpoint().parent
    d["policies"] = [{"kind": "ppo", "think_prior": "flat"}]
    with pytest.raises(ScenarioError, match="think_prior"):
        scenario_from_dict(d, source=SCENARIOS / "runtime_delivery.yaml")
