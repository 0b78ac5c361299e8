"""The LLM endpoint: ``concurrency`` slots, a queue, service times, tokens and faults.

Usable on its own in any ``simpy.Environment``::

    result = yield from endpoint.call("planner", 512)   # inside a SimPy process

A call waits for a slot (FIFO, or by priority), then draws its tokens and its service time
(in that order, when service starts, so draws follow the deterministic order of service) and
holds the slot for the service time. Latency = queue wait + service (+ backoff with faults).

Faults (``EndpointFaults``) add, per attempt and in this order: outage windows (fail fast),
rate limits on requests and tokens per minute (HTTP 429 with ``retry_after``), the queue,
transient errors and timeouts; failed attempts are retried with exponential backoff. A call
that still fails returns ``ok=False`` with the tokens it spent; the robot goes on.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Generator
from dataclasses import dataclass, field
from typing import Any

import simpy

from rarrl_des.sim.latency import LatencyModel
from rarrl_des.sim.rng import BlockStream
from rarrl_des.sim.tokens import TokenCostModel

#: What ``LLMEndpoint.call`` returns: a SimPy process body whose value is the result.
CallGenerator = Generator[simpy.Event, Any, "CallResult"]

ERRORS = ("timeout", "transient", "rate_limited", "outage")
JITTERS = ("none", "full", "equal")


@dataclass(slots=True)
class CallResult:
    """The outcome of one ``LLMEndpoint.call`` (all attempts together).

    ``latency_s = wait_s + service_s + backoff_s`` is the time from the request to the answer
    (or to the final failure). Tokens: ``prompt_tokens`` sums the prompts of every attempt
    that reached the model; ``completion_tokens`` is the successful attempt's completion
    (0 on failure); ``tokens`` is their sum, what the budget is charged.
    """

    role: str
    max_tokens: int
    ok: bool
    t_request: float
    wait_s: float
    service_s: float
    latency_s: float
    prompt_tokens: int
    completion_tokens: int
    tokens: int
    attempts: int = 1
    error: str | None = None
    backoff_s: float = 0.0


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


class LLMEndpoint:
    """A shared LLM endpoint with ``concurrency`` slots.

    ``discipline="fifo"`` serves in request order (``priority`` is ignored);
    ``"priority"`` serves the lowest ``priority`` value first, FIFO among equals (no
    preemption). ``faults=None`` takes a lean code path with no fault checks at all.
    """

    def __init__(
        self,
        env: simpy.Environment,
        latency: LatencyModel,
        tokens: TokenCostModel,
        latency_stream: BlockStream,
        token_stream: BlockStream,
        concurrency: int = 1,
        discipline: str = "fifo",
        faults: EndpointFaults | None = None,
        fault_stream: BlockStream | None = None,
    ) -> None:
        if int(concurrency) != concurrency or concurrency < 1:
            raise ValueError(f"concurrency must be an integer >= 1, got {concurrency!r}")
        if discipline not in ("fifo", "priority"):
            raise ValueError(f"discipline must be 'fifo' or 'priority', got {discipline!r}")
        if faults is not None and faults.needs_stream and fault_stream is None:
            raise ValueError("these faults draw random numbers: pass a fault_stream")
        self.env = env
        self.latency = latency
        self.tokens = tokens
        self.latency_stream = latency_stream
        self.token_stream = token_stream
        self.concurrency = int(concurrency)
        self.discipline = discipline
        self.faults = faults
        self.fault_stream = fault_stream
        self._prio = discipline == "priority"
        self._resource: simpy.Resource = (
            simpy.PriorityResource(env, capacity=self.concurrency)
            if self._prio
            else simpy.Resource(env, capacity=self.concurrency)
        )
        self._limiters: list[tuple[SlidingWindowLimiter, bool]] = []  # (limiter, counts tokens)
        if faults is not None:
            if faults.rpm is not None:
                self._limiters.append((SlidingWindowLimiter(faults.rpm, faults.window_s), False))
            if faults.tpm is not None:
                self._limiters.append((SlidingWindowLimiter(faults.tpm, faults.window_s), True))
        #: Set to a list to log ``(time, role, tokens counted)`` of every rate-limit admission.
        self.admission_log: list[tuple[float, str, int]] | None = None
        self.reset_stats()

    # -- statistics ---------------------------------------------------------------------

    def reset_stats(self) -> None:
        """Start the statistics afresh at ``env.now`` (e.g. after a warm-up)."""
        self.stats = EndpointStats()
        self._t0 = self.env.now
        self._busy_area = 0.0
        self._busy_t = self.env.now
        self._n_busy = self._resource.count

    def utilization(self, now: float | None = None) -> float:
        """Busy slot-seconds / (concurrency * elapsed) since the stats started."""
        now = self.env.now if now is None else now
        elapsed = now - self._t0
        if elapsed <= 0.0:
            return 0.0
        area = self._busy_area + self._n_busy * (now - self._busy_t)
        return area / (self.concurrency * elapsed)

    @property
    def queue_length(self) -> int:
        """Requests waiting for a slot now."""
        return len(self._resource.queue)

    @property
    def in_service(self) -> int:
        """Slots busy now."""
        return self._resource.count

    def worst_case_tokens(self, role: str, max_tokens: int) -> int:
        """Most tokens one call can spend, retries included.

        Without faults this is the token model's worst case (prompt + ``max_tokens``). With
        faults that can fail an attempt after the model read its prompt (timeouts, transient
        errors) and retries, each failed attempt adds one prompt: ``worst_case +
        max_retries * prompt``. Reserving this much keeps a budget from going negative.
        """
        worst = self.tokens.worst_case(role, max_tokens)
        f = self.faults
        if f is not None and f.max_retries and (f.timeout_s is not None or f.p_transient > 0.0):
            worst += f.max_retries * self.tokens.prompt(role)
        return worst

    def _busy(self, now: float, delta: int) -> None:
        self._busy_area += self._n_busy * (now - self._busy_t)
        self._busy_t = now
        self._n_busy += delta

    def _record(self, r: CallResult) -> None:
        s = self.stats
        s.n_calls += 1
        s.n_attempts += r.attempts
        if r.ok:
            s.n_ok += 1
        else:
            s.errors[r.error] += 1  # type: ignore[index]
        s.prompt_tokens += r.prompt_tokens
        s.completion_tokens += r.completion_tokens
        w = r.wait_s
        s.wait_sum += w
        s.wait_sq_sum += w * w
        if w > s.wait_max:
            s.wait_max = w
        s.service_sum += r.service_s
        s.latency_sum += r.latency_s
        s.waits.add(w)

    # -- calls --------------------------------------------------------------------------

    def call(self, role: str, max_tokens: int, priority: int = 0) -> CallGenerator:
        """Generator of one call: ``result = yield from endpoint.call(role, max_tokens)``.

        Also usable as ``env.process(endpoint.call(...))``; the process value is the
        ``CallResult``.
        """
        if self.faults is None:
            return self._call_plain(role, max_tokens, priority)
        return self._call_faulty(role, max_tokens, priority)

    def _call_plain(self, role: str, max_tokens: int, priority: int) -> CallGenerator:
        env = self.env
        t0 = env.now
        res = self._resource
        with res.request(priority=priority) if self._prio else res.request() as req:
            yield req
            start = env.now
            prompt, completion = self.tokens.draw(role, max_tokens, self.token_stream)
            service = self.latency.sample(self.latency_stream, completion)
            # Busy-time integral, inlined (see _busy): this is the hot path.
            self._busy_area += self._n_busy * (start - self._busy_t)
            self._busy_t = start
            self._n_busy += 1
            try:
                yield env.timeout(service)
            finally:
                end = env.now
                self._busy_area += self._n_busy * (end - self._busy_t)
                self._busy_t = end
                self._n_busy -= 1
        r = CallResult(
            role, max_tokens, True, t0, start - t0, service, end - t0,
            prompt, completion, prompt + completion,
        )  # fmt: skip
        self._record(r)
        return r

    def _in_outage(self, now: float) -> bool:
        for a, b in self.faults.outages:  # type: ignore[union-attr]
            if now < a:
                return False
            if now < b:
                return True
        return False

    def _call_faulty(self, role: str, max_tokens: int, priority: int) -> CallGenerator:
        env = self.env
        f: EndpointFaults = self.faults  # type: ignore[assignment]
        res = self._resource
        t0 = env.now
        wait = service = backoff = 0.0
        prompt_spent = completion = 0
        attempt = 0
        # What the token bucket counts per attempt: prompt + max_tokens.
        worst = self.tokens.worst_case(role, max_tokens) if self._limiters else 0
        while True:
            error = None
            retry_after = 0.0
            now = env.now
            if f.outages and self._in_outage(now):
                error = "outage"
            elif self._limiters:
                for lim, by_tokens in self._limiters:
                    ra = lim.retry_after(now, worst if by_tokens else 1)
                    if ra > retry_after:
                        retry_after = ra
                if retry_after > 0.0:
                    error = "rate_limited"
                    self.stats.n_rejected += 1
                else:
                    for lim, by_tokens in self._limiters:
                        lim.admit(now, worst if by_tokens else 1)
                    if self.admission_log is not None:
                        self.admission_log.append((now, role, worst))
            if error is None:
                with res.request(priority=priority) if self._prio else res.request() as req:
                    yield req
                    start = env.now
                    wait += start - now
                    if f.outages and self._in_outage(start):
                        error = "outage"
                    else:
                        prompt, c = self.tokens.draw(role, max_tokens, self.token_stream)
                        s = self.latency.sample(self.latency_stream, c)
                        if f.p_transient > 0.0 and self.fault_stream.random() < f.p_transient:  # type: ignore[union-attr]
                            s *= f.transient_fraction
                            error = "transient"
                        if f.timeout_s is not None and s > f.timeout_s:
                            s = f.timeout_s
                            error = "timeout"
                        self._busy(start, 1)
                        try:
                            yield env.timeout(s)
                        finally:
                            self._busy(env.now, -1)
                        service += s
                        prompt_spent += prompt
                        if error is None:
                            completion = c
            attempt += 1
            if error is None or attempt > f.max_retries or retry_after == math.inf:
                break
            d = f.backoff_s(attempt - 1, self.fault_stream)
            if retry_after > d:
                d = retry_after
            if d > 0.0:
                yield env.timeout(d)
            backoff += d
        r = CallResult(
            role, max_tokens, error is None, t0, wait, service, env.now - t0,
            prompt_spent, completion, prompt_spent + completion, attempt, error, backoff,
        )  # fmt: skip
        self._record(r)
        return r
