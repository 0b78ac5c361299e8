"""The fast paths give the same numbers as the straightforward ones.

Random streams: ``pcg64_state`` (integer arithmetic) equals numpy's ``PCG64(SeedSequence)``;
lazy streams draw what a numpy Generator draws. Learned decisions: ``NumpyActor`` and the
batched evaluation (``run_batched``) give the records of one torch forward per decision.
Rollouts: ``RolloutSampler`` gives the torch joint and values and samples from that joint.
"""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch
from scipy.stats import chisquare

from rarrl_des.policies.learned import LearnedDecider, run_batched
from rarrl_des.rl.fast import NUMPY_MAX_ROWS, RolloutSampler, masked_log_joint
from rarrl_des.rl.greedy import factored_choice
from rarrl_des.rl.networks import HistorySpec, OrchestrationPolicy
from rarrl_des.scenario import scenario_from_dict, world_config
from rarrl_des.sim import rng as R
from rarrl_des.sim import seeding as SD
from rarrl_des.sim.rng import BlockStream, EpisodeStreams, episode_seed_sequence
from rarrl_des.sim.world import World


def test_pcg64_state_matches_numpy():
    r = random.Random(0)
    for _ in range(500):
        entropy = [r.randrange(3), r.randrange(10 ** r.randrange(1, 12)),
                   r.randrange(10 ** r.randrange(1, 25))][: r.randrange(1, 4)]
        if r.random() < 0.2:
            entropy = r.randrange(2 ** r.randrange(1, 130))
        key = tuple(r.randrange(2 ** r.randrange(1, 40)) for _ in range(r.randrange(0, 5)))
        expected = np.random.PCG64(np.random.SeedSequence(entropy, spawn_key=key)).state
        assert SD.pcg64_state(entropy, key) == expected


def test_adopted_seedsequence_pools_are_the_mixed_pools():
    """``adopt_pool``: a SeedSequence's own pool is what ``_pool`` mixes from its words, so
    streams derived after adopting it are the same."""
    r = random.Random(3)
    for _ in range(300):
        entropy = [r.randrange(3), r.randrange(2 ** 63)][: r.randrange(1, 3)]
        key = tuple(r.randrange(2 ** 31) for _ in range(r.randrange(0, 3)))
        ss = np.random.SeedSequence(entropy, spawn_key=key)
        words = SD.seed_words(entropy, key)
        SD._MIXED.clear()
        mixed = list(SD._pool(words))
        SD._MIXED.clear()
        SD.adopt_pool(ss)
        assert SD._MIXED[words] == mixed
        child = key + (r.randrange(9),)
        assert SD.pcg64_state(entropy, child) == \
            np.random.PCG64(np.random.SeedSequence(entropy, spawn_key=child)).state


@pytest.mark.parametrize("lazy", ["words", "seedsequence"])
def test_lazy_streams_draw_what_numpy_draws(lazy):
    r = random.Random(1)
    for _ in range(40):
        entropy, key = [0, r.randrange(5), r.randrange(1000)], (r.randrange(3), r.randrange(8))
        ss = np.random.SeedSequence(entropy, spawn_key=key)
        s = BlockStream.lazy((entropy, key) if lazy == "words" else ss)
        g = np.random.Generator(np.random.PCG64(np.random.SeedSequence(entropy, spawn_key=key)))
        blocks: dict[int, list[float]] = {0: [], 1: [], 2: []}
        draw = (g.random, g.standard_normal, g.standard_exponential)
        for _ in range(1500):  # the kinds interleaved: blocks of 256 in order of first need
            kind = r.randrange(3)
            if not blocks[kind]:
                blocks[kind] = draw[kind](256).tolist()
            v = (s.random, s.normal, s.exponential)[kind]()
            assert v == blocks[kind].pop(0) and type(v) is float


def test_lazy_streams_sharing_the_generator_draw_what_numpy_draws():
    """Lazy streams take turns on the one shared Generator (each sets its state, and a block
    drawn since that state is drawn again, not read back): each still draws its own numpy
    Generator's values, whatever the order, also once it has a Generator of its own (built
    here right after a stream's first draw, a block since its state)."""
    r = random.Random(2)
    keys = [([0, 1, e], (j,)) for e in range(2) for j in range(3)]
    streams = [BlockStream.lazy(k) for k in keys]
    gens = [np.random.Generator(np.random.PCG64(np.random.SeedSequence(e, spawn_key=j)))
            for e, j in keys]
    blocks: list[dict[int, list[float]]] = [{0: [], 1: [], 2: []} for _ in keys]
    drawn = [0] * len(keys)
    for _ in range(12000):  # each (stream, kind) about 4 blocks
        i, kind = r.randrange(len(keys)), r.randrange(3)
        if not blocks[i][kind]:
            g = gens[i]
            blocks[i][kind] = (g.random, g.standard_normal, g.standard_exponential)[kind](256).tolist()
        v = (streams[i].random, streams[i].normal, streams[i].exponential)[kind]()
        assert v == blocks[i][kind].pop(0)
        drawn[i] += 1
        if drawn[i] == 1 and i % 2:
            assert streams[i].gen is streams[i].gen


