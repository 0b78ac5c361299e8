"""Faults of the LLM endpoint: timeouts, transient errors, rate limits, outages, retries.

``EndpointFaults`` is the fault model (every fault off by default); ``SlidingWindowLimiter``
the token bucket behind the requests- and tokens-per-minute limits. ``LLMEndpoint`` applies
them per attempt (see ``sim.endpoint``).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from rarrl_des.sim.rng import BlockStream

ERRORS = ("timeout", "transient", "rate_limited", "outage")
JITTERS = ("none", "full", "equal")


@dataclass(frozen=True)
class EndpointFaults:
    """Fault model of the endpoint; every fault is off by default.

    - ``timeout_s``: an attempt whose service time would exceed it holds its slot for
      ``timeout_s`` and fails with ``"timeout"``; its prompt tokens are spent (the provider
      read the prompt), no completion is returned. Time in the queue does not count.
    - ``p_transient``: probability that an attempt fails with ``"transient"`` (a 5xx) after
      ``transient_fraction`` of its drawn service time; its prompt tokens are spent.
    - ``rpm`` / ``tpm``: requests and tokens per ``window_s`` (60 s). An attempt is admitted
      only if the attempts admitted in the last ``window_s`` seconds plus itself stay within
      both limits, counting ``prompt + max_tokens`` (the token model's worst case) against
      ``tpm``. This is a token bucket whose spent tokens come back ``window_s`` after they
      were spent, so no 60 s sliding window ever holds more than the limit (a bucket refilled
      at a constant rate would admit up to twice the limit after an idle minute). Admitted
      attempts count even if they then fail; rejected ones (429) do not. A rejected attempt
      gets ``retry_after`` = the time until both buckets have room for it; a request larger
      than a whole limit fails at once without retries.
    - ``outages``: ``(start_s, end_s)`` windows; an attempt made in one, or whose slot comes
      free in one, fails at once with ``"outage"`` and spends nothing. Calls already in
      service finish.
    - Retries: up to ``max_retries`` more attempts after a failure. The delay after failed
      attempt ``n`` (0-based) is ``d = min(max_backoff_s, base_s * factor**n)`` with jitter
      ``"none"`` (d), ``"full"`` (U[0, d], the default) or ``"equal"`` (d/2 + U[0, d/2]),
      uniforms from the fault stream; after a 429 the delay is ``max(retry_after, that)``.
    """

    timeout_s: float | None = None
    p_transient: float = 0.0
    transient_fraction: float = 0.1
    rpm: float | None = None
    tpm: float | None = None
    window_s: float = 60.0
    max_retries: int = 2
    base_s: float = 0.5
    factor: float = 2.0
    max_backoff_s: float = 8.0
    jitter: str = "full"
    outages: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        if self.timeout_s is not None and not self.timeout_s > 0.0:
            raise ValueError(f"timeout_s must be positive, got {self.timeout_s!r}")
        if not 0.0 <= self.p_transient <= 1.0:
            raise ValueError(f"p_transient must be in [0, 1], got {self.p_transient!r}")
        if not 0.0 <= self.transient_fraction <= 1.0:
            raise ValueError(
                f"transient_fraction must be in [0, 1], got {self.transient_fraction!r}"
            )
        for name in ("rpm", "tpm"):
            v = getattr(self, name)
            if v is not None and not v > 0.0:
                raise ValueError(f"{name} must be positive, got {v!r}")
        if not self.window_s > 0.0:
            raise ValueError(f"window_s must be positive, got {self.window_s!r}")
        if int(self.max_retries) != self.max_retries or self.max_retries < 0:
            raise ValueError(f"max_retries must be an integer >= 0, got {self.max_retries!r}")
        if not (self.base_s >= 0.0 and self.factor >= 1.0 and self.max_backoff_s >= 0.0):
            raise ValueError("backoff needs base_s >= 0, factor >= 1 and max_backoff_s >= 0")
        if self.jitter not in JITTERS:
            raise ValueError(f"jitter must be one of {list(JITTERS)}, got {self.jitter!r}")
        windows = tuple(sorted((float(a), float(b)) for a, b in self.outages))
        for a, b in windows:
            if not b > a:
                raise ValueError(f"outage window ({a}, {b}) must have end > start")
        object.__setattr__(self, "outages", windows)  # any sequence of pairs, kept sorted

    @property
    def needs_stream(self) -> bool:
        """Whether any fault draws random numbers (transient errors or jittered backoff)."""
        return self.p_transient > 0.0 or (self.jitter != "none" and self.max_retries > 0)

    def backoff_cap_s(self, attempt: int) -> float:
        """Backoff before jitter after failed attempt ``attempt`` (0-based)."""
        if self.base_s == 0.0:
            return 0.0
        # Compare in logs so that a large attempt number cannot overflow.
        if math.log(self.base_s) + attempt * math.log(self.factor) >= math.log(
            max(self.max_backoff_s, 1e-300)
        ):
            return self.max_backoff_s
        return self.base_s * self.factor**attempt

    def backoff_s(self, attempt: int, stream: BlockStream | None) -> float:
        """Delay after failed attempt ``attempt`` (0-based), jitter drawn from ``stream``."""
        d = self.backoff_cap_s(attempt)
        if self.jitter == "none":
            return d
        u = stream.random()  # type: ignore[union-attr]
        return u * d if self.jitter == "full" else 0.5 * d + 0.5 * d * u


class SlidingWindowLimiter:
    """At most ``limit`` units admitted in any ``window_s``-second window.

    Each admission's units come back ``window_s`` seconds after it; memory holds only the
    admissions of the last window.
    """

    __slots__ = ("limit", "window_s", "_q", "_used")

    def __init__(self, limit: float, window_s: float = 60.0) -> None:
        self.limit = float(limit)
        self.window_s = float(window_s)
        self._q: deque[tuple[float, float]] = deque()  # (expiry time, amount)
        self._used = 0.0

    def _expire(self, now: float) -> None:
        q = self._q
        while q and q[0][0] <= now:
            self._used -= q.popleft()[1]
        if not q:
            self._used = 0.0  # no float drift across idle periods

    def retry_after(self, now: float, amount: float) -> float:
        """0 if ``amount`` fits now, else seconds until it fits (inf if it never can)."""
        if amount > self.limit:
            return math.inf
        self._expire(now)
        excess = self._used + amount - self.limit
        if excess <= 1e-9:
            return 0.0
        freed = 0.0
        for expiry, a in self._q:
            freed += a
            if freed >= excess - 1e-9:
                # A hair past the expiry so that the retry finds the entry gone.
                return expiry - now + 1e-9
        return math.inf  # unreachable: the whole window frees ``_used`` >= excess

    def admit(self, now: float, amount: float) -> None:
        self._q.append((now + self.window_s, amount))
        self._used += amount
