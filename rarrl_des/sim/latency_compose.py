"""Latency models made of other models: a shifted one (a latency floor), a mixture of
components (a body and a tail), and a token-dependent one (time to first token plus a drawn
time per output token times the call's completion tokens).

They are what ``rarrl-des calibrate`` fits to measured traces (docs/calibration.md) and are
built from a scenario's fields by ``sim.latency_build.make_latency_model``. Like every model
they draw from the ``BlockStream`` the endpoint hands in, in a fixed order per call.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from rarrl_des.sim.latency import LatencyModel
from rarrl_des.sim.rng import BlockStream

__all__ = ["MixtureLatency", "ShiftedLatency", "TokenDependentLatency"]


class ShiftedLatency:
    """``shift_s + X``, X a model of its own: no call is faster than ``shift_s``.

    Measured latencies often have a floor (network round trip, prefill of a long prompt) that a
    distribution with its location at 0 cannot follow.
    """

    __slots__ = ("base", "shift_s", "mean_s", "std_s")

    def __init__(self, base: LatencyModel, shift_s: float) -> None:
        shift_s = float(shift_s)
        if not (shift_s >= 0.0 and math.isfinite(shift_s)):
            raise ValueError(f"shift_s must be a non-negative number, got {shift_s!r}")
        self.base = base
        self.shift_s = shift_s
        self.mean_s = shift_s + base.mean_s
        self.std_s = base.std_s

    def sample(self, stream: BlockStream, completion_tokens: int = 0) -> float:
        return self.shift_s + self.base.sample(stream, completion_tokens)


class MixtureLatency:
    """With probability ``weight_i`` a draw of component ``i`` (weights normalized to sum 1).

    One uniform picks the component, then the component draws. ``mean_s`` and ``std_s`` are
    the mixture's: ``sum w_i m_i`` and ``sqrt(sum w_i (s_i^2 + m_i^2) - mean^2)``.
    """

    __slots__ = ("components", "weights", "_cumulative", "mean_s", "std_s")

    def __init__(self, components: Sequence[tuple[float, LatencyModel]]) -> None:
        if len(components) < 1:
            raise ValueError("a latency mixture needs at least one component")
        weights = [float(w) for w, _ in components]
        if not all(w > 0.0 and math.isfinite(w) for w in weights):
            raise ValueError(f"mixture weights must be positive numbers, got {weights}")
        total = math.fsum(weights)
        self.weights = tuple(w / total for w in weights)
        self.components = tuple(m for _, m in components)
        acc, cum = 0.0, []
        for w in self.weights:
            acc += w
            cum.append(acc)
        cum[-1] = 1.0  # no gap at the top from rounding
        self._cumulative = tuple(cum)
        self.mean_s = math.fsum(w * m.mean_s for w, m in zip(self.weights, self.components, strict=True))
        second = math.fsum(w * (m.std_s**2 + m.mean_s**2)
                           for w, m in zip(self.weights, self.components, strict=True))
        self.std_s = math.sqrt(max(second - self.mean_s**2, 0.0))

    def sample(self, stream: BlockStream, completion_tokens: int = 0) -> float:
        u = stream.random()
        for cum, model in zip(self._cumulative, self.components, strict=True):
            if u < cum:
                return model.sample(stream, completion_tokens)
        return self.components[-1].sample(stream, completion_tokens)  # pragma: no cover


class TokenDependentLatency:
    """Service = TTFT + ITL * ``completion_tokens``, TTFT and ITL each drawn per call.

    ``ttft``: time to the first token (s); ``itl``: the call's time per further output token
    (s/token, one draw per call: a slow call is slow throughout). A 512-token answer takes
    longer than a 256-token one, as on real endpoints. ``mean_s`` and ``std_s`` describe a call
    of ``mean_completion_tokens`` tokens (TTFT and ITL independent).
    ``sample_split`` gives the time to the first token with the service time (the endpoint's
    records report it).
    """

    __slots__ = ("ttft", "itl", "mean_completion_tokens", "mean_s", "std_s")

    def __init__(self, ttft: LatencyModel, itl: LatencyModel,
                 mean_completion_tokens: float = 0.0) -> None:
        n = float(mean_completion_tokens)
        if not (n >= 0.0 and math.isfinite(n)):
            raise ValueError(f"mean_completion_tokens must be a non-negative number, got {n!r}")
        self.ttft = ttft
        self.itl = itl
        self.mean_completion_tokens = n
        self.mean_s = self.mean_for(n)
        self.std_s = math.sqrt(ttft.std_s**2 + (n * itl.std_s) ** 2)

    def mean_for(self, completion_tokens: float) -> float:
        """Mean service time of a call that generates ``completion_tokens`` tokens."""
        return self.ttft.mean_s + completion_tokens * self.itl.mean_s

    def sample(self, stream: BlockStream, completion_tokens: int = 0) -> float:
        return self.ttft.sample(stream) + completion_tokens * self.itl.sample(stream)

    def sample_split(self, stream: BlockStream, completion_tokens: int = 0) -> tuple[float, float]:
        """``(time to first token, service time)`` of one call (the same draws as ``sample``)."""
        first = self.ttft.sample(stream)
        return first, first + completion_tokens * self.itl.sample(stream)

