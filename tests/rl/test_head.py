"""The factored, conditional, masked 7-action head; the history encoders; the initialisation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from rarrl_des.rl.greedy import factored_choice
from rarrl_des.rl.networks import HistoryEncoder, HistorySpec, OrchestrationPolicy
from rarrl_des.sim.actions import action_index

OBS_DIM = 10
HIST = HistorySpec(offset=2, k=3, pair_dim=2)  # features 2..7 are 3 pairs of 2


def random_masks(n: int, gen: torch.Generator) -> torch.Tensor:
    masks = torch.rand(n, 7, generator=gen) < 0.5
    masks[:, 0] = True  # ACT is always feasible
    return masks


@pytest.fixture
def policy() -> OrchestrationPolicy:
    torch.manual_seed(0)
    p = OrchestrationPolicy(OBS_DIM, history=HIST)
    with torch.no_grad():  # a sharper, non-uniform head than the 0.01 init
        p.policy_head.weight.normal_(0.0, 0.3)
        p.policy_head.bias.normal_(0.0, 1.0)
    return p


def test_probabilities_sum_to_one_and_masked_are_exactly_zero(policy):
    gen = torch.Generator().manual_seed(1)
    obs = torch.randn(512, OBS_DIM, generator=gen) * 3
    masks = random_masks(512, gen)
    with torch.no_grad():
        p = policy.joint_logits(obs, masks).exp()
        p_free = policy.joint_logits(obs).exp()
    torch.testing.assert_close(p.sum(-1), torch.ones(512), atol=1e-6, rtol=0)
    torch.testing.assert_close(p_free.sum(-1), torch.ones(512), atol=1e-6, rtol=0)
    assert (p[~masks] == 0).all()
    assert (p[masks] > 0).all()
    # Masking renormalises the unmasked joint over the feasible actions.
    expected = p_free * masks / (p_free * masks).sum(-1, keepdim=True)
    torch.testing.assert_close(p, expected, atol=1e-6, rtol=1e-5)


def test_joint_is_the_factored_conditional_product(policy):
    obs = torch.randn(64, OBS_DIM, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        think, roles, level = policy.factored_logits(obs)
        joint = policy.joint_logits(obs)
    lt, lr, ll = (torch.log_softmax(x, -1) for x in (think, roles, level))
    torch.testing.assert_close(joint[:, 0], lt[:, 0])
    for r in range(3):
        for lv in (1, 2):
            a = 1 + 2 * r + (lv - 1)
            torch.testing.assert_close(joint[:, a], lt[:, 1] + lr[:, r] + ll[:, lv - 1])


def test_masked_actions_are_never_sampled_and_frequencies_match(policy):
    gen = torch.Generator().manual_seed(3)
    n = 20_000
    obs = torch.randn(1, OBS_DIM, generator=gen).expand(n, OBS_DIM)
    mask = torch.tensor([[True, False, True, True, False, True, False]]).expand(n, 7)
    with torch.no_grad():
        actions, logp, _ = policy.act(obs, mask, generator=gen)
        p = policy.joint_logits(obs[:1], mask[:1]).exp()[0].numpy()
    counts = np.bincount(actions.numpy(), minlength=7)
    assert counts[[1, 4, 6]].sum() == 0
    freq = counts / n
    tol = 4 * np.sqrt(p * (1 - p) / n) + 1e-9
    assert np.all(np.abs(freq - p) <= tol), (freq, p)
    torch.testing.assert_close(
        logp, torch.log(torch.as_tensor(p[actions.numpy()])), atol=1e-5, rtol=1e-5
    )


def _head_policy(p_think: float, roles: list[float], levels: list[float]) -> OrchestrationPolicy:
    """A policy whose head gives these factored probabilities whatever the observation."""
    p = OrchestrationPolicy(4, actor_hidden=(8,), critic_hidden=(8,))
    with torch.no_grad():
        p.policy_head.weight.zero_()
        p.policy_head.bias.copy_(torch.log(torch.tensor(
            [1 - p_think, p_think, *roles, *levels])))
    return p


def test_deterministic_decisions_take_the_factored_order_not_the_joint_argmax():
    """P(think) 0.7 spread over six THINKs (about 0.12 each) against P(act) 0.3: the joint
    argmax acts, the factored order thinks, with the likeliest role, then level."""
    p = _head_policy(0.7, [0.2, 0.3, 0.5], [0.45, 0.55])
    obs = torch.zeros(1, 4)
    all_ok = torch.ones(1, 7, dtype=torch.bool)
    with torch.no_grad():
        joint = p.joint_logits(obs, all_ok)
        assert int(joint.argmax(-1)) == 0
        a, _, _ = p.act(obs, all_ok, deterministic=True)
    assert int(a) == action_index(2, 2)  # planner+verifier (role 2), level 2
    assert p.predict(obs[0].numpy(), all_ok[0].numpy()) == action_index(2, 2)


def test_the_factored_order_counts_only_feasible_actions():
    p = _head_policy(0.7, [0.2, 0.3, 0.5], [0.45, 0.55])
    obs = torch.zeros(1, 4)
    # role 2's level 2 masked: role 2 keeps 0.5 * 0.45, role 1 keeps 0.3: role 1, level 2
    m = torch.ones(1, 7, dtype=torch.bool)
    m[0, action_index(2, 2)] = False
    assert p.predict(obs[0].numpy(), m[0].numpy()) == action_index(1, 2)
    # only one cheap THINK left, worth 0.7 * 0.2 * 0.45 < 0.3: act
    m = torch.zeros(1, 7, dtype=torch.bool)
    m[0, 0] = m[0, action_index(0, 1)] = True
    assert p.predict(obs[0].numpy(), m[0].numpy()) == 0
    # P(think) == P(act) exactly: a tie acts (and has margin 0: the fast path defers it)
    ninf = -math.inf
    actions, margin = factored_choice(np.array([[math.log(0.5), math.log(0.5)] + [ninf] * 5]))
    assert actions.tolist() == [0] and margin.tolist() == [0.0]


def test_deterministic_is_feasible_and_predict_agrees(policy):
    gen = torch.Generator().manual_seed(4)
    obs = torch.randn(256, OBS_DIM, generator=gen)
    masks = random_masks(256, gen)
    with torch.no_grad():
        a, _, _ = policy.act(obs, masks, deterministic=True)
        joint = policy.joint_logits(obs, masks)
    assert torch.equal(a, OrchestrationPolicy.factored_mode(joint))
    assert masks.gather(1, a[:, None]).all()
    assert policy.predict(obs[0].numpy(), masks[0].numpy()) == int(a[0])
    probs = policy.action_probs(obs[:3].numpy(), masks[:3].numpy())
    np.testing.assert_allclose(probs, joint[:3].exp().numpy(), rtol=1e-5, atol=1e-7)


def test_entropy_of_a_known_distribution():
    p = OrchestrationPolicy(4, actor_hidden=(8,), critic_hidden=(8,))
    with torch.no_grad():
        p.policy_head.weight.zero_()
        p.policy_head.bias.zero_()  # p(think) = 1/2, roles and levels uniform
    obs = torch.randn(3, 4)
    acts = torch.zeros(3, dtype=torch.long)
    _, ent, _ = p.evaluate_actions(obs, None, acts)
    full = 0.5 * math.log(2) + 0.5 * math.log(12)  # 1/2 on ACT, 1/12 on each THINK
    torch.testing.assert_close(ent, torch.full((3,), full))
    mask = torch.tensor([[True, True, False, False, False, False, False]]).expand(3, 7)
    _, ent, _ = p.evaluate_actions(obs, mask, acts)
    two = -(6 / 7 * math.log(6 / 7) + 1 / 7 * math.log(1 / 7))  # (1/2, 1/12) renormalised
    torch.testing.assert_close(ent, torch.full((3,), two))
    only_act = torch.zeros(3, 7, dtype=torch.bool)
    only_act[:, 0] = True
    logp, ent, _ = p.evaluate_actions(obs, only_act, acts)
    assert torch.equal(ent, torch.zeros(3)) and torch.equal(logp, torch.zeros(3))


def test_gradients_stay_finite_with_masks(policy):
    gen = torch.Generator().manual_seed(5)
    obs = torch.randn(128, OBS_DIM, generator=gen)
    masks = random_masks(128, gen)
    masks[:8, 1:] = False  # rows where only ACT is feasible
    actions = torch.multinomial(masks.float(), 1, generator=gen).squeeze(-1)
    logp, ent, v = policy.evaluate_actions(obs, masks, actions)
    (logp.mean() + ent.mean() + v.mean()).backward()
    for name, prm in policy.named_parameters():
        assert prm.grad is not None and torch.isfinite(prm.grad).all(), name


def test_act_and_evaluate_agree(policy):
    gen = torch.Generator().manual_seed(6)
    obs = torch.randn(32, OBS_DIM, generator=gen)
    masks = random_masks(32, gen)
    with torch.no_grad():
        a, logp, v = policy.act(obs, masks, generator=gen)
        logp2, _, v2 = policy.evaluate_actions(obs, masks, a)
    assert torch.equal(logp, logp2) and torch.equal(v, v2) and v.shape == (32,)


def test_orthogonal_init_and_zero_biases():
    torch.manual_seed(0)
    p = OrchestrationPolicy(OBS_DIM, history=HIST)
    assert len(p.actor) == 6 and len(p.critic) == 6  # 3 x (Linear(256), ReLU)
    square = p.actor[2].weight  # 256 x 256
    torch.testing.assert_close(square @ square.T, 2.0 * torch.eye(256), atol=1e-4, rtol=0)
    row_norms = p.policy_head.weight.norm(dim=1)  # 7 orthogonal rows of norm 0.01
    torch.testing.assert_close(row_norms, torch.full((7,), 0.01), atol=1e-6, rtol=0)
    assert p.value_head.weight.norm().item() == pytest.approx(1.0, abs=1e-5)
    for name, prm in p.named_parameters():
        if name.endswith("bias"):
            assert torch.count_nonzero(prm) == 0, name
    # A fresh policy is close to uniform over think-vs-act, roles and levels.
    with torch.no_grad():
        think, roles, level = p.factored_logits(torch.randn(16, OBS_DIM))
    assert think.abs().max() < 0.2 and roles.abs().max() < 0.2 and level.abs().max() < 0.2


def test_history_encoders():
    obs = torch.arange(2 * OBS_DIM, dtype=torch.float32).reshape(2, OBS_DIM)
    pool = HistoryEncoder(OBS_DIM, HIST, "pool", 16)
    out = pool(obs)
    pairs = obs[:, 2:8].reshape(2, 3, 2)
    assert pool.out_dim == 2 + 4 and out.shape == (2, 6)
    torch.testing.assert_close(out[:, :2], pairs.mean(1))
    torch.testing.assert_close(out[:, 2:], torch.cat((obs[:, :2], obs[:, 8:]), 1))
    flat = HistoryEncoder(OBS_DIM, HIST, "flat", 16)
    assert flat.out_dim == OBS_DIM and torch.equal(flat(obs), obs)
    gru = HistoryEncoder(OBS_DIM, HIST, "gru", 16)
    assert gru.out_dim == 16 + 4 and gru(obs).shape == (2, 20)
    swapped = obs.clone()
    swapped[:, 2:4], swapped[:, 6:8] = obs[:, 6:8], obs[:, 2:4]  # reorder the pairs
    torch.testing.assert_close(pool(swapped), pool(obs))
    assert not torch.allclose(gru(swapped), gru(obs))  # the GRU sees the order
    assert HistoryEncoder(OBS_DIM, None, "gru", 16).out_dim == OBS_DIM
    with pytest.raises(ValueError):
        HistoryEncoder(OBS_DIM, HistorySpec(6, 3, 2), "pool", 16)  # runs past the end
    with pytest.raises(ValueError):
        HistoryEncoder(OBS_DIM, HIST, "lstm", 16)


@pytest.mark.parametrize("encoder", ["pool", "gru", "flat"])
def test_every_encoder_gives_a_working_policy(encoder):
    p = OrchestrationPolicy(
        OBS_DIM, history=(2, 3, 2), encoder=encoder, actor_hidden=(32,), critic_hidden=(32, 32)
    )
    assert p.config.history == HIST
    obs = torch.randn(5, OBS_DIM)
    a, logp, v = p.act(obs, torch.ones(5, 7, dtype=torch.bool))
    assert a.shape == logp.shape == v.shape == (5,)
