"""The distribution families ``rarrl-des calibrate`` fits, each by maximum likelihood.

- ``lognormal``, ``gamma``, ``weibull``: location fixed at 0 (two parameters);
- ``shifted_*``: the same with a fitted location (a latency floor, three parameters), found by
  maximising the profile likelihood over the shift in ``[0, floor_cap]``;
- ``mixture``: two lognormal components (a body and a tail, five parameters) fitted by EM.

``fit_family(name, x)`` returns a :class:`Fitted`: the fitted distribution (anything with
``cdf``, ``logpdf``, ``ppf``, ``mean``, ``std``: a scipy frozen distribution or a
:class:`LognormalMixture`), its parameters by their usual names and the number of free ones.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import optimize, stats

__all__ = ["BASE_FAMILIES", "FAMILIES", "Fitted", "LognormalMixture", "fit_family",
           "fit_lognormal_mixture"]

#: The families with location 0, as scipy knows them.
_SCIPY = {"lognormal": stats.lognorm, "gamma": stats.gamma, "weibull": stats.weibull_min}
BASE_FAMILIES: tuple[str, ...] = tuple(_SCIPY)
#: Every family fitted, in the order they are reported.
FAMILIES: tuple[str, ...] = (*BASE_FAMILIES, *(f"shifted_{b}" for b in BASE_FAMILIES), "mixture")
#: A shift stays below ``min(x) - _FLOOR_GAP * (median - min)``: at ``min(x)`` itself the
#: likelihood of a shape below 1 is unbounded (the density is infinite at the location).
_FLOOR_GAP = 0.02
#: EM stops when the log-likelihood gains less than this (nats) in one iteration.
_EM_TOL = 1e-6
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
_EM_MAX_ITER = 500
#: Smallest component sigma (log scale): keeps a component from collapsing onto one point.
_MIN_SIGMA = 2e-3


@dataclass(frozen=True)
class Fitted:
    """One fitted family: the distribution, its parameters and how many were free."""

    family: str
    dist: Any
    params: dict[str, float]
    n_params: int
    shift: float = 0.0


class LognormalMixture:
    """``w`` lognormal(mu1, sigma1) + ``(1 - w)`` lognormal(mu2, sigma2); component 1 has
    the smaller median (the body), component 2 the larger (the tail)."""

    def __init__(self, w: float, mu: tuple[float, float], sigma: tuple[float, float]) -> None:
        order = (0, 1) if mu[0] <= mu[1] else (1, 0)
        ws = (w, 1.0 - w)
        self.weights = np.array([ws[i] for i in order])
        self.mu = np.array([mu[i] for i in order])
        self.sigma = np.array([sigma[i] for i in order])
        self._parts = [stats.lognorm(s, scale=math.exp(m)) for m, s in zip(self.mu, self.sigma, strict=True)]

    def pdf(self, x: Any) -> np.ndarray:
        return sum(w * d.pdf(x) for w, d in zip(self.weights, self._parts, strict=True))

    def logpdf(self, x: Any) -> np.ndarray:
        logs = [math.log(w) + d.logpdf(x) for w, d in zip(self.weights, self._parts, strict=True)]
        return np.logaddexp(*logs)

    def cdf(self, x: Any) -> np.ndarray:
        return sum(w * d.cdf(x) for w, d in zip(self.weights, self._parts, strict=True))

    def ppf(self, q: Any) -> np.ndarray:
        """Quantiles by root finding on the CDF, between the components' own quantiles."""
        qs = np.atleast_1d(np.asarray(q, dtype=float))
        out = np.empty_like(qs)
        for i, p in enumerate(qs):
            lo = min(d.ppf(p) for d in self._parts)
            hi = max(d.ppf(p) for d in self._parts)
            out[i] = lo if hi - lo <= 1e-15 * hi else optimize.brentq(
                lambda t, p=p: float(self.cdf(t)) - p, lo, hi, xtol=1e-12 * hi)
        return out if np.ndim(q) else out[0]

    def mean(self) -> float:
        return float(np.sum(self.weights * np.exp(self.mu + self.sigma**2 / 2)))

    def component_moments(self) -> list[tuple[float, float, float]]:
        """``(weight, mean, std)`` of each component, body first."""
        return [(float(w), float(d.mean()), float(d.std()))
                for w, d in zip(self.weights, self._parts, strict=True)]

    def std(self) -> float:
        second = sum(w * (s * s + m * m) for w, m, s in self.component_moments())
        return math.sqrt(max(second - self.mean() ** 2, 0.0))