def test_remembered_first_states_give_the_same_streams(monkeypatch):
    """An episode seed seen before starts its streams from the remembered first states
    (``EpisodeStreams._memo``): the same values as a fresh computation, for purposes drawn
    before and not, after the first streams drew several blocks (their state moved on, the
    remembered one did not); the memo stays within ``MEMO_SIZE`` keys."""
    def draws(streams, names, n, odd="normal"):  # kinds alternate, the first one uniform
        even = "exponential" if odd == "random" else "random"
        return {m: [getattr(getattr(streams, m), odd if i % 2 else even)() for i in range(n)]
                for m in names}

    keys = [([0, 3, e], (r,)) for e in range(4) for r in (0, 2**31 - 1)]
    EpisodeStreams._memo.clear()
    first = [draws(EpisodeStreams.from_key(*k), R.PURPOSES[:4], 700)
             for k in keys]  # 350 of each kind: a second block of each
    assert len(EpisodeStreams._memo) == len(keys)
    again = [draws(EpisodeStreams.from_key(*k), R.PURPOSES, 700) for k in keys]
    EpisodeStreams._memo.clear()
    fresh = [draws(EpisodeStreams.from_key(*k), R.PURPOSES, 700) for k in keys]
    assert again == fresh
    # remembered first blocks of another kind than a later episode's first draw: not used
    other = [draws(EpisodeStreams.from_key(*k), R.PURPOSES, 300, odd="random") for k in keys]
    EpisodeStreams._memo.clear()
    assert other == [draws(EpisodeStreams.from_key(*k), R.PURPOSES, 300, odd="random")
                     for k in keys]
    EpisodeStreams._memo.clear()
    fresh = [draws(EpisodeStreams.from_key(*k), R.PURPOSES, 700) for k in keys]
    assert all(a == {m: f[m] for m in a} for a, f in zip(first, fresh, strict=True))
    monkeypatch.setattr(EpisodeStreams, "MEMO_SIZE", 5)
    for e in range(12):
        EpisodeStreams.from_key([1, 1, e], (0,)).layout.random()
        assert len(EpisodeStreams._memo) <= 5


def test_episode_streams_from_key_equal_from_seed():
    for key in [(), (0,), (3, 7), (2**31 - 1,)]:
        a = EpisodeStreams.from_key([0, 1, 2], key)
        b = EpisodeStreams.from_seed(np.random.SeedSequence([0, 1, 2], spawn_key=key))
        for name in R.PURPOSES:
            assert [getattr(a, name).normal() for _ in range(300)] == \
                [getattr(b, name).normal() for _ in range(300)]
    with pytest.raises(AttributeError):
        EpisodeStreams.from_key([0], ()).unknown  # noqa: B018


class _TorchDecider:
    """The reference: one torch forward per decision."""

    name = "torch"

    def __init__(self, policy):
        self.policy, self.mask = policy, np.ones(7, dtype=bool)

    def reset(self, episode=None):
        pass

    def decide(self, ctx):
        self.mask[:] = ctx.feasible
        return self.policy.predict(ctx.obs(), self.mask, deterministic=True)


@pytest.mark.parametrize("robots", [1, 3])
@pytest.mark.parametrize("encoder", ["pool", "flat"])
def test_numpy_and_batched_decisions_are_the_torch_ones(robots, encoder):
    d = {"task": {"kind": "delivery"}, "policies": [{"kind": "never"}],
         "fleet": {"robots": robots}, "llm": {"concurrency": 2},
         "budget": {"tokens": 3000, "shocks": [{"window_s": [1.0, 8.0]}]}}
    cfg = world_config(scenario_from_dict(d))
    torch.manual_seed(robots)
    policy = OrchestrationPolicy(len(cfg.feature_names()), history=cfg.history_slice(),
                                 encoder=encoder)
    seeds = [episode_seed_sequence("test", 0, e) for e in range(30)]
    ref = [[r.as_dict() for r in World(cfg, s, [_TorchDecider(policy) for _ in range(robots)]).run()]
           for s in seeds]
    fast = [[r.as_dict() for r in World(cfg, s, [LearnedDecider(policy, "x")
                                                 for _ in range(robots)]).run()] for s in seeds]
    batched = [[r.as_dict() for r in recs] for recs in run_batched(cfg, seeds, policy, batch=7)]
    assert fast == ref
    assert batched == ref


