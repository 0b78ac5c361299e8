"""Background load: other tenants' requests on the shared LLM endpoint.

A robot fleet rarely has an endpoint to itself. ``BackgroundLoad`` replays arrival times and
completion token counts (a measured trace such as Azure's LLM inference trace, times
multiplied by ``time_scale``) or draws them (Gamma inter-arrival times with a set rate and
coefficient of variation, the synthetic alternative), and ``start`` runs them as SimPy
processes: each request queues for a slot of the endpoint like a robot's call (FIFO, or
priority ``BACKGROUND_PRIORITY`` under ``discipline: priority``), holds it for a service time
drawn from the endpoint's latency model with its completion tokens, and leaves. Its draws come
from the episode's ``background`` stream, so turning background load on does not move the
robots' own draws. Background requests count in the endpoint's utilization, not in its call
statistics (which are the robots').

At most ``MAX_WAITING`` background requests wait for a slot at a time, so an endpoint that
cannot keep up holds a bounded queue, not one live process per arrival (issue 30 item 5). A
replayed arrival beyond them is turned away (as a server sheds load; counted in
``turned_away``); Gamma arrivals pause until one of the waiting requests gets its slot (no
arrival is drawn, let alone simulated, meanwhile: for Poisson arrivals the same in
distribution as turning them away, and the work stays proportional to what is served).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import simpy

from rarrl_des.sim.latency import _gamma_variate as gamma_variate
from rarrl_des.sim.rng import BlockStream

__all__ = ["BACKGROUND_PRIORITY", "MAX_WAITING", "BackgroundLoad"]

#: Priority of a background request under ``discipline: priority`` (robots use 0 or their id).
BACKGROUND_PRIORITY = 1_000_000

#: Background requests waiting for a slot at most; later arrivals are turned away. Each
#: waiting one is a SimPy process (about 2 kB): 10,000 are ~20 MB per episode.
MAX_WAITING = 10_000


@dataclass
class BackgroundLoad:
    """Arrivals of other tenants' requests: a replay (``times_s``, ``completion_tokens``) or,
    with ``rate_per_s``, Gamma inter-arrival times of coefficient of variation ``cv`` and
    ``mean_completion_tokens`` tokens each (Poisson at ``cv = 1``).

    ``arrivals`` (filled by ``start`` when ``log`` is set) lists the simulated arrival times;
    ``turned_away`` counts the arrivals since the last ``start`` that found ``max_waiting``
    requests waiting.
    """

    times_s: Sequence[float] = ()
    completion_tokens: Sequence[int] = ()
    time_scale: float = 1.0
    rate_per_s: float | None = None
    cv: float = 1.0
    mean_completion_tokens: int = 150
    log: bool = False
    arrivals: list[float] = field(default_factory=list)
    max_waiting: int = MAX_WAITING
    turned_away: int = 0

    def __post_init__(self) -> None:
        if self.rate_per_s is None:
            if len(self.times_s) != len(self.completion_tokens) or not len(self.times_s):
                raise ValueError("a background replay needs as many arrival times as token counts")
        elif not (self.rate_per_s > 0 and math.isfinite(self.rate_per_s)):
            raise ValueError(f"rate_per_s must be a positive number, got {self.rate_per_s!r}")
        if not (self.time_scale > 0 and math.isfinite(self.time_scale)):
            raise ValueError(f"time_scale must be a positive number, got {self.time_scale!r}")
        if not (self.cv > 0 and math.isfinite(self.cv)):
            raise ValueError(f"cv must be a positive number, got {self.cv!r}")

    def start(self, env: simpy.Environment, endpoint, stream: BlockStream) -> None:
        """Run the arrivals on ``endpoint`` (an ``LLMEndpoint``) from time 0."""
        self.turned_away = 0
        env.process(self._arrivals(env, endpoint, stream, _Queue(env)))

    def _arrivals(self, env: simpy.Environment, endpoint, stream: BlockStream, q: _Queue):
        """The arrivals of one episode; ``q``: its requests waiting for a slot (one per
        episode: episodes of one config may run side by side)."""
        if self.rate_per_s is None:
            scale = self.time_scale
            for t, c in zip(self.times_s, self.completion_tokens, strict=True):
                delay = t * scale - env.now
                if delay > 0.0:
                    yield env.timeout(delay)
                self._arrive(env, endpoint, stream, int(c), q)
            return
        shape = 1.0 / (self.cv * self.cv)
        gap_scale = 1.0 / (self.rate_per_s * shape)
        while True:
            if q.waiting >= self.max_waiting:
                yield q.space()  # the queue is full: the next arrival is drawn once it is not
            yield env.timeout(gap_scale * gamma_variate(stream, shape))
            self._arrive(env, endpoint, stream, self.mean_completion_tokens, q)

    def _arrive(self, env, endpoint, stream, tokens: int, q: _Queue) -> None:
        if self.log:
            self.arrivals.append(env.now)
        if q.waiting >= self.max_waiting:
            self.turned_away += 1
            return
        q.waiting += 1
        env.process(_serve(env, endpoint, stream, tokens, q))


class _Queue:
    """The background requests of one episode waiting for a slot, and an event for "one
    fewer" that the Gamma arrivals wait on while the queue is full."""

    __slots__ = ("env", "waiting", "_space")

    def __init__(self, env: simpy.Environment) -> None:
        self.env, self.waiting, self._space = env, 0, None

    def space(self) -> simpy.Event:
        self._space = self.env.event()
        return self._space

    def granted(self) -> None:
        self.waiting -= 1
        if self._space is not None:
            self._space.succeed()
            self._space = None


def _serve(env: simpy.Environment, endpoint, stream: BlockStream, tokens: int, q: _Queue):
    """One background request: a slot, a service time, the slot back."""
    with endpoint.slot_request(BACKGROUND_PRIORITY) as req:
        yield req
        q.granted()
        endpoint.add_busy(1)
        try:
            yield env.timeout(endpoint.latency.sample(stream, tokens))
        finally:
            endpoint.add_busy(-1)

