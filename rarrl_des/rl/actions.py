"""The orchestration action space: ACT or THINK(roles, level), 7 discrete actions.

Index layout (shared by the gymnasium adapter, the policy head and the checkpoints)::

    0                      ACT
    1 + 2 * r + (level-1)  THINK(ROLE_SETS[r], level),  r in {0, 1, 2}, level in {1, 2}

so 1 = planner@256, 2 = planner@512, 3 = verifier@256, 4 = verifier@512,
5 = planner+verifier@256, 6 = planner+verifier@512 — the encoding of ``sim.reasoning`` (the
tests check that the two agree). This module imports only numpy.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

#: Index of ACT (execute without reasoning); always feasible.
ACT = 0
#: Role sets a THINK may invoke, called in this order (sequentially).
ROLE_SETS: tuple[tuple[str, ...], ...] = (("planner",), ("verifier",), ("planner", "verifier"))
#: Reasoning levels and the ``max_tokens`` of every call at that level.
LEVELS: tuple[int, ...] = (1, 2)
MAX_TOKENS: dict[int, int] = {1: 256, 2: 512}
#: Sizes of the factored head: think-vs-act, role sets, levels.
N_THINK, N_ROLES, N_LEVELS = 2, len(ROLE_SETS), len(LEVELS)
N_ACTIONS = 1 + N_ROLES * N_LEVELS


def action_index(roles: int | str | Iterable[str], level: int) -> int:
    """Index of THINK(roles, level); ``roles`` is a role-set index or role names."""
    if isinstance(roles, (int, np.integer)):
        r = int(roles)
        if not 0 <= r < N_ROLES:
            raise ValueError(f"role-set index must be in [0, {N_ROLES}), got {r}")
    else:
        names = (roles,) if isinstance(roles, str) else tuple(roles)
        wanted = set(names)
        matches = [i for i, rs in enumerate(ROLE_SETS) if set(rs) == wanted]
        if not matches:
            raise ValueError(f"roles must be one of {ROLE_SETS}, got {names}")
        r = matches[0]
    if level not in LEVELS:
        raise ValueError(f"level must be one of {LEVELS}, got {level}")
    return 1 + N_LEVELS * r + (level - 1)


def decode_action(i: int) -> tuple[bool, int, int]:
    """``(think, role_idx, level)`` of action ``i``; ``(False, -1, -1)`` for ACT."""
    i = int(i)
    if not 0 <= i < N_ACTIONS:
        raise ValueError(f"action index must be in [0, {N_ACTIONS}), got {i}")
    if i == ACT:
        return False, -1, -1
    r, lv = divmod(i - 1, N_LEVELS)
    return True, r, lv + 1


def action_name(i: int) -> str:
    """Stable name (as in ``sim.reasoning``): ``ACT``, ``THINK(planner,1)``, ..."""
    think, r, level = decode_action(i)
    if not think:
        return "ACT"
    return f"THINK({'+'.join(ROLE_SETS[r])},{level})"


#: Names of the 7 actions in index order (stored in checkpoints).
ACTION_NAMES: tuple[str, ...] = tuple(action_name(i) for i in range(N_ACTIONS))
#: Per-action lookup tables (vectorised decoding): think flag, role-set index (-1 for ACT),
#: level (-1 for ACT), number of LLM calls, worst-case completion tokens.
IS_THINK = np.array([i != ACT for i in range(N_ACTIONS)])
ROLE_OF_ACTION = np.array([-1] + [r for r in range(N_ROLES) for _ in LEVELS])
LEVEL_OF_ACTION = np.array([-1] + [lv for _ in range(N_ROLES) for lv in LEVELS])
CALLS_OF_ACTION = np.array([0] + [len(ROLE_SETS[r]) for r in range(N_ROLES) for _ in LEVELS])
MAX_COMPLETION_TOKENS = np.array(
    [0] + [len(ROLE_SETS[r]) * MAX_TOKENS[lv] for r in range(N_ROLES) for lv in LEVELS]
)


def all_feasible() -> np.ndarray:
    """A mask with every action feasible (bool array of length ``N_ACTIONS``)."""
    return np.ones(N_ACTIONS, dtype=bool)
