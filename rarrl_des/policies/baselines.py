"""The non-learned strategies of the paper: No, Full, Fixed and Heuristic reasoning."""

from __future__ import annotations

from dataclasses import dataclass

from ..sim.actions import ACT, FULL_REASONING
from ..sim.agent import DecisionContext


@dataclass
class NeverDecider:
    """No Reasoning: always act directly."""

    name: str = "never"

    def reset(self, episode=None) -> None:
        pass

    def decide(self, ctx: DecisionContext) -> int:
        return ACT


@dataclass
class AlwaysDecider:
    """Full Reasoning: think (both roles, level 2 by default) at every step."""

    name: str = "always"
    action: int = FULL_REASONING

    def reset(self, episode=None) -> None:
        pass

    def decide(self, ctx: DecisionContext) -> int:
        return self.action


@dataclass
class FixedDecider:
    """Fixed Invocation: think every ``k`` steps (steps 0, k, 2k, ...)."""

    k: int = 3
    name: str = "fixed"
    action: int = FULL_REASONING

    def reset(self, episode=None) -> None:
        pass

    def decide(self, ctx: DecisionContext) -> int:
        return self.action if ctx.step % self.k == 0 else ACT


@dataclass
class HeuristicDecider:
    """Heuristic Budget: think when an observable uncertainty proxy exceeds a threshold.

    The proxy uses only what the paper allows (no explicit uncertainty estimates):
    ``recent failure rate + repeat_weight * [the last action repeats the one before]``.
    """

    threshold: float = 0.4
    name: str = "heuristic"
    action: int = FULL_REASONING
    repeat_weight: float = 0.5

    def reset(self, episode=None) -> None:
        pass

    def proxy(self, ctx: DecisionContext) -> float:
        return ctx.recent_fail_rate + (self.repeat_weight if ctx.repeated else 0.0)

    def decide(self, ctx: DecisionContext) -> int:
        return self.action if self.proxy(ctx) >= self.threshold else ACT
