"""The 7-action layout: indices, decoding, names, lookup tables."""

from __future__ import annotations

import numpy as np
import pytest

from rarrl_des.rl import actions as A


def test_layout_matches_the_contract():
    assert A.N_ACTIONS == 7 and A.ACT == 0
    assert A.action_index(("planner",), 1) == 1
    assert A.action_index("planner", 2) == 2
    assert A.action_index(("verifier",), 1) == 3
    assert A.action_index(["verifier"], 2) == 4
    assert A.action_index(("planner", "verifier"), 1) == 5
    assert A.action_index({"verifier", "planner"}, 2) == 6
    for r in range(3):
        for level in (1, 2):
            assert A.action_index(r, level) == 1 + 2 * r + (level - 1)


def test_decode_round_trip_and_tables():
    assert A.decode_action(0) == (False, -1, -1)
    for i in range(1, 7):
        think, r, level = A.decode_action(i)
        assert think and A.action_index(r, level) == i
        assert A.ROLE_OF_ACTION[i] == r and A.LEVEL_OF_ACTION[i] == level
        assert A.CALLS_OF_ACTION[i] == len(A.ROLE_SETS[r])
        assert A.MAX_COMPLETION_TOKENS[i] == len(A.ROLE_SETS[r]) * A.MAX_TOKENS[level]
    assert A.IS_THINK.tolist() == [False] + [True] * 6
    assert A.MAX_COMPLETION_TOKENS.tolist() == [0, 256, 512, 256, 512, 512, 1024]
    assert len(set(A.ACTION_NAMES)) == 7 and A.ACTION_NAMES[0] == "ACT"
    assert A.ACTION_NAMES[6] == "THINK(planner+verifier,2)"
    assert A.all_feasible().dtype == bool and A.all_feasible().all()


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


def test_agrees_with_the_world_encoding():
    """The world (sim.reasoning) and the learner must use one action layout."""
    reasoning = pytest.importorskip("rarrl_des.sim.reasoning")
    assert reasoning.ACT == A.ACT and reasoning.N_ACTIONS == A.N_ACTIONS
    assert tuple(reasoning.ROLE_SETS) == A.ROLE_SETS
    for i in range(A.N_ACTIONS):
        assert tuple(reasoning.decode_action(i)) == A.decode_action(i)
    for r in range(3):
        for level in (1, 2):
            assert reasoning.action_index(r, level) == A.action_index(r, level)
    if hasattr(reasoning, "ACTION_NAMES"):
        assert tuple(reasoning.ACTION_NAMES) == A.ACTION_NAMES
    if hasattr(reasoning, "LEVEL_MAX_TOKENS"):
        assert dict(reasoning.LEVEL_MAX_TOKENS) == A.MAX_TOKENS
    assert np.array_equal(A.IS_THINK, np.arange(7) != reasoning.ACT)
