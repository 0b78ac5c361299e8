"""The 7-action layout (sim.actions, the one encoding): indices, decoding, names, presets."""

from __future__ import annotations

import numpy as np
import pytest

from rarrl_des.sim import actions as A


def test_layout_matches_the_contract():
    assert A.N_ACTIONS == 7 and A.ACT == 0
    assert (A.N_THINK, A.N_ROLES, A.N_LEVELS) == (2, 3, 2)
    assert A.action_index(("planner",), 1) == 1
    assert A.action_index("planner", 2) == 2
    assert A.action_index(("verifier",), 1) == 3
    assert A.action_index(["verifier"], 2) == 4
    assert A.action_index(("planner", "verifier"), 1) == 5
    assert A.action_index({"verifier", "planner"}, 2) == 6
    for r in range(3):
        for level in (1, 2):
            assert A.action_index(r, level) == 1 + 2 * r + (level - 1)
            assert A.action_index(np.int64(r), level) == A.action_index(r, level)


def test_decode_round_trip_names_and_presets():
    assert A.decode_action(0) == (False, -1, -1)
    for i in range(1, 7):
        think, r, level = A.decode_action(i)
        assert think and A.action_index(r, level) == i
        assert A.ACTION_NAMES[i] == f"THINK({'+'.join(A.ROLE_SETS[r])},{level})"
    assert A.decode_action(np.int64(3)) == A.decode_action(3)
    assert len(set(A.ACTION_NAMES)) == 7 and A.ACTION_NAMES[0] == "ACT"
    assert A.ACTION_NAMES[6] == "THINK(planner+verifier,2)"
    assert A.LEVEL_MAX_TOKENS == {1: 256, 2: 512}
    assert A.FULL_REASONING == 6
    assert [A.ACTION_NAMES[a] for a in A.PAPER_PRESET] == [
        "ACT", "THINK(planner,1)", "THINK(planner+verifier,2)"]


@pytest.mark.parametrize(
    "bad",
    [
        lambda: A.action_index(3, 1),
        lambda: A.action_index(0, 3),
        lambda: A.action_index(("critic",), 1),
        lambda: A.decode_action(7),
        lambda: A.decode_action(-1),
    ],
)
def test_invalid_arguments_raise(bad):
    with pytest.raises(ValueError):
        bad()


def test_every_fast_path_indexes_the_action_table_4_roles_x_3_levels():
    """The fast paths are not written for 3 x 2: on a 4 x 3 table they give the torch answers."""
    import torch

    from rarrl_des.rl.checkpoint import CheckpointMeta, save_checkpoint
    from rarrl_des.rl.fast import RolloutSampler
    from rarrl_des.rl.greedy import factored_choice
    from rarrl_des.rl.networks import OrchestrationPolicy

    table = A.ActionTable(4, 3)
    assert table.n_actions == 13 and table.index[3] == (10, 11, 12)
    assert table.role_of[11] == 3 and table.level_of[11] == 1
    torch.manual_seed(0)
    policy = OrchestrationPolicy(20, table=table).eval()
    with torch.no_grad():
        policy.policy_head.weight.normal_(0.0, 0.5)
    rng = np.random.default_rng(0)
    obs = rng.random((120, 20)).astype(np.float32)
    masks = rng.random((120, 13)) < 0.5
    masks[:, 0] = True
    with torch.no_grad():
        joint = policy.joint_logits(torch.from_numpy(obs), torch.from_numpy(masks))
        ref = policy.factored_mode(joint, table).tolist()
    assert len(set(ref)) > 6  # many roles and levels chosen
    assert factored_choice(joint.numpy(), table)[0].tolist() == ref
    for kernels in ({"greedy": "numpy", "greedy_batch": "torch"},
                    {"greedy": "torch", "greedy_batch": "numpy"}):
        a = policy.fast_actor()
        a.torch_single, a.torch_batch = kernels["greedy"] == "torch", kernels["greedy_batch"] == "torch"
        assert [a.decide(o, m.tolist()) for o, m in zip(obs, masks, strict=True)] == ref
        assert a.decide_batch(obs, masks) == ref
    sampler = RolloutSampler(policy, np.random.default_rng(1))
    actions, logp, _ = sampler.act(obs, masks)
    assert masks[np.arange(120), actions].all()
    np.testing.assert_allclose(logp, joint.numpy()[np.arange(120), actions], atol=1e-5)
    with pytest.raises(ValueError, match="action table"):  # a checkpoint holds the world's
        save_checkpoint("unused/policy.pt", policy, CheckpointMeta.model_construct())
