"""The low-level executor's high-level actions and their durations.

The executor is fixed: it never learns. What it does next is chosen by the task from its own
state and the current guidance; how long an action takes is drawn here from a lognormal
distribution per action kind (defaults near an AI2-THOR step, 0.3-1 s, so that one LLM call
costs more wall-clock time than one action: the tension the paper studies).
"""

from __future__ import annotations

import math

from .rng import BlockStream

#: Action kinds. The delivery family uses the first five (the paper's action set); the abstract
#: tasks use ``SUBACTION`` (decomposition) and ``MOVE`` (structured navigation).
NAVIGATE, INSPECT, PICK, DELIVER, WAIT, SUBACTION, MOVE = range(7)
ACTION_KINDS = ("navigate", "inspect", "pick", "deliver", "wait", "subaction", "move")

#: Default duration of each action kind: (mean seconds, coefficient of variation).
DEFAULT_DURATIONS: dict[str, tuple[float, float]] = {
    "navigate": (1.0, 0.3),
    "inspect": (0.5, 0.3),
    "pick": (0.6, 0.3),
    "deliver": (1.0, 0.3),
    "wait": (0.5, 0.2),
    "subaction": (0.6, 0.3),
    "move": (0.3, 0.3),
}


class ActionDurations:
    """Lognormal duration per action kind, with ``inflation`` and mean-preserving ``cv_scale``."""

    __slots__ = ("_mu", "_sigma", "means")

    def __init__(
        self,
        durations: dict[str, tuple[float, float]] | None = None,
        inflation: float = 1.0,
        cv_scale: float = 1.0,
    ) -> None:
        table = dict(DEFAULT_DURATIONS)
        if durations:
            unknown = set(durations) - set(table)
            if unknown:
                raise ValueError(f"unknown action kind(s): {sorted(unknown)}")
            table.update(durations)
        self._mu: list[float] = []
        self._sigma: list[float] = []
        self.means: list[float] = []
        for kind in ACTION_KINDS:
            mean, cv = table[kind]
            mean *= inflation
            cv *= cv_scale
            if mean <= 0:
                # A zero-duration action is allowed (the abstract tasks may not count time).
                self._mu.append(-math.inf)
                self._sigma.append(0.0)
            else:
                s2 = math.log1p(cv * cv)
                self._mu.append(math.log(mean) - 0.5 * s2)
                self._sigma.append(math.sqrt(s2))
            self.means.append(mean)

    def sample(self, kind: int, stream: BlockStream) -> float:
        """A duration in seconds for one action of ``kind``."""
        mu = self._mu[kind]
        if mu == -math.inf:
            return 0.0
        return math.exp(mu + self._sigma[kind] * stream.normal())