def test_numpy_factored_choice_is_the_torch_factored_mode():
    rng = np.random.default_rng(5)
    head = rng.normal(0.0, 2.0, (2000, 7))
    masks = rng.random((2000, 7)) < 0.5
    masks[:, 0] = True
    masks[:50, 1:] = False  # nothing to think with
    joint = masked_log_joint(head, masks)
    actions, margin = factored_choice(joint)
    ref = OrchestrationPolicy.factored_mode(torch.from_numpy(joint)).numpy()
    assert np.array_equal(actions, ref)
    assert (actions[:50] == 0).all() and np.isinf(margin[:50]).all()
    assert masks[np.arange(2000), actions].all()
    assert (actions > 0).any() and (actions == 0).any()


def test_numpy_actor_decisions_are_the_torch_ones_on_random_observations():
    torch.manual_seed(3)
    policy = OrchestrationPolicy(44, history=(19, 5, 5)).eval()
    with torch.no_grad():
        policy.policy_head.weight.normal_(0.0, 0.3)
        policy.policy_head.bias.normal_(0.0, 1.0)
    rng = np.random.default_rng(1)
    obs = rng.random((500, 44)).astype(np.float32)
    masks = rng.random((500, 7)) < 0.6
    masks[:, 0] = True
    a = policy.fast_actor()
    with torch.no_grad():
        ref, _, _ = policy.act(torch.from_numpy(obs), torch.from_numpy(masks), deterministic=True)
    assert a.decide_batch(obs, masks) == ref.tolist()
    assert [a.decide(o, m.tolist()) for o, m in zip(obs, masks, strict=True)] == ref.tolist()


def test_numpy_actor_follows_parameter_updates_and_defers_near_ties():
    policy = OrchestrationPolicy(44, history=(19, 5, 5)).eval()
    obs = np.random.default_rng(0).random((16, 44)).astype(np.float32)
    a = policy.fast_actor()
    assert policy.fast_actor() is a  # eval mode, weights unchanged: reused
    with torch.no_grad():
        policy.actor[0].weight.mul_(-3.0)
        policy.policy_head.bias[1] += 5.0  # THINK far ahead
    feasible = [True] * 7
    now = [policy.predict(o, np.ones(7, bool)) for o in obs]
    assert [a.decide(o, feasible) for o in obs] != now  # the old copy is stale
    policy.weights_changed()  # an in-place edit outside a trainer says so
    assert policy.fast_actor() is not a
    a = policy.fast_actor()
    assert [a.decide(o, feasible) for o in obs] == now
    # load_state_dict and training mode (an optimiser step at any time) need no word
    policy.load_state_dict(policy.state_dict())
    assert policy.fast_actor() is not a
    policy.train()
    assert policy.fast_actor() is not policy.fast_actor()
    policy.eval()
    a = policy.fast_actor()
    a.tolerance = float("inf")  # every decision is a "near-tie": torch decides
    assert a.decide(obs[0], feasible) == policy.predict(obs[0], np.ones(7, bool))
    assert a.fallbacks == 1


@pytest.mark.parametrize("encoder,actor,critic", [
    ("pool", (256, 256, 256), (256, 256, 256)), ("flat", (32,), (16, 16)), ("pool", (), (8,)),
    ("gru", (16,), (16,)), ("pool", (16,), ()),
])
@pytest.mark.parametrize("rows", [NUMPY_MAX_ROWS, 64])  # numpy and torch matrix products
def test_rollout_sampler_gives_the_torch_joint_and_values(encoder, actor, critic, rows):
    torch.manual_seed(3)
    p = OrchestrationPolicy(30, history=HistorySpec(4, 3, 6), encoder=encoder,
                            actor_hidden=actor, critic_hidden=critic)
    obs = torch.randn(rows, 30)
    masks = torch.rand(rows, 7) < 0.6
    masks[:, 0] = True
    masks[0] = True
    sampler = RolloutSampler(p, np.random.default_rng(0))
    with torch.no_grad():
        joint, value = p(obs, masks)
    actions, logp, values = sampler.act(obs.numpy(), masks.numpy())
    np.testing.assert_allclose(values, value.numpy(), atol=1e-5)
    np.testing.assert_allclose(sampler.value(obs.numpy()), value.numpy(), atol=1e-5)
    np.testing.assert_allclose(logp, joint.numpy()[np.arange(rows), actions], atol=1e-5)
    assert masks.numpy()[np.arange(rows), actions].all()  # never a masked action
    head, _ = sampler.heads(obs.numpy())
    got = masked_log_joint(head, masks.numpy())
    assert (np.isfinite(got) == masks.numpy()).all()
    np.testing.assert_allclose(got[masks.numpy()], joint.numpy()[masks.numpy()], atol=1e-5)


