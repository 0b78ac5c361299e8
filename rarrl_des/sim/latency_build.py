"""A latency model from a scenario's fields (``make_latency_model``): defaults, the spread
from a 95th percentile, a floor (shift), a mixture, and the optional heavy tail and
token-linear form.

The (mean, p95) -> spread conversions of the gamma and Weibull models (root finding on
their CDFs) live here too; they run once per world config, never per call.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from .latency import (
    DISTRIBUTIONS,
    MEAN_STD_MODELS,
    PAPER_MEAN_S,
    PAPER_P95_S,
    PAPER_STD_S,
    PARAMETRIC,
    EmpiricalLatency,
    ExponentialLatency,
    HeavyTailMixture,
    LatencyModel,
    LognormalLatency,
    TokenLinearLatency,
    bisection,
    check_positive,
    solve_decreasing_log,
    weibull_cv,
)
from .latency_compose import MixtureLatency, ShiftedLatency, TokenDependentLatency


def make_latency_model(
    dist: str,
    *,
    mean_s: float | None = None,
    p95_s: float | None = None,
    std_s: float | None = None,
    samples: Sequence[float] | None = None,
    inflation: float = 1.0,
    cv_scale: float = 1.0,
    heavy_tail: dict | None = None,
    token_linear: dict | None = None,
    shift_s: float = 0.0,
    components: Sequence[dict] | None = None,
) -> LatencyModel:
    """Build a latency model from scenario fields.

    ``mean_s`` defaults to 0.82 s (``PAPER_MEAN_S``) for the parametric models. The spread
    comes from ``p95_s`` or ``std_s`` (at most one); with neither, the paper's spread is used
    (lognormal: p95/mean = 1.34/0.82; gamma, weibull: CV = 0.27/0.82). ``empirical`` replays
    ``samples``; a given ``mean_s`` rescales them to that mean. ``exponential`` (CV 1) admits
    no spread fields. ``shift_s`` (a latency floor, below ``mean_s``) makes the model
    ``shift_s + X`` (``ShiftedLatency``) with ``mean_s``, ``p95_s`` and ``std_s`` still those
    of the whole. ``mixture`` draws from ``components``, each a dict of ``weight`` and a
    parametric model's fields (``dist``, ``mean_s``, ``p95_s``/``std_s``, ``shift_s``).
    ``heavy_tail = {"p": .., "scale": ..}`` wraps the model in a ``HeavyTailMixture``;
    ``token_linear = {"tpot_s": .., "mean_completion_tokens": ..}`` makes the model the
    time-to-first-token of a ``TokenLinearLatency`` whose per-token time is also inflated,
    and ``token_linear = {"itl": {parametric fields}, ...}`` of a ``TokenDependentLatency``
    whose time per token is drawn per call (inflated too).
    """
    if dist not in DISTRIBUTIONS:
        raise ValueError(f"unknown latency dist {dist!r}; expected one of {list(DISTRIBUTIONS)}")
    if p95_s is not None and std_s is not None:
        raise ValueError("give p95_s or std_s for the latency spread, not both")
    if dist != "empirical" and samples is not None:
        raise ValueError(f"samples are only used by dist 'empirical', not {dist!r}")
    if (dist == "mixture") != (components is not None):
        raise ValueError("dist 'mixture' needs components, and only it takes them")
    model: LatencyModel
    if dist == "mixture":
        if mean_s is not None or p95_s is not None or std_s is not None or shift_s:
            raise ValueError("dist 'mixture' takes its mean and spread from its components")
        model = MixtureLatency([(c.get("weight", 1.0), _component(c, inflation, cv_scale))
                                for c in components])  # type: ignore[union-attr]
    elif dist == "empirical":
        if shift_s:
            raise ValueError("dist 'empirical' replays its samples: no shift_s")
        model = _empirical(samples, None if mean_s is None else check_positive("mean_s", mean_s),
                           p95_s, std_s, inflation, cv_scale)
    else:
        model = _shaped(dist, mean_s, p95_s, std_s, shift_s, inflation, cv_scale)
    if heavy_tail is not None:
        unknown = set(heavy_tail) - {"p", "scale"}
        if unknown or not {"p", "scale"} <= set(heavy_tail):
            raise ValueError(f"heavy_tail needs exactly keys 'p' and 'scale', got {heavy_tail}")
        model = HeavyTailMixture(model, heavy_tail["p"], heavy_tail["scale"])
    if token_linear is not None:
        model = _token_linear(model, token_linear, inflation)
    return model


def _token_linear(ttft: LatencyModel, spec: dict, inflation: float) -> LatencyModel:
    """``ttft`` plus a fixed (``tpot_s``) or drawn (``itl``) time per completion token."""
    unknown = set(spec) - {"tpot_s", "itl", "mean_completion_tokens"}
    if unknown or ("tpot_s" in spec) == ("itl" in spec):
        raise ValueError(f"token_linear needs key 'tpot_s' or 'itl' (and optionally "
                         f"'mean_completion_tokens'), got {spec}")
    n = float(spec.get("mean_completion_tokens", 0.0))
    if "itl" in spec:
        return TokenDependentLatency(ttft, _component(spec["itl"], inflation, 1.0), n)
    return TokenLinearLatency(ttft, float(spec["tpot_s"]) * check_positive("inflation", inflation), n)


_COMPONENT_KEYS = {"weight", "dist", "mean_s", "p95_s", "std_s", "shift_s"}


def _component(spec: dict, inflation: float, cv_scale: float) -> LatencyModel:
    """A mixture component or a time per token: a parametric model (``dist`` and its fields)."""
    unknown = set(spec) - _COMPONENT_KEYS
    if unknown or spec.get("dist") not in PARAMETRIC:
        raise ValueError(f"a latency component needs 'dist' ({', '.join(PARAMETRIC)}) and "
                         f"takes only {sorted(_COMPONENT_KEYS)}, got {spec}")
    return _shaped(spec["dist"], spec.get("mean_s"), spec.get("p95_s"), spec.get("std_s"),
                   spec.get("shift_s") or 0.0, inflation, cv_scale)


def _shaped(dist: str, mean_s: float | None, p95_s: float | None, std_s: float | None,
            shift_s: float, inflation: float, cv_scale: float) -> LatencyModel:
    """A parametric model with its mean, spread and floor ``shift_s`` (all of the whole)."""
    if p95_s is not None and std_s is not None:
        raise ValueError("give p95_s or std_s for the latency spread, not both")
    mean = PAPER_MEAN_S if mean_s is None else check_positive("mean_s", mean_s)
    if not shift_s:
        return _parametric(dist, mean, p95_s, std_s, inflation, cv_scale)
    shift_s = float(shift_s)
    if not 0.0 < shift_s < mean:
        raise ValueError(f"shift_s ({shift_s}) must be below the mean ({mean})")
    if std_s is None and p95_s is None:
        raise ValueError("a shifted latency needs its spread: p95_s or std_s")
    base = _parametric(dist, mean - shift_s, None if p95_s is None else p95_s - shift_s, std_s,
                       inflation, cv_scale)
    return ShiftedLatency(base, shift_s * check_positive("inflation", inflation))


def _parametric(dist: str, mean: float, p95_s: float | None, std_s: float | None,
                inflation: float, cv_scale: float) -> LatencyModel:
    """A lognormal, gamma, Weibull or exponential model of this mean and spread."""
    if dist == "lognormal":
        if std_s is None and p95_s is None:
            p95_s = mean * PAPER_P95_S / PAPER_MEAN_S
        return LognormalLatency(mean, p95_s, std_s=std_s, inflation=inflation, cv_scale=cv_scale)
    if dist in MEAN_STD_MODELS:
        if std_s is None and p95_s is None:
            std_s = mean * PAPER_STD_S / PAPER_MEAN_S
        elif std_s is None:
            std_s = mean * _CV_FROM_P95[dist](mean, check_positive("p95_s", p95_s))
        return MEAN_STD_MODELS[dist](mean, std_s, inflation=inflation, cv_scale=cv_scale)
    if std_s is not None or p95_s is not None or cv_scale != 1.0:
        raise ValueError("exponential latency has CV 1: no p95_s, std_s or cv_scale")
    return ExponentialLatency(mean, inflation=inflation)


def _empirical(samples: Sequence[float] | None, mean: float | None, p95_s: float | None,
               std_s: float | None, inflation: float, cv_scale: float) -> LatencyModel:
    """Replayed samples, rescaled to ``mean`` when one is given."""
    if samples is None or len(samples) == 0:
        raise ValueError("dist 'empirical' needs a non-empty list of samples (seconds)")
    if std_s is not None or p95_s is not None:
        raise ValueError("dist 'empirical' takes its spread from the samples (use cv_scale)")
    values = [float(x) for x in samples]
    if mean is not None:
        if not all(x > 0.0 and math.isfinite(x) for x in values):
            raise ValueError("empirical latency samples must be positive finite seconds")
        r = mean / (math.fsum(values) / len(values))
        values = [x * r for x in values]
    return EmpiricalLatency(values, inflation=inflation, cv_scale=cv_scale)


def gamma_lower_regularized(a: float, x: float) -> float:
    """P(a, x), the gamma CDF (series or continued fraction; construction time only)."""
    if x <= 0.0:
        return 0.0
    lg = math.lgamma(a)
    if x < a + 1.0:
        term = 1.0 / a
        total = term
        n = a
        for _ in range(10_000):
            n += 1.0
            term *= x / n
            total += term
            if abs(term) < abs(total) * 1e-15:
                break
        return total * math.exp(-x + a * math.log(x) - lg)
    # Lentz continued fraction for Q(a, x).
    tiny = 1e-300
    b = x + 1.0 - a
    c = 1.0 / tiny
    d = 1.0 / b
    h = d
    for i in range(1, 10_000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-15:
            break
    return 1.0 - math.exp(-x + a * math.log(x) - lg) * h


def gamma_cv_from_mean_p95(mean: float, p95: float) -> float:
    """CV of the gamma with this mean and p95 (bisection on the shape)."""
    ratio = p95 / mean
    if ratio <= 1.0:
        raise ValueError(f"p95 ({p95}) must exceed the mean ({mean})")

    def p95_ratio(shape: float) -> float:  # p95 / mean for a gamma of this shape
        hi = 1.0
        while gamma_lower_regularized(shape, hi * shape) < 0.95:
            hi *= 2.0
        return bisection(lambda m: gamma_lower_regularized(shape, m * shape) < 0.95, 0.0, hi, 100)

    # p95/mean decreases in the shape on [0.1, 1e4] (CV 3.2 to 0.01).
    shape = solve_decreasing_log(
        p95_ratio, ratio, 0.1, 1e4, 80,
        f"no gamma with shape in [0.1, 1e4] has mean {mean} and p95 {p95} "
        f"(p95/mean must be in about (1.017, 5.8))")
    return 1.0 / math.sqrt(shape)


def weibull_cv_from_mean_p95(mean: float, p95: float) -> float:
    """CV of the Weibull with this mean and p95: ``p95/mean = ln(20)^(1/k) / G(1 + 1/k)``."""
    ratio = p95 / mean
    if ratio <= 1.0:
        raise ValueError(f"p95 ({p95}) must exceed the mean ({mean})")
    ln20 = math.log(20.0)

    def r(k: float) -> float:
        return math.exp(math.log(ln20) / k - math.lgamma(1.0 + 1.0 / k))

    # p95/mean decreases in k on [0.5, 500] (from 4.49 to 1.003).
    k = solve_decreasing_log(
        r, ratio, 0.5, 500.0, 100,
        f"no Weibull with shape in [0.5, 500] has mean {mean} and p95 {p95} "
        f"(p95/mean must be in about (1.004, 4.48))")
    return weibull_cv(k)


#: The CV of a mean-and-std model (``MEAN_STD_MODELS``) with a given mean and p95.
_CV_FROM_P95 = {"gamma": gamma_cv_from_mean_p95, "weibull": weibull_cv_from_mean_p95}
