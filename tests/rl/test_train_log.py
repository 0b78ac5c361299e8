"""The training log's periodic validation-seed evaluation: what the learning curve draws."""

from __future__ import annotations

import math

import pytest
import torch
from conftest import SCENARIOS

from rarrl_des.rl.env import make_env
from rarrl_des.rl.spec import spec_for
from rarrl_des.rl.train import (
    VALIDATION_EVERY,
    load_policy,
    ppo_config,
    train_policy,
    validation_return,
)
from rarrl_des.rl.trainer import PPOTrainer
from rarrl_des.scenario import condition_scenarios, load_scenario, scenario_from_dict, world_config


def _scenario(steps: int):
    d = load_scenario(SCENARIOS / "runtime_delivery.yaml").model_dump(mode="json")
    d["policies"] = [{"kind": "ppo", "train_steps": steps}]
    d["evaluation"]["reference"] = None
    d["conditions"] = []
    return scenario_from_dict(d, source=SCENARIOS / "runtime_delivery.yaml")


@pytest.mark.slow
def test_the_log_has_a_validation_column_every_few_updates_and_after_the_last(tmp_path):
    steps = 2048 * (VALIDATION_EVERY + 1)  # updates 1..6: validation after 5 and 6
    scn = _scenario(steps)
    spec = spec_for(scn.policies[0], scn)
    trained = train_policy(scn, spec, tmp_path / "t")
    log = trained.log
    has = log["val_tsr"].notna().tolist()
    assert has == [False] * (VALIDATION_EVERY - 1) + [True, True]
    # the last value is the saved policy's, recomputed independently from the checkpoint
    nominal = condition_scenarios(scn)[0][1]
    policy, _ = load_policy(trained.checkpoint, scn)
    ret, tsr, tokens = validation_return(policy, world_config(nominal),
                                         nominal.evaluation.base_seed)
    assert math.isclose(log["val_return"].iloc[-1], ret, rel_tol=1e-12)
    assert math.isclose(log["val_tsr"].iloc[-1], tsr, rel_tol=1e-12)
    assert math.isclose(log["val_tokens"].iloc[-1], tokens, rel_tol=1e-12)
    assert log["val_tokens"].notna().tolist() == has
    # the validation changes no weight: the same training without it gives the same policy
    trainer = PPOTrainer(lambda i: make_env(nominal, split="train", seed=spec.seed * 1000 + i),
                         ppo_config(spec))
    plain = trainer.train()
    for k, v in plain.state_dict().items():
        assert torch.equal(v, policy.state_dict()[k]), k


@pytest.mark.parametrize("robots", [1, 2])
def test_validation_means_are_those_of_the_episodes_played_one_by_one(robots):
    """``validation_return``'s (return, TSR, tokens) are the means over robot-episodes of the
    same validation episodes played one at a time through ``LearnedDecider`` (an independent
    path: no batching); an untrained policy that thinks, so the tokens are not all 0."""
    import numpy as np

    from rarrl_des.policies.learned import LearnedDecider
    from rarrl_des.rl.networks import OrchestrationPolicy
    from rarrl_des.sim.rng import episode_seed_key
    from rarrl_des.sim.world import World

    cfg = world_config(scenario_from_dict({"task": {"kind": "delivery"},
                                           "policies": [{"kind": "never"}],
                                           "fleet": {"robots": robots}}))
    torch.manual_seed(3)
    policy = OrchestrationPolicy(len(cfg.feature_names()), history=cfg.history_slice())
    recs = [r for e in range(6)
            for r in World(cfg, episode_seed_key("validation", 4, e),
                           [LearnedDecider(policy, "p") for _ in range(robots)]).run()]
    assert len(recs) == 6 * robots and sum(r.tokens for r in recs) > 0
    expected = (np.mean([r.return_ for r in recs]), np.mean([r.success for r in recs]),
                np.mean([r.tokens for r in recs]))
    assert validation_return(policy, cfg, 4, episodes=6) == pytest.approx(expected, rel=1e-12)
