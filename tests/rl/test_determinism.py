"""Same seed -> identical training (parameters and diagnostics); another seed -> different."""

from __future__ import annotations

import torch

from rarrl_des.rl.ppo import PPOTrainer

from .probe_envs import CostlyThinkingEnv, small_config


def run(seed: int, **overrides):
    diags = []
    cfg = small_config(seed=seed, total_steps=4 * 32 * 6, **overrides)
    trainer = PPOTrainer(lambda i: CostlyThinkingEnv(), cfg, callback=diags.append)
    policy = trainer.train()
    for d in diags:
        d.pop("sps")
    return policy.state_dict(), diags


def test_same_seed_gives_identical_parameters_and_diagnostics():
    (s1, d1), (s2, d2) = run(7), run(7)
    assert s1.keys() == s2.keys()
    for k in s1:
        assert torch.equal(s1[k], s2[k]), k
    assert d1 == d2


def test_different_seed_gives_different_parameters():
    (s1, d1), (s2, d2) = run(7), run(8)
    assert any(not torch.equal(s1[k], s2[k]) for k in s1)
    assert d1 != d2


def test_constrained_with_gru_is_deterministic_too():
    kw = dict(history_encoder="gru", gru_hidden=8, constrained=True, cost_limit=1.0)
    (s1, d1), (s2, d2) = run(3, **kw), run(3, **kw)
    assert all(torch.equal(s1[k], s2[k]) for k in s1)
    assert d1 == d2 and d1[-1]["lagrange_lambda"] > 0