def test_rollout_sampler_samples_the_joint_and_draws_like_one_by_one():
    torch.manual_seed(0)
    p = OrchestrationPolicy(10, actor_hidden=(16,), critic_hidden=(16,))
    with torch.no_grad():  # a spread-out distribution over the 7 actions
        p.policy_head.weight.mul_(300.0)
    obs = np.random.default_rng(1).normal(size=(1, 10)).astype(np.float32)
    mask = np.array([[True, True, False, True, True, True, False]])
    n = 60_000
    sampler = RolloutSampler(p, np.random.default_rng(2))
    actions, _, _ = sampler.act(np.repeat(obs, n, 0), np.repeat(mask, n, 0))
    with torch.no_grad():
        probs = p.joint_logits(torch.from_numpy(obs), torch.from_numpy(mask)).double().exp().numpy()[0]
    assert probs[mask[0]].min() > 0.03  # every feasible action is likely enough to be seen
    counts = np.bincount(actions, minlength=7)
    assert counts[~mask[0]].sum() == 0
    feasible = mask[0]
    assert chisquare(counts[feasible], probs[feasible] / probs[feasible].sum() * n).pvalue > 1e-3
    # a batch draws the numbers that one-by-one calls draw, in the same order
    one = RolloutSampler(p, np.random.default_rng(5))
    batch = RolloutSampler(p, np.random.default_rng(5))
    obs8 = np.random.default_rng(6).normal(size=(8, 10)).astype(np.float32)
    masks8 = np.ones((8, 7), dtype=bool)
    singles = [one.act(obs8[i : i + 1], masks8[i : i + 1])[0][0] for i in range(8)]
    assert batch.act(obs8, masks8)[0].tolist() == singles


def _tie_policy(biases: list[float]) -> OrchestrationPolicy:
    """A policy whose head outputs are its biases, exactly (zero head weights)."""
    torch.manual_seed(0)
    policy = OrchestrationPolicy(44, history=(19, 5, 5))
    with torch.no_grad():
        policy.policy_head.weight.zero_()
        policy.policy_head.bias.copy_(torch.tensor(biases))
    return policy.eval()


@pytest.mark.parametrize("gap", [5e-4, 1e-4])
def test_near_ties_are_decided_exactly_in_numpy_and_exact_ties_by_torch(gap):
    obs = np.random.default_rng(0).random((8, 44)).astype(np.float32)
    feasible = [True] * 7
    # roles 0 and 2 and the two levels within ``gap`` (below the float32 path's 1e-3): the
    # exact path decides, as torch does
    policy = _tie_policy([0.0, 0.4, 0.3, -1.0, 0.3 + gap, 0.2, 0.2 + gap])
    a = policy.fast_actor()
    ref = [policy.predict(o, np.ones(7, bool)) for o in obs]
    assert [a.decide(o, feasible) for o in obs] == ref == [6] * 8
    assert a.decide_batch(obs, np.ones((8, 7), bool)) == ref
    assert a.fallbacks == 16 and a.torch_fallbacks == 0
    # an exact tie (roles 0 and 2 equal) is torch's to break
    policy = _tie_policy([0.0, 0.4, 0.3, -1.0, 0.3, 0.2, 0.2 + gap])
    a = policy.fast_actor()
    assert a.decide(obs[0], feasible) == policy.predict(obs[0], np.ones(7, bool))
    assert a.torch_fallbacks == 1


@pytest.mark.slow
def test_an_untrained_policy_leaves_almost_no_decision_to_torch():
    d = {"task": {"kind": "delivery"}, "policies": [{"kind": "never"}]}
    cfg = world_config(scenario_from_dict(d))
    torch.manual_seed(0)
    policy = OrchestrationPolicy(len(cfg.feature_names()), history=cfg.history_slice()).eval()
    seeds = [episode_seed_sequence("test", 0, e) for e in range(16)]
    ref = [[r.as_dict() for r in World(cfg, s, [_TorchDecider(policy)]).run()] for s in seeds]
    batched = [[r.as_dict() for r in recs] for recs in run_batched(cfg, seeds, policy)]
    a = policy.fast_actor()
    assert batched == ref
    assert a.fallbacks > a.decisions / 2  # most decisions are near-ties (margins ~1e-4) ...
    assert a.torch_fallbacks <= a.fallbacks / 10  # ... that numpy now settles itself
