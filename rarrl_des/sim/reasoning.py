"""What thinking does: guidance, and the reasoning gain of each role and level.

(Which THINK actions exist, and their encoding, is ``sim.actions``.) Guidance is the only
channel from reasoning to execution (the executor is fixed):

* the planner's plan persists for the next ``plan_horizon`` steps and lowers decision errors
  (wrong region, wrong sub-action, suboptimal move) and navigation failures;
* the verifier checks the current step's perception or grasp (false positives, false
  negatives, failed grasps, slips) for that step only.

For each failure mode a role addresses, ``P_fail_think = (1 - alpha) * P_fail_exec`` with
``alpha = eta_role * g(level) * u(s)`` (paper appendix), ``u(s)`` the normalized uncertainty.
"""

from __future__ import annotations

from dataclasses import dataclass

from .actions import PLANNER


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