def fit_family(name: str, x: np.ndarray) -> Fitted:
    """Fit family ``name`` (one of ``FAMILIES``) to the positive samples ``x``."""
    if name == "mixture":
        mix = fit_lognormal_mixture(x)
        (w1, _, _), _ = mix.component_moments()
        return Fitted(name, mix, {"w": w1, "mu1": float(mix.mu[0]), "sigma1": float(mix.sigma[0]),
                                  "mu2": float(mix.mu[1]), "sigma2": float(mix.sigma[1])}, 5)
    if name in _SCIPY:
        shape, scale = _fit_loc(name, x, 0.0)
        return Fitted(name, _SCIPY[name](shape, loc=0.0, scale=scale), _named(name, shape, scale), 2)
    base = name.removeprefix("shifted_")
    if base not in _SCIPY:
        raise ValueError(f"unknown family {name!r}; expected one of {list(FAMILIES)}")
    cap = max(float(x.min() - _FLOOR_GAP * (np.median(x) - x.min())), 0.0)

    def neg_loglik(loc: float) -> float:
        shape, scale = _fit_loc(base, x, loc)
        ll = float(np.sum(_SCIPY[base].logpdf(x, shape, loc=loc, scale=scale)))
        return -ll if math.isfinite(ll) else math.inf

    res = optimize.minimize_scalar(neg_loglik, bounds=(0.0, cap), method="bounded",
                                   options={"xatol": 1e-6 * max(cap, 1e-9)})
    loc = float(res.x) if neg_loglik(float(res.x)) <= neg_loglik(0.0) else 0.0
    shape, scale = _fit_loc(base, x, loc)
    params = {"shift": loc, **_named(base, shape, scale)}
    return Fitted(name, _SCIPY[base](shape, loc=loc, scale=scale), params, 3, shift=loc)


def _fit_loc(base: str, x: np.ndarray, loc: float) -> tuple[float, float]:
    """Maximum-likelihood ``(shape, scale)`` of ``base`` with its location fixed at ``loc``."""
    y = x - loc
    if base == "lognormal":  # closed form: mean and std of log(y)
        logy = np.log(y)
        return float(max(logy.std(), _MIN_SIGMA)), float(math.exp(logy.mean()))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        shape, _, scale = _SCIPY[base].fit(y, floc=0)
    return float(shape), float(scale)


def _named(base: str, shape: float, scale: float) -> dict[str, float]:
    """Parameters under their usual names (lognormal mu/sigma, gamma k/theta, Weibull k/lambda)."""
    if base == "lognormal":
        return {"mu": math.log(scale), "sigma": shape}
    if base == "gamma":
        return {"k": shape, "theta": scale}
    return {"k": shape, "lambda": scale}


def fit_lognormal_mixture(x: np.ndarray) -> LognormalMixture:
    """Two-component lognormal mixture by EM on ``log x``, started from three splits of the
    sorted data (the top 50%, 20% and 5% as the tail); the start with the highest
    log-likelihood wins."""
    z = np.log(np.asarray(x, dtype=float))
    best: tuple[float, LognormalMixture] | None = None
    for tail in (0.5, 0.2, 0.05):
        cut = np.quantile(z, 1.0 - tail)
        hi = z >= cut
        if hi.all() or not hi.any():
            continue
        start = (1.0 - hi.mean(), (z[~hi].mean(), z[hi].mean()),
                 (max(z[~hi].std(), _MIN_SIGMA), max(z[hi].std(), _MIN_SIGMA)))
        ll, mix = _em(z, *start)
        if best is None or ll > best[0]:
            best = (ll, mix)
    if best is None:
        raise ValueError("a mixture needs samples that are not all equal")
    return best[1]


def _em(z: np.ndarray, w: float, mu: tuple[float, float],
        sigma: tuple[float, float]) -> tuple[float, LognormalMixture]:
    """EM for a two-component normal mixture of ``z = log x``; returns the log-likelihood of
    ``x`` (the Jacobian ``-sum z`` included) and the lognormal mixture."""
    m, s = np.array(mu, dtype=float), np.array(sigma, dtype=float)
    ws = np.array([w, 1.0 - w])
    prev = -math.inf
    for _ in range(_EM_MAX_ITER):
        logp = (np.log(ws / s)[:, None] - _HALF_LOG_2PI
                - 0.5 * ((z[None, :] - m[:, None]) / s[:, None]) ** 2)
        total = np.logaddexp(logp[0], logp[1])
        ll = float(total.sum())
        resp = np.exp(logp - total[None, :])
        nk = resp.sum(axis=1)
        if np.any(nk < 1e-9 * z.size):
            break  # one component is empty: keep the last state with both
        ws = nk / z.size
        m = (resp @ z) / nk
        s = np.sqrt(np.maximum((resp * (z[None, :] - m[:, None]) ** 2).sum(axis=1) / nk,
                               _MIN_SIGMA**2))
        if ll - prev < _EM_TOL:
            break
        prev = ll
    mix = LognormalMixture(float(ws[0]), (float(m[0]), float(m[1])), (float(s[0]), float(s[1])))
    return float(np.sum(mix.logpdf(np.exp(z)))), mix
