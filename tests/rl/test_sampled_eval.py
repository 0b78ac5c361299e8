"""Sampled evaluation of a learned policy draws from the episode's reserved ``policy`` stream:
reproducible whatever torch's generator, and distributed as the masked joint."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.stats import chisquare

from rarrl_des.policies.learned import LearnedDecider
from rarrl_des.rl.networks import OrchestrationPolicy
from rarrl_des.scenario import scenario_from_dict, world_config
from rarrl_des.sim.rng import EpisodeStreams, episode_seed_key
from rarrl_des.sim.world import World


def _policy(obs_dim: int, history=None) -> OrchestrationPolicy:
    torch.manual_seed(0)
    p = OrchestrationPolicy(obs_dim, history=history).eval()
    with torch.no_grad():  # a head that thinks about half the time
        p.policy_head.weight.normal_(0.0, 0.3)
        p.policy_head.bias.normal_(0.0, 0.5)
    return p


def test_sampled_episodes_are_the_same_whatever_torchs_generator():
    cfg = world_config(scenario_from_dict({"task": {"kind": "delivery"},
                                           "policies": [{"kind": "never"}]}))
    policy = _policy(len(cfg.feature_names()), cfg.history_slice())

    def play(torch_seed: int) -> list[dict]:
        torch.manual_seed(torch_seed)
        return [r.as_dict() for e in range(20)
                for r in World(cfg, episode_seed_key("test", 0, e),
                               [LearnedDecider(policy, "x", deterministic=False)]).run()]

    first, again = play(1), play(2)
    assert first == again
    assert 0 < sum(r["ri"] for r in first) < sum(r["steps"] for r in first)  # it does sample


class _Ctx:
    """A decision context with a fixed observation and mask and a policy stream."""

    def __init__(self, obs, feasible, stream) -> None:
        self._obs, self.feasible, self._stream = obs, feasible, stream

    def obs(self):
        return self._obs

    def policy_stream(self):
        return self._stream


@pytest.mark.slow
def test_sampled_decisions_follow_the_masked_joint():
    policy = _policy(6)
    obs = np.linspace(0.0, 1.0, 6, dtype=np.float32)
    feasible = [True, True, False, True, True, False, True]
    probs = policy.action_probs(obs, np.array(feasible))
    stream = EpisodeStreams.from_seed(7).policy
    decider = LearnedDecider(policy, "x", deterministic=False)
    n = 6000
    counts = np.bincount([decider.decide(_Ctx(obs, feasible, stream)) for _ in range(n)],
                         minlength=7)
    assert counts[2] == 0 and counts[5] == 0  # masked: never
    keep = np.array(feasible)
    pk = probs[keep].astype(np.float64)
    expected = pk / pk.sum() * counts[keep].sum()
    assert chisquare(counts[keep], expected).pvalue > 1e-3
