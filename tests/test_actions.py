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
