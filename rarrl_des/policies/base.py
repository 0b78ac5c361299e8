"""The one interface every orchestration strategy implements."""

from __future__ import annotations

from typing import Any, Protocol

from ..sim.agent import DecisionContext


class Decider(Protocol):
    """Chooses ACT (0) or THINK(roles, level) (1-6) at each decision step.

    ``decide`` returns an action index, or a ``simpy.Event`` that an external agent will
    succeed with the index (``sim.driver.ExternalDecider``, behind the adapter, batched
    evaluation and the fleet trainer). It may only use what ``ctx`` exposes: observable
    state, never the latent difficulty or the true object location.
    """

    name: str

    def reset(self, episode: Any) -> None:
        """Called once per episode before its first decision."""

    def decide(self, ctx: DecisionContext) -> int: ...
