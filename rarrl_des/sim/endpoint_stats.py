"""What an LLM endpoint keeps about its finished calls, in bounded memory."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from rarrl_des.sim.faults import ERRORS


class WaitHistogram:
    """Fixed log-spaced bins of queue waits, for quantiles in bounded memory.

    Zero waits are counted apart; positive waits fall in ``per_decade`` bins per decade
    between ``lo_s`` and ``hi_s`` (outside: the end bins). Quantiles interpolate geometrically
    within a bin: relative error below ``10**(1/per_decade) - 1`` (4.7% at 50 per decade).
    """

    __slots__ = ("lo_s", "hi_s", "per_decade", "counts", "n_zero", "n", "_log_lo", "_nb")

    def __init__(self, lo_s: float = 1e-4, hi_s: float = 1e5, per_decade: int = 50) -> None:
        self.lo_s = lo_s
        self.hi_s = hi_s
        self.per_decade = per_decade
        self._log_lo = math.log10(lo_s)
        self._nb = int(round((math.log10(hi_s) - self._log_lo) * per_decade))
        self.counts = [0] * self._nb
        self.n_zero = 0
        self.n = 0

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, WaitHistogram):
            return NotImplemented
        return (self.lo_s, self.hi_s, self.per_decade, self.n_zero, self.counts) == (
            other.lo_s, other.hi_s, other.per_decade, other.n_zero, other.counts
        )  # fmt: skip

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"WaitHistogram(n={self.n}, n_zero={self.n_zero}, p50={self.quantile(0.5):.4g})"

    def add(self, w: float) -> None:
        self.n += 1
        if w <= 0.0:
            self.n_zero += 1
            return
        i = int((math.log10(w) - self._log_lo) * self.per_decade) if w > self.lo_s else 0
        self.counts[i if i < self._nb else self._nb - 1] += 1

    def quantile(self, q: float) -> float:
        """Approximate ``q``-quantile of the waits (nan when empty)."""
        if self.n == 0:
            return math.nan
        target = q * self.n
        if target <= self.n_zero:
            return 0.0
        acc = float(self.n_zero)
        for i, c in enumerate(self.counts):
            if c and acc + c >= target:
                frac = (target - acc) / c
                return 10.0 ** (self._log_lo + (i + frac) / self.per_decade)
            acc += c
        return self.hi_s


@dataclass(slots=True)
class EndpointStats:
    """Running aggregates over finished calls (bounded memory)."""

    n_calls: int = 0
    n_ok: int = 0
    n_attempts: int = 0
    n_rejected: int = 0  # 429 answers
    errors: dict[str, int] = field(default_factory=lambda: dict.fromkeys(ERRORS, 0))
    prompt_tokens: int = 0
    completion_tokens: int = 0
    wait_sum: float = 0.0
    wait_sq_sum: float = 0.0
    wait_max: float = 0.0
    service_sum: float = 0.0
    latency_sum: float = 0.0
    waits: WaitHistogram = field(default_factory=WaitHistogram)

    @property
    def mean_wait_s(self) -> float:
        return self.wait_sum / self.n_calls if self.n_calls else math.nan

    @property
    def mean_latency_s(self) -> float:
        return self.latency_sum / self.n_calls if self.n_calls else math.nan

    def wait_quantile(self, q: float) -> float:
        return self.waits.quantile(q)
