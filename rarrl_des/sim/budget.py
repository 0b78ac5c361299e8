"""Per-episode reasoning budget (tokens) with reservations and shocks.

A THINK reserves its worst-case cost before its calls start and settles the actual cost when
they end, so a shock arriving mid-call can never drive the budget negative: the shock cuts
only the unreserved remainder.
"""

from __future__ import annotations


class Budget:
    """Token budget of one episode (or one robot)."""

    __slots__ = ("total", "remaining", "reserved", "spent", "shock_times", "shock_cuts")

    def __init__(self, total: float) -> None:
        if not total > 0:
            raise ValueError(f"budget must be > 0, got {total}")
        self.total = float(total)
        self.remaining = float(total)  # unreserved tokens still available
        self.reserved = 0.0
        self.spent = 0.0
        self.shock_times: list[float] = []
        self.shock_cuts: list[float] = []

    def can_afford(self, tokens: float) -> bool:
        """Whether a cost of ``tokens`` (worst case) fits in the unreserved remainder."""
        return tokens <= self.remaining

    def reserve(self, tokens: float) -> None:
        if tokens > self.remaining:
            raise ValueError("reservation exceeds the remaining budget")
        self.remaining -= tokens
        self.reserved += tokens

    def settle(self, reserved: float, actual: float) -> None:
        """Release a reservation, charging ``actual`` (<= reserved) tokens."""
        if actual > reserved + 1e-9:
            raise ValueError("a call spent more than its reservation")
        self.reserved -= reserved
        self.remaining += reserved - actual
        self.spent += actual

    def shock(self, now: float, fraction: float) -> float:
        """Cut the unreserved remainder by ``fraction``; returns the tokens removed."""
        cut = self.remaining * fraction
        self.remaining -= cut
        self.shock_times.append(now)
        self.shock_cuts.append(cut)
        return cut

    @property
    def fraction_left(self) -> float:
        """Remaining (unreserved plus reserved) budget as a fraction of the total."""
        return (self.remaining + self.reserved) / self.total
