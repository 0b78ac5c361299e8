"""What thinking does: the 7 orchestration actions, guidance, and the reasoning gain.

Guidance is the only channel from reasoning to execution (the executor is fixed):

* the planner's plan persists for the next ``plan_horizon`` steps and lowers decision errors
  (wrong region, wrong sub-action, suboptimal move) and navigation failures;
* the verifier checks the current step's perception or grasp (false positives, false
  negatives, failed grasps, slips) for that step only.

For each failure mode a role addresses, ``P_fail_think = (1 - alpha) * P_fail_exec`` with
``alpha = eta_role * g(level) * u(s)`` (paper appendix), ``u(s)`` the normalized uncertainty.
"""

from __future__ import annotations

from dataclasses import dataclass

PLANNER, VERIFIER = "planner", "verifier"

#: Role sets, in the order of the action encoding; roles of a set are called in this order.
ROLE_SETS: tuple[tuple[str, ...], ...] = ((PLANNER,), (VERIFIER,), (PLANNER, VERIFIER))
LEVEL_MAX_TOKENS = {1: 256, 2: 512}

ACT = 0
N_ACTIONS = 7


def action_index(role_set: int, level: int) -> int:
    """Index of THINK(ROLE_SETS[role_set], level); 0 is ACT."""
    return 1 + 2 * role_set + (level - 1)


def decode_action(a: int) -> tuple[bool, int, int]:
    """``(think, role_set, level)`` of action index ``a`` (role_set, level are -1 for ACT)."""
    if a == ACT:
        return False, -1, -1
    r, lv = divmod(a - 1, 2)
    return True, r, lv + 1


ACTION_NAMES: tuple[str, ...] = ("ACT",) + tuple(
    f"THINK({'+'.join(ROLE_SETS[r])},{lv})" for r in range(3) for lv in (1, 2)
)

#: Actions of the paper's own preset: c=1 planner at 256 tokens; c=2 planner then verifier at 512.
PAPER_PRESET = (ACT, action_index(0, 1), action_index(2, 2))
FULL_REASONING = action_index(2, 2)


@dataclass(frozen=True)
class ReasoningParams:
    """How strong reasoning is (per scenario)."""

    eta_planner: float = 0.9
    eta_verifier: float = 0.9
    g1: float = 0.6
    g2: float = 1.0
    plan_horizon: int = 4
    uncertainty_blend: float = 0.5  # how much recent failures raise u(s)

    def strength(self, role: str, level: int) -> float:
        eta = self.eta_planner if role == PLANNER else self.eta_verifier
        return eta * (self.g1 if level == 1 else self.g2)


class Guidance:
    """Guidance currently in force for the executor."""

    __slots__ = ("plan_strength", "plan_steps_left", "verify_strength")

    def __init__(self) -> None:
        self.plan_strength = 0.0
        self.plan_steps_left = 0
        self.verify_strength = 0.0

    def set_plan(self, strength: float, horizon: int) -> None:
        self.plan_strength = strength
        self.plan_steps_left = horizon

    def planner_alpha(self, u: float) -> float:
        return self.plan_strength * u if self.plan_steps_left > 0 else 0.0

    def verifier_alpha(self, u: float) -> float:
        return self.verify_strength * u

    def after_step(self) -> None:
        """Advance one executed step: the plan ages, a verification is used up."""
        if self.plan_steps_left > 0:
            self.plan_steps_left -= 1
            if self.plan_steps_left == 0:
                self.plan_strength = 0.0
        self.verify_strength = 0.0

    @property
    def active(self) -> bool:
        return self.plan_steps_left > 0 or self.verify_strength > 0.0
