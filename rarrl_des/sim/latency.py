"""Service-time models of an LLM call, in seconds.

Every model draws from a ``BlockStream`` handed in by the caller (no RNG of its own), exposes
``mean_s`` and ``std_s`` (after every knob is applied), and takes two knobs:

- ``inflation`` multiplies every sample (a provider that is 1.5x slower: ``inflation=1.5``);
- ``cv_scale`` multiplies the coefficient of variation at constant mean (more or less jitter,
  same average).

Defaults follow the paper's measurement of GPT-4o-mini in ALFRED: mean 0.82 s, p95 1.34 s
(std 0.27 s measured; the lognormal fitted to mean and p95 has std ~0.28 s). A scenario's
model is built by ``sim.latency_build.make_latency_model``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Protocol

from rarrl_des.sim.rng import BlockStream

#: The paper's measurement (appendix, "Latency Measurement", 300 calls).
PAPER_MEAN_S = 0.82
PAPER_P95_S = 1.34
PAPER_STD_S = 0.27

#: Standard normal 95th percentile.
Z95 = 1.6448536269514722

DISTRIBUTIONS = ("lognormal", "gamma", "weibull", "empirical", "exponential", "mixture")
#: The models set by a mean and a spread (a mixture's components, a time per token).
PARAMETRIC = ("lognormal", "gamma", "weibull", "exponential")


class LatencyModel(Protocol):
    """What the endpoint needs from a service-time model."""

    @property
    def mean_s(self) -> float: ...

    @property
    def std_s(self) -> float: ...

    def sample(self, stream: BlockStream, completion_tokens: int = 0) -> float: ...


def check_positive(name: str, value: float) -> float:
    value = float(value)
    if not (value > 0.0 and math.isfinite(value)):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return value


def lognormal_params_from_mean_p95(mean: float, p95: float) -> tuple[float, float]:
    """``(mu, sigma)`` of the lognormal with this mean and 95th percentile (closed form).

    From ``ln mean = mu + sigma^2/2`` and ``ln p95 = mu + z95*sigma``:
    ``sigma^2/2 - z95*sigma + ln(p95/mean) = 0``; the smaller root is taken (the larger one is
    a wildly skewed distribution with the same two numbers).
    """
    mean = check_positive("mean", mean)
    p95 = check_positive("p95", p95)
    if p95 <= mean:
        raise ValueError(f"p95 ({p95}) must exceed the mean ({mean}) for a lognormal fit")
    d = math.log(p95 / mean)
    disc = Z95 * Z95 - 2.0 * d
    if disc < 0.0:
        raise ValueError(
            f"no lognormal has mean {mean} and p95 {p95}: p95/mean must be at most "
            f"exp(z95^2/2) = {math.exp(Z95 * Z95 / 2):.3f}"
        )
    sigma = Z95 - math.sqrt(disc)
    mu = math.log(mean) - 0.5 * sigma * sigma
    return mu, sigma


class _MeanCvLatency:
    """A model set by its mean and coefficient of variation (lognormal, gamma, Weibull).

    ``_knobs`` checks the mean and both knobs and sets ``mean_s`` (the mean times
    ``inflation``); ``_fit(cv)`` sets the distribution's own parameters and ``std_s`` from the
    CV after ``cv_scale``. Given by mean and std unless a model says otherwise.
    """

    __slots__ = ("mean_s", "std_s", "inflation", "cv_scale")

    def __init__(
        self,
        mean_s: float = PAPER_MEAN_S,
        std_s: float = PAPER_STD_S,
        *,
        inflation: float = 1.0,
        cv_scale: float = 1.0,
    ) -> None:
        base_mean = self._knobs(mean_s, inflation, cv_scale)
        self._fit(check_positive("std_s", std_s) / base_mean * self.cv_scale)

    def _knobs(self, mean_s: float, inflation: float, cv_scale: float) -> float:
        """The mean before ``inflation`` (checked); sets both knobs and ``mean_s``."""
        base_mean = check_positive("mean_s", mean_s)
        self.inflation = check_positive("inflation", inflation)
        self.cv_scale = check_positive("cv_scale", cv_scale)
        self.mean_s = base_mean * self.inflation
        return base_mean

    def _fit(self, cv: float) -> None:
        raise NotImplementedError


class LognormalLatency(_MeanCvLatency):
    """Lognormal service time fitted to (mean, p95), or to (mean, std) when ``std_s`` is given.

    ``cv_scale`` sets ``sigma^2 = ln(1 + (cv_scale*cv)^2)`` and moves ``mu`` to keep the mean.
    """

    __slots__ = ("mu", "sigma")

    def __init__(
        self,
        mean_s: float = PAPER_MEAN_S,
        p95_s: float | None = PAPER_P95_S,
        *,
        std_s: float | None = None,
        inflation: float = 1.0,
        cv_scale: float = 1.0,
    ) -> None:
        base_mean = self._knobs(mean_s, inflation, cv_scale)
        if std_s is not None:
            cv = check_positive("std_s", std_s) / base_mean
        elif p95_s is not None:
            _, s0 = lognormal_params_from_mean_p95(base_mean, p95_s)
            cv = math.sqrt(math.expm1(s0 * s0))
        else:
            raise ValueError("lognormal latency needs p95_s or std_s")
        self._fit(cv * self.cv_scale)

    def _fit(self, cv: float) -> None:
        self.sigma = math.sqrt(math.log1p(cv * cv))
        self.mu = math.log(self.mean_s) - 0.5 * self.sigma * self.sigma
        self.std_s = self.mean_s * cv

    @property
    def p95_s(self) -> float:
        """95th percentile after both knobs."""
        return math.exp(self.mu + Z95 * self.sigma)

    def sample(self, stream: BlockStream, completion_tokens: int = 0) -> float:
        return math.exp(self.mu + self.sigma * stream.normal())


def _gamma_variate(stream: BlockStream, shape: float) -> float:
    """Standard gamma(shape) by Marsaglia-Tsang, from the stream's normal and uniform blocks.

    Pure Python so that draws stay per-stream and in call order (a shared numpy block would
    make one stream's values depend on another's).
    """
    boost = 1.0
    if shape < 1.0:
        # gamma(a) = gamma(a + 1) * U^(1/a)
        boost = (1.0 - stream.random()) ** (1.0 / shape)
        shape += 1.0
    d = shape - 1.0 / 3.0
    c = 1.0 / math.sqrt(9.0 * d)
    while True:
        x = stream.normal()
        v = 1.0 + c * x
        if v <= 0.0:
            continue
        v = v * v * v
        u = stream.random()
        xx = x * x
        if u < 1.0 - 0.0331 * xx * xx:
            return d * v * boost
        if u > 0.0 and math.log(u) < 0.5 * xx + d * (1.0 - v + math.log(v)):
            return d * v * boost


class GammaLatency(_MeanCvLatency):
    """Gamma service time with given mean and std (shape = 1/cv^2)."""

    __slots__ = ("shape", "scale")

    def _fit(self, cv: float) -> None:
        self.std_s = self.mean_s * cv
        self.shape = 1.0 / (cv * cv)
        self.scale = self.mean_s / self.shape

    def sample(self, stream: BlockStream, completion_tokens: int = 0) -> float:
        return self.scale * _gamma_variate(stream, self.shape)


def weibull_cv(k: float) -> float:
    g1 = math.lgamma(1.0 + 1.0 / k)
    g2 = math.lgamma(1.0 + 2.0 / k)
    return math.sqrt(max(math.expm1(g2 - 2.0 * g1), 0.0))


def bisection(goes_right: Callable[[float], bool], lo: float, hi: float, steps: int) -> float:
    """The middle of ``[lo, hi]`` after ``steps`` halvings, each keeping the upper half when
    ``goes_right(mid)`` (the root lies above ``mid``), else the lower half."""
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        if goes_right(mid):
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def solve_decreasing_log(f: Callable[[float], float], target: float, lo: float, hi: float,
                         steps: int, outside: str) -> float:
    """The ``x`` in ``(lo, hi)`` where the decreasing ``f(x)`` equals ``target``, by bisection
    on ``log x`` (shape parameters span decades); ``ValueError(outside)`` when ``target`` is
    not between ``f(hi)`` and ``f(lo)``."""
    a, b = math.log(lo), math.log(hi)
    if not f(math.exp(b)) < target < f(math.exp(a)):
        raise ValueError(outside)
    return math.exp(bisection(lambda t: f(math.exp(t)) > target, a, b, steps))


def weibull_shape_from_cv(cv: float) -> float:
    """Weibull shape ``k`` whose CV is ``cv`` (CV decreases in k)."""
    cv = check_positive("cv", cv)
    return solve_decreasing_log(weibull_cv, cv, 0.02, 500.0, 100,
                                f"Weibull CV {cv} is outside the supported range")


class WeibullLatency(_MeanCvLatency):
    """Weibull service time with given mean and std (shape solved from the CV)."""

    __slots__ = ("shape", "scale", "_inv_shape")

    def _fit(self, cv: float) -> None:
        self.shape = weibull_shape_from_cv(cv)
        self._inv_shape = 1.0 / self.shape
        self.scale = self.mean_s / math.exp(math.lgamma(1.0 + self._inv_shape))
        self.std_s = self.mean_s * weibull_cv(self.shape)

    def sample(self, stream: BlockStream, completion_tokens: int = 0) -> float:
        # Inverse transform: scale * E^(1/k) with E standard exponential.
        return self.scale * stream.exponential() ** self._inv_shape


#: The models set by mean and std, by ``dist`` name (``make_latency_model``).
MEAN_STD_MODELS: dict[str, type[_MeanCvLatency]] = {"gamma": GammaLatency, "weibull": WeibullLatency}


class ExponentialLatency:
    """Exponential service time (CV 1): the M/M/c validation model."""

    __slots__ = ("mean_s", "std_s", "inflation")

    def __init__(self, mean_s: float = PAPER_MEAN_S, *, inflation: float = 1.0) -> None:
        self.inflation = check_positive("inflation", inflation)
        self.mean_s = check_positive("mean_s", mean_s) * self.inflation
        self.std_s = self.mean_s

    def sample(self, stream: BlockStream, completion_tokens: int = 0) -> float:
        return self.mean_s * stream.exponential()


class EmpiricalLatency:
    """Replays measured latencies by uniform resampling (bootstrap of the trace).

    ``cv_scale`` is applied linearly around the mean, ``x' = m + k*(x - m)``, which scales the
    std by exactly ``k`` at constant mean as long as every value stays positive. Values that
    would fall below a floor of 1% of the mean are clipped to it and the whole set is then
    rescaled to the original mean, so the mean is kept exactly and the std comes out slightly
    below ``k`` times (``std_s`` reports the value actually obtained). ``inflation`` multiplies
    afterwards. The transformed set is built once; a sample is one index draw.
    """

    __slots__ = ("values", "_n", "mean_s", "std_s", "inflation", "cv_scale")

    def __init__(
        self, samples: Sequence[float], *, inflation: float = 1.0, cv_scale: float = 1.0
    ) -> None:
        values = [float(x) for x in samples]
        if not values:
            raise ValueError("empirical latency needs at least one sample")
        if not all(x > 0.0 and math.isfinite(x) for x in values):
            raise ValueError("empirical latency samples must be positive finite seconds")
        self.inflation = check_positive("inflation", inflation)
        self.cv_scale = check_positive("cv_scale", cv_scale)
        m = math.fsum(values) / len(values)
        if self.cv_scale != 1.0:
            k = self.cv_scale
            floor = 0.01 * m
            values = [max(m + k * (x - m), floor) for x in values]
            ratio = m / (math.fsum(values) / len(values))
            values = [x * ratio for x in values]
        values = [x * self.inflation for x in values]
        self.values = values
        self._n = len(values)
        self.mean_s = math.fsum(values) / self._n
        self.std_s = math.sqrt(math.fsum((x - self.mean_s) ** 2 for x in values) / self._n)

    def sample(self, stream: BlockStream, completion_tokens: int = 0) -> float:
        i = int(stream.random() * self._n)
        return self.values[i if i < self._n else self._n - 1]


class HeavyTailMixture:
    """With probability ``p`` a sample of ``base`` is multiplied by ``scale`` (a slow call).

    This raises the mean to ``base.mean_s * (1 - p + p*scale)``, which ``mean_s`` reports; to
    add a tail at constant mean, lower the base model's mean (or ``inflation``) by that factor.
    """

    __slots__ = ("base", "p", "scale", "mean_s", "std_s")

    def __init__(self, base: LatencyModel, p: float, scale: float) -> None:
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"heavy_tail p must be in [0, 1], got {p!r}")
        self.base = base
        self.p = float(p)
        self.scale = check_positive("heavy_tail scale", scale)
        factor = 1.0 - self.p + self.p * self.scale
        self.mean_s = base.mean_s * factor
        second = (base.std_s**2 + base.mean_s**2) * (1.0 - self.p + self.p * self.scale**2)
        self.std_s = math.sqrt(max(second - self.mean_s**2, 0.0))

    def sample(self, stream: BlockStream, completion_tokens: int = 0) -> float:
        x = self.base.sample(stream, completion_tokens)
        return x * self.scale if stream.random() < self.p else x


class TokenLinearLatency:
    """Service = time to first token (a model) + ``completion_tokens * tpot_s``.

    ``mean_s`` and ``std_s`` describe a call of ``mean_completion_tokens`` tokens (default 0,
    i.e. the TTFT alone); use ``mean_for(tokens)`` for another length.
    """

    __slots__ = ("ttft", "tpot_s", "mean_completion_tokens", "mean_s", "std_s")

    def __init__(
        self, ttft: LatencyModel, tpot_s: float, mean_completion_tokens: float = 0.0
    ) -> None:
        tpot_s = float(tpot_s)
        if not (tpot_s >= 0.0 and math.isfinite(tpot_s)):
            raise ValueError(f"tpot_s must be a non-negative number, got {tpot_s!r}")
        self.ttft = ttft
        self.tpot_s = tpot_s
        self.mean_completion_tokens = float(mean_completion_tokens)
        self.mean_s = self.mean_for(self.mean_completion_tokens)
        self.std_s = ttft.std_s

    def mean_for(self, completion_tokens: float) -> float:
        """Mean service time of a call that generates ``completion_tokens`` tokens."""
        return self.ttft.mean_s + completion_tokens * self.tpot_s

    def sample(self, stream: BlockStream, completion_tokens: int = 0) -> float:
        return self.ttft.sample(stream) + completion_tokens * self.tpot_s

    def sample_split(self, stream: BlockStream, completion_tokens: int = 0) -> tuple[float, float]:
        """``(time to first token, service time)`` of one call (the same draw as ``sample``)."""
        first = self.ttft.sample(stream)
        return first, first + completion_tokens * self.tpot_s
