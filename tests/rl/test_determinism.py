"""Same seed -> identical training (parameters and diagnostics); another seed -> different."""

from __future__ import annotations

import pytest
import torch

from rarrl_des.rl.trainer import PPOTrainer

from .probe_envs import CostlyThinkingEnv, ObsDependentRewardEnv, small_config


def run(seed: int, env_cls=ObsDependentRewardEnv, **overrides):
    """Train briefly; ObsDependentRewardEnv draws its observations from the episode seed."""
    diags = []
    cfg = small_config(seed=seed, total_steps=4 * 32 * 6, **overrides)
    trainer = PPOTrainer(lambda i: env_cls(), cfg, callback=diags.append)
    policy = trainer.train()
    for d in diags:
        d.pop("sps")
    return policy.state_dict(), diags, trainer.buf.obs.copy()


@pytest.mark.slow
def test_same_seed_gives_identical_parameters_and_diagnostics():
    (s1, d1, o1), (s2, d2, o2) = run(7), run(7)
    assert s1.keys() == s2.keys()
    for k in s1:
        assert torch.equal(s1[k], s2[k]), k
    assert d1 == d2
    assert (o1 == o2).all()  # the same episodes


@pytest.mark.slow
def test_different_seed_gives_different_parameters_and_episodes():
    (s1, d1, o1), (s2, d2, o2) = run(7), run(8)
    assert any(not torch.equal(s1[k], s2[k]) for k in s1)
    assert d1 != d2
    assert (o1 != o2).any()


@pytest.mark.slow
def test_constrained_with_gru_is_deterministic_too():
    kw = dict(history_encoder="gru", gru_hidden=8, constrained=True, cost_limit=1.0)
    (s1, d1, _), (s2, d2, _) = run(3, CostlyThinkingEnv, **kw), run(3, CostlyThinkingEnv, **kw)
    assert all(torch.equal(s1[k], s2[k]) for k in s1)
    assert d1 == d2 and d1[-1]["lagrange_lambda"] > 0
