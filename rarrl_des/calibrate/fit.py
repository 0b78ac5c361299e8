"""Fitting latency distributions: lognormal, gamma and Weibull (location 0), scored and compared.

``fit_latency`` fits each family by maximum likelihood and scores it (KS statistic and
p-value, log-likelihood, AIC); ``quantile_table`` compares the data's quantiles with each fit's.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats

from ..errors import DataFileError

__all__ = ["FIT_DISTS", "MIN_FIT_SAMPLES", "QUANTILES", "CalibrationReport", "FitResult",
           "fit_latency", "quantile_table"]

#: Distributions fitted, in the order they are reported.
FIT_DISTS: tuple[str, ...] = ("lognormal", "gamma", "weibull")
#: Quantile levels of the quantile table.
QUANTILES: tuple[float, ...] = (0.05, 0.25, 0.5, 0.75, 0.95, 0.99)
#: Fewest samples ``fit_latency`` accepts: below this the three shapes cannot be told apart.
MIN_FIT_SAMPLES = 20

_SCIPY_DISTS = {"lognormal": stats.lognorm, "gamma": stats.gamma, "weibull": stats.weibull_min}
_N_PARAMS = 2  # shape and scale; location is fixed at 0, so it is not a free parameter


@dataclass(frozen=True)
class FitResult:
    """One distribution fitted by maximum likelihood (location fixed at 0) and its scores."""

    dist: str
    """``lognormal``, ``gamma`` or ``weibull``."""
    shape: float
    """scipy shape: lognormal sigma, gamma a (k), Weibull c (k)."""
    scale: float
    """scipy scale: lognormal exp(mu), gamma theta, Weibull lambda (s)."""
    ks_stat: float
    """Kolmogorov-Smirnov distance between the data and the fitted CDF."""
    ks_pvalue: float
    """KS p-value; optimistic, since the parameters were fitted on the same data."""
    loglik: float
    aic: float
    """2k - 2 log-likelihood, k = 2."""
    mean: float
    std: float
    p50: float
    p95: float
    p99: float

    def frozen(self) -> Any:
        """The fitted ``scipy.stats`` frozen distribution."""
        return _SCIPY_DISTS[self.dist](self.shape, loc=0.0, scale=self.scale)

    @property
    def params(self) -> dict[str, float]:
        """Parameters under their usual names (lognormal mu/sigma, gamma k/theta, Weibull k/lambda)."""
        if self.dist == "lognormal":
            return {"mu": math.log(self.scale), "sigma": self.shape}
        if self.dist == "gamma":
            return {"k": self.shape, "theta": self.scale}
        return {"k": self.shape, "lambda": self.scale}

    def params_text(self) -> str:
        return " ".join(f"{k}={v:.4g}" for k, v in self.params.items())


@dataclass(frozen=True)
class CalibrationReport:
    """Result of :func:`fit_latency`: a summary of the data and one fit per distribution."""

    n: int
    mean: float
    std: float
    fits: tuple[FitResult, ...]
    best: str
    """Name of the fit with the lowest AIC."""
    samples: np.ndarray = field(repr=False, compare=False)
    source: str | None = None
    """File the samples came from, if any."""
    outputs: dict[str, Path] = field(default_factory=dict, compare=False)
    """Files written by ``run_calibrate`` (key -> path)."""

    def fit(self, dist: str) -> FitResult:
        for f in self.fits:
            if f.dist == dist:
                return f
        raise KeyError(dist)

    @property
    def best_fit(self) -> FitResult:
        return self.fit(self.best)

    def fit_table(self) -> pd.DataFrame:
        """One row per fitted distribution (the content of ``calibration.csv``)."""
        rows = []
        for f in self.fits:
            rows.append(
                {
                    "dist": f.dist,
                    "params": f.params_text(),
                    "shape": f.shape,
                    "scale": f.scale,
                    "ks_stat": f.ks_stat,
                    "ks_pvalue": f.ks_pvalue,
                    "loglik": f.loglik,
                    "aic": f.aic,
                    "delta_aic": f.aic - self.best_fit.aic,
                    "mean_s": f.mean,
                    "std_s": f.std,
                    "p50_s": f.p50,
                    "p95_s": f.p95,
                    "p99_s": f.p99,
                    "best": f.dist == self.best,
                }
            )
        return pd.DataFrame(rows)


def fit_latency(
    samples: Sequence[float] | np.ndarray,
    *,
    source: str | os.PathLike[str] | None = None,
    min_samples: int = MIN_FIT_SAMPLES,
) -> CalibrationReport:
    """Fit lognormal, gamma and Weibull (location 0) to latency samples and score each.

    Scores: KS statistic and p-value against the fitted distribution, log-likelihood and
    AIC = 2k - 2LL with k = 2; ``best`` is the lowest AIC. The KS p-values are optimistic
    (biased towards accepting) because the parameters were estimated from the same data;
    use them to spot a bad fit, not as a calibrated test. ``source`` names the data in errors.
    """
    where = f"{source}: " if source is not None else ""
    x = np.asarray(samples, dtype=float).ravel()
    if x.size < min_samples:
        raise DataFileError(
            f"{where}only {x.size} latency sample(s); a fit needs at least {min_samples}"
        )
    if not np.all(np.isfinite(x)):
        raise DataFileError(f"{where}latency samples contain NaN or infinite values")
    if np.any(x <= 0):
        raise DataFileError(f"{where}latency samples must be > 0 s (found {x.min():g})")
    if np.ptp(x) <= 1e-12 * x.max():
        raise DataFileError(
            f"{where}all {x.size} latency samples are equal ({x[0]:g} s); nothing to fit"
        )

    fits = tuple(_fit_one(name, x) for name in FIT_DISTS)
    best = min(fits, key=lambda f: f.aic).dist
    return CalibrationReport(
        n=int(x.size),
        mean=float(x.mean()),
        std=float(x.std(ddof=1)),
        fits=fits,
        best=best,
        samples=x,
        source=str(source) if source is not None else None,
    )


def _fit_one(name: str, x: np.ndarray) -> FitResult:
    family = _SCIPY_DISTS[name]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        shape, _, scale = family.fit(x, floc=0)
    d = family(shape, loc=0.0, scale=scale)
    ks = stats.kstest(x, d.cdf)
    loglik = float(np.sum(d.logpdf(x)))
    return FitResult(
        dist=name,
        shape=float(shape),
        scale=float(scale),
        ks_stat=float(ks.statistic),
        ks_pvalue=float(ks.pvalue),
        loglik=loglik,
        aic=2 * _N_PARAMS - 2 * loglik,
        mean=float(d.mean()),
        std=float(d.std()),
        p50=float(d.ppf(0.5)),
        p95=float(d.ppf(0.95)),
        p99=float(d.ppf(0.99)),
    )


def quantile_table(report: CalibrationReport) -> pd.DataFrame:
    """Quantiles 0.05 ... 0.99 of the data (column ``data``) and of each fit (one column each), in s."""
    q = np.asarray(QUANTILES)
    table: dict[str, Any] = {"q": q, "data": np.quantile(report.samples, q)}
    for f in report.fits:
        table[f.dist] = f.frozen().ppf(q)
    return pd.DataFrame(table)
