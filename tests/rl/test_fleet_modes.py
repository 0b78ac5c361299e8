"""A fleet's learned episodes are the same whether a run records them or not (issue 27).

``experiment.jobs`` plays a deterministic learned policy's recorded episode inline
(``World.run`` with ``LearnedDecider``s) and the others driven (``run_batched``); the driver
says the two modes may order same-instant decisions of a fleet differently. On the shipped
fleet world, FIFO and by priority, they give the same records: this keeps it so."""

from __future__ import annotations

import pytest
import torch
from conftest import SCENARIOS

from rarrl_des.policies.learned import LearnedDecider, run_batched
from rarrl_des.rl.networks import OrchestrationPolicy, set_think_prior
from rarrl_des.scenario import load_scenario, nominal_scenario, world_config
from rarrl_des.sim.rng import episode_seed_key
from rarrl_des.sim.world import World


@pytest.mark.parametrize("sets", [[], ["llm.discipline=priority", "fleet.priority_by_robot=true"]],
                         ids=["fifo", "priority"])
def test_recorded_and_driven_fleet_episodes_are_identical(sets):
    cfg = world_config(nominal_scenario(load_scenario(SCENARIOS / "fleet_contention.yaml",
                                                      overrides=sets)))
    assert cfg.robots > 1
    torch.manual_seed(0)
    policy = OrchestrationPolicy(len(cfg.feature_names()))
    with torch.no_grad():  # a head that reads the state: decisions vary with it
        policy.policy_head.weight.normal_(0.0, 0.5)
    set_think_prior(policy, 0.75)  # and thinks about as often as it acts
    policy.eval()
    keys = [episode_seed_key("test", 0, e) for e in range(50)]
    driven = run_batched(cfg, keys, policy)
    for key, recs in zip(keys, driven, strict=True):
        inline = World(cfg, key, [LearnedDecider(policy, "ppo") for _ in range(cfg.robots)]).run()
        assert [r.as_dict() for r in inline] == [r.as_dict() for r in recs]
    tokens = [r.tokens for recs in driven for r in recs]
    assert 0 < sum(t == 0 for t in tokens) < len(tokens)  # some robots think, some do not
