"""The orchestration action space: ACT or THINK(roles, level), 7 discrete actions.

The one encoding of the package (the world, the policy head, the adapter, the checkpoints and
every fast path read it from here: ``TABLE``)::

    0                      ACT
    1 + 2 * r + (level-1)  THINK(ROLE_SETS[r], level),  r in {0, 1, 2}, level in {1, 2}

so 1 = planner@256, 2 = planner@512, 3 = verifier@256, 4 = verifier@512,
5 = planner+verifier@256, 6 = planner+verifier@512.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

PLANNER, VERIFIER = "planner", "verifier"

#: Role sets a THINK may invoke, in the order of the encoding; a set's roles are called in
#: this order (sequentially).
ROLE_SETS: tuple[tuple[str, ...], ...] = ((PLANNER,), (VERIFIER,), (PLANNER, VERIFIER))
#: Reasoning levels and the ``max_tokens`` of every call at that level.
LEVELS: tuple[int, ...] = (1, 2)
LEVEL_MAX_TOKENS: dict[int, int] = {1: 256, 2: 512}

#: Index of ACT (execute without reasoning); always feasible.
ACT = 0
#: Sizes of the factored policy head: think-vs-act, role sets, levels.
N_THINK, N_ROLES, N_LEVELS = 2, len(ROLE_SETS), len(LEVELS)
N_ACTIONS = 1 + N_ROLES * N_LEVELS


@dataclass(frozen=True)
class ActionTable:
    """The role x level layout of the action space: ACT at 0, then THINK(role r, level l) at
    ``index[r][l]`` (levels 0-based here), role-major. The world has one (``TABLE``); the
    policy head and every fast path take it as a parameter, so that a table of another shape
    (tests/test_actions.py: 4 roles x 3 levels) runs through the same code."""

    n_roles: int
    n_levels: int
    #: ``index[r][l]``: the action of THINK(role set r, level l).
    index: tuple[tuple[int, ...], ...] = field(init=False)
    #: Per action: its role set and level (-1 for ACT).
    role_of: tuple[int, ...] = field(init=False)
    level_of: tuple[int, ...] = field(init=False)

    def __post_init__(self) -> None:
        if self.n_roles < 1 or self.n_levels < 1:
            raise ValueError(f"an action table needs roles and levels, got {self.n_roles} x "
                             f"{self.n_levels}")
        index = tuple(tuple(1 + self.n_levels * r + lv for lv in range(self.n_levels))
                      for r in range(self.n_roles))
        object.__setattr__(self, "index", index)
        object.__setattr__(self, "role_of", (-1,) + tuple(
            r for r in range(self.n_roles) for _ in range(self.n_levels)))
        object.__setattr__(self, "level_of", (-1,) + tuple(
            lv for _ in range(self.n_roles) for lv in range(self.n_levels)))

    @property
    def n_actions(self) -> int:
        return 1 + self.n_roles * self.n_levels

    @property
    def head_size(self) -> int:
        """Outputs of the factored head: think-vs-act, role sets, levels."""
        return N_THINK + self.n_roles + self.n_levels


#: The package's table: ``len(ROLE_SETS)`` role sets x ``len(LEVELS)`` levels.
TABLE = ActionTable(N_ROLES, N_LEVELS)


def action_index(roles: int | str | Iterable[str], level: int) -> int:
    """Index of THINK(roles, level); ``roles`` is a role-set index or role names (any order)."""
    if isinstance(roles, int) or hasattr(roles, "__index__"):
        r = int(roles)  # type: ignore[arg-type]
        if not 0 <= r < N_ROLES:
            raise ValueError(f"role-set index must be in [0, {N_ROLES}), got {r}")
    else:
        names = (roles,) if isinstance(roles, str) else tuple(roles)
        matches = [i for i, rs in enumerate(ROLE_SETS) if set(rs) == set(names)]
        if not matches:
            raise ValueError(f"roles must be one of {ROLE_SETS}, got {names}")
        r = matches[0]
    if level not in LEVELS:
        raise ValueError(f"level must be one of {LEVELS}, got {level}")
    return TABLE.index[r][level - 1]


def decode_action(a: int) -> tuple[bool, int, int]:
    """``(think, role_set, level)`` of action index ``a`` (role_set, level are -1 for ACT)."""
    a = int(a)
    if not 0 <= a < N_ACTIONS:
        raise ValueError(f"action index must be in [0, {N_ACTIONS}), got {a}")
    if a == ACT:
        return False, -1, -1
    return True, TABLE.role_of[a], TABLE.level_of[a] + 1


def action_name(a: int) -> str:
    """The action's stable name: ``ACT``, ``THINK(planner,1)``, ``THINK(planner+verifier,2)``."""
    think, r, level = decode_action(a)
    return f"THINK({'+'.join(ROLE_SETS[r])},{level})" if think else "ACT"


#: Names of the 7 actions in index order (in records, traces and checkpoints).
ACTION_NAMES: tuple[str, ...] = tuple(action_name(a) for a in range(N_ACTIONS))

#: Actions of the paper's own preset: c=1 planner at 256 tokens; c=2 planner then verifier at 512.
PAPER_PRESET = (ACT, action_index(0, 1), action_index(2, 2))
#: Full Reasoning's action: both roles at level 2.
FULL_REASONING = action_index(2, 2)
