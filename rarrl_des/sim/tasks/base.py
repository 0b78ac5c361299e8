"""The task interface: a small state machine the fixed executor works through.

A task chooses the executor's next action from its own state and the guidance in force,
draws the outcome, and reports what the robot can observe. It never sees the decider.
"""

from __future__ import annotations

from ..reasoning import Guidance
from ..rng import BlockStream

#: Cap on any failure probability after scaling by the latent difficulty.
P_MAX = 0.95


def scaled(p: float, difficulty: float) -> float:
    """A failure probability scaled by the episode's latent difficulty, capped at P_MAX."""
    q = p * difficulty
    return P_MAX if q > P_MAX else q


def layout_flags(layout: BlockStream, count: tuple[int, int], p: float) -> list[bool]:
    """A task's sequence drawn from its layout stream: its length, uniform in ``count``, then
    for each element whether it is of the harder kind (with probability ``p``)."""
    n = count[0] + layout.integers(count[1] - count[0] + 1)
    return [layout.random() < p for _ in range(n)]


class Task:
    """Base class. Subclasses set the class attributes and ``u_stage`` (or override
    ``stage_uncertainty``) and implement ``step``; ``features`` defaults to the stage one-hot
    and ``progress``."""

    kind: str = ""
    STAGES: tuple[str, ...] = ()
    FEATURES: tuple[str, ...] = ()  # names of the task's observation features

    def __init__(self) -> None:
        self.stage = 0
        self.done = False
        self.success = False
        self.progress = 0.0  # fraction of the task completed, for records
        self.u_stage: tuple[float, ...] = ()  # the uncertainty of each stage

    def stage_uncertainty(self) -> float:
        """Normalized uncertainty of the current situation, in [0, 1] (before blending)."""
        return self.u_stage[self.stage]

    def features(self) -> list[float]:
        """Observable task features (len == len(FEATURES)), each in [0, 1]."""
        f = self.stage_one_hot()
        f.append(self.progress)
        return f

    def step(self, guidance: Guidance, u: float, rng: BlockStream) -> tuple[int, int, bool]:
        """Execute one action: returns ``(action kind, argument, visible failure)``.

        Sets ``done``/``success`` when the task ends.
        """
        raise NotImplementedError

    def stage_one_hot(self) -> list[float]:
        out = [0.0] * len(self.STAGES)
        out[self.stage] = 1.0
        return out
