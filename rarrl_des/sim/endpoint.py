"""The LLM endpoint: ``concurrency`` slots, a queue, service times, tokens and faults.

Usable on its own in any ``simpy.Environment``::

    result = yield from endpoint.call("planner", 512)   # inside a SimPy process

A call waits for a slot (FIFO, or by priority), then draws its tokens and its service time
(in that order, when service starts, so draws follow the deterministic order of service) and
holds the slot for the service time. Latency = queue wait + service (+ backoff with faults).

Faults (``sim.faults.EndpointFaults``) add, per attempt and in this order: outage windows (fail fast),
rate limits on requests and tokens per minute (HTTP 429 with ``retry_after``), the queue,
transient errors and timeouts; failed attempts are retried with exponential backoff. A call
that still fails returns ``ok=False`` with the tokens it spent; the robot goes on.
"""

from __future__ import annotations

import math
from collections.abc import Generator
from dataclasses import dataclass
from typing import Any

import simpy

from rarrl_des.sim.endpoint_stats import EndpointStats
from rarrl_des.sim.faults import EndpointFaults, SlidingWindowLimiter
from rarrl_des.sim.latency import LatencyModel
from rarrl_des.sim.rng import BlockStream
from rarrl_des.sim.tokens import TokenCostModel

#: What ``LLMEndpoint.call`` returns: a SimPy process body whose value is the result.
CallGenerator = Generator[simpy.Event, Any, "CallResult"]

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
    ttft_s: float = math.nan  # time to first token of the last attempt (``split_ttft`` only)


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
        #: Set True (request records) to draw through the latency model's ``sample_split``
        #: (the same draws) and report each call's time to first token in ``ttft_s``.
        self.split_ttft = False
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

    def slot_request(self, priority: int = 0) -> simpy.Event:
        """A request for a slot (``with endpoint.slot_request(p) as req: yield req``): what
        ``sim.background`` queues with; a robot's call does the same inside ``call``."""
        res = self._resource
        return res.request(priority=priority) if self._prio else res.request()  # type: ignore[call-arg]

    def add_busy(self, delta: int) -> None:
        """``delta`` more (or fewer) busy slots from now (for the utilization)."""
        self._busy(self.env.now, delta)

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
            if self.split_ttft:
                first, service = self.latency.sample_split(self.latency_stream, completion)  # type: ignore[attr-defined]
            else:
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
        if self.split_ttft:
            r.ttft_s = first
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
        """Attempts (admission, then service) and backoffs until one succeeds, one fails for
        good (a request over a whole limit) or the retries run out."""
        env = self.env
        f: EndpointFaults = self.faults  # type: ignore[assignment]
        t0 = env.now
        wait = service = backoff = 0.0
        first = math.nan
        prompt_spent = completion = 0
        attempt = 0
        # What the token bucket counts per attempt: prompt + max_tokens.
        worst = self.tokens.worst_case(role, max_tokens) if self._limiters else 0
        while True:
            error, retry_after = self._admit(role, worst)
            if error is None:
                error, w, s, prompt, c, first = yield from self._attempt(role, max_tokens, priority)
                wait += w
                if s is not None:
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
            prompt_spent, completion, prompt_spent + completion, attempt, error, backoff, first,
        )  # fmt: skip
        self._record(r)
        return r

    def _admit(self, role: str, worst: int) -> tuple[str | None, float]:
        """Admission of an attempt now: ``(None, 0)``, an outage, or a 429 with its
        ``retry_after`` (counted against the limits only when admitted)."""
        f: EndpointFaults = self.faults  # type: ignore[assignment]
        now = self.env.now
        if f.outages and self._in_outage(now):
            return "outage", 0.0
        if not self._limiters:
            return None, 0.0
        retry_after = 0.0
        for lim, by_tokens in self._limiters:
            ra = lim.retry_after(now, worst if by_tokens else 1)
            if ra > retry_after:
                retry_after = ra
        if retry_after > 0.0:
            self.stats.n_rejected += 1
            return "rate_limited", retry_after
        for lim, by_tokens in self._limiters:
            lim.admit(now, worst if by_tokens else 1)
        if self.admission_log is not None:
            self.admission_log.append((now, role, worst))
        return None, 0.0

    def _attempt(self, role: str, max_tokens: int, priority: int):
        """One admitted attempt (a SimPy sub-process): queue for a slot, then serve it, or
        fail it (outage when the slot comes free, transient error, timeout).

        Returns ``(error, wait, service, prompt, completion, ttft)``; ``service`` is None when
        the attempt never reached the model (an outage); ``ttft`` is NaN unless ``split_ttft``
        (and then NaN for a failed attempt).
        """
        env = self.env
        f: EndpointFaults = self.faults  # type: ignore[assignment]
        res = self._resource
        now = env.now
        error = None
        with res.request(priority=priority) if self._prio else res.request() as req:
            yield req
            start = env.now
            if f.outages and self._in_outage(start):
                return "outage", start - now, None, 0, 0, math.nan
            prompt, c = self.tokens.draw(role, max_tokens, self.token_stream)
            first = math.nan
            if self.split_ttft:
                first, s = self.latency.sample_split(self.latency_stream, c)  # type: ignore[attr-defined]
            else:
                s = self.latency.sample(self.latency_stream, c)
            if f.p_transient > 0.0 and self.fault_stream.random() < f.p_transient:  # type: ignore[union-attr]
                s *= f.transient_fraction
                error = "transient"
            if f.timeout_s is not None and s > f.timeout_s:
                s = f.timeout_s
                error = "timeout"
            if error is not None:
                first = math.nan
            self._busy(start, 1)
            try:
                yield env.timeout(s)
            finally:
                self._busy(env.now, -1)
        return error, start - now, s, prompt, c, first
