"""Fitting latency distributions, scoring them and choosing the block's model.

``fit_latency`` fits every family of ``families.FAMILIES`` by maximum likelihood and scores it:
KS statistic and p-value, log-likelihood, AIC and BIC, and the relative error of its p50, p90,
p95 and p99 against the data's. ``best`` is the lowest BIC. When the best family is still
rejected (KS p < ``KS_REJECT``, or one of those quantiles off by more than ``MAX_Q_ERROR``),
``recommended`` is the lowest-BIC family that is not rejected, or ``empirical`` (a replay of
the samples) when every family is, and ``warning`` says so in one line.
``quantile_table`` compares the data's quantiles with each fit's.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats

from ..errors import DataFileError
from .families import FAMILIES, fit_family

__all__ = ["CHECKED_QUANTILES", "FIT_DISTS", "KS_REJECT", "MAX_Q_ERROR", "MIN_FIT_SAMPLES",
           "QUANTILES", "CalibrationReport", "FitResult", "fit_latency", "quantile_table"]

#: Distributions fitted, in the order they are reported.
FIT_DISTS: tuple[str, ...] = FAMILIES
#: Quantile levels of the quantile table.
QUANTILES: tuple[float, ...] = (0.05, 0.25, 0.5, 0.75, 0.9, 0.95, 0.99)
#: The quantiles a fit must reproduce (LLM-serving tools report these).
CHECKED_QUANTILES: tuple[float, ...] = (0.5, 0.9, 0.95, 0.99)
#: A fit is rejected below this KS p-value ...
KS_REJECT = 0.01
#: ... or when one of ``CHECKED_QUANTILES`` is off by more than this relative error.
MAX_Q_ERROR = 0.10
#: Fewest samples ``fit_latency`` accepts: below this the shapes cannot be told apart.
MIN_FIT_SAMPLES = 20


@dataclass(frozen=True)
class FitResult:
    """One family fitted by maximum likelihood and its scores."""

    dist: str
    """A family of ``FIT_DISTS`` (``lognormal``, ``shifted_gamma``, ``mixture``, ...)."""
    params: dict[str, float]
    """Parameters by their usual names (``shift`` for the shifted families)."""
    n_params: int
    ks_stat: float
    """Kolmogorov-Smirnov distance between the data and the fitted CDF."""
    ks_pvalue: float
    """KS p-value; optimistic, since the parameters were fitted on the same data."""
    loglik: float
    aic: float
    """2k - 2 log-likelihood."""
    bic: float
    """k ln(n) - 2 log-likelihood."""
    mean: float
    std: float
    p50: float
    p95: float
    p99: float
    q_errors: tuple[float, ...]
    """Relative error (fit - data) / data of each of ``CHECKED_QUANTILES``."""
    shift: float = 0.0
    model: Any = field(default=None, repr=False, compare=False)

    def frozen(self) -> Any:
        """The fitted distribution (``cdf``, ``pdf``, ``logpdf``, ``ppf``, ``mean``, ``std``)."""
        return self.model

    @property
    def rejected(self) -> bool:
        """KS p below ``KS_REJECT`` or a checked quantile off by more than ``MAX_Q_ERROR``."""
        return self.ks_pvalue < KS_REJECT or self.max_q_error > MAX_Q_ERROR

    @property
    def max_q_error(self) -> float:
        return max(abs(e) for e in self.q_errors)

    @property
    def q_mape(self) -> float:
        """Mean absolute relative error over ``CHECKED_QUANTILES``."""
        return float(np.mean(np.abs(self.q_errors)))

    def params_text(self) -> str:
        return " ".join(f"{k}={v:.4g}" for k, v in self.params.items())


@dataclass(frozen=True)
class CalibrationReport:
    """Result of :func:`fit_latency`: a summary of the data and one fit per family."""

    n: int
    mean: float
    std: float
    fits: tuple[FitResult, ...]
    best: str
    """Name of the fit with the lowest BIC."""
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

    @property
    def recommended(self) -> str:
        """The block's default: ``best`` unless rejected, else the lowest-BIC fit that is not
        rejected, else ``empirical``."""
        if not self.best_fit.rejected:
            return self.best
        kept = [f for f in self.fits if not f.rejected]
        return min(kept, key=lambda f: f.bic).dist if kept else "empirical"

    @property
    def warning(self) -> str | None:
        """One line when the best fit is rejected (None when it is not)."""
        f = self.best_fit
        if not f.rejected:
            return None
        worst = int(np.argmax(np.abs(f.q_errors)))
        return (f"best fit {f.dist} is rejected (KS p = {f.ks_pvalue:.2g}, "
                f"p{round(100 * CHECKED_QUANTILES[worst])} off by {100 * f.q_errors[worst]:+.0f}%); "
                f"the block uses dist {self.recommended!r}")

    def data_quantiles(self) -> np.ndarray:
        return np.quantile(self.samples, CHECKED_QUANTILES)

    def fit_table(self) -> pd.DataFrame:
        """One row per fitted family (the content of ``calibration.csv``)."""
        rows = []
        for f in self.fits:
            row: dict[str, Any] = {
                "dist": f.dist, "params": f.params_text(), "n_params": f.n_params,
                "shift_s": f.shift, "ks_stat": f.ks_stat, "ks_pvalue": f.ks_pvalue,
                "loglik": f.loglik, "aic": f.aic, "bic": f.bic,
                "delta_bic": f.bic - self.best_fit.bic, "mean_s": f.mean, "std_s": f.std,
            }
            for q, e in zip(CHECKED_QUANTILES, f.q_errors, strict=True):
                row[f"p{round(100 * q)}_err"] = e
            row.update(q_mape=f.q_mape, rejected=f.rejected, best=f.dist == self.best,
                       recommended=f.dist == self.recommended)
            rows.append(row)
        return pd.DataFrame(rows)


def fit_latency(
    samples: Sequence[float] | np.ndarray,
    *,
    source: str | os.PathLike[str] | None = None,
    min_samples: int = MIN_FIT_SAMPLES,
) -> CalibrationReport:
    """Fit every family of ``FIT_DISTS`` to latency samples and score each (module docstring).

    The KS p-values are optimistic (biased towards accepting) because the parameters were
    estimated from the same data; use them to spot a bad fit, not as a calibrated test.
    ``source`` names the data in errors.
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
    if np.ptp(x) <= 1e-9 * x.max():
        raise DataFileError(
            f"{where}all {x.size} latency samples are equal ({x[0]:g} s); nothing to fit"
        )
    data_q = np.quantile(x, CHECKED_QUANTILES)
    fits = tuple(_score(name, x, data_q) for name in FIT_DISTS)
    best = min(fits, key=lambda f: f.bic).dist
    return CalibrationReport(n=int(x.size), mean=float(x.mean()), std=float(x.std(ddof=1)),
                             fits=fits, best=best, samples=x,
                             source=str(source) if source is not None else None)


def _score(name: str, x: np.ndarray, data_q: np.ndarray) -> FitResult:
    fitted = fit_family(name, x)
    d = fitted.dist
    ks = stats.kstest(x, d.cdf)
    loglik = float(np.sum(d.logpdf(x)))
    k = fitted.n_params
    q = np.asarray(d.ppf(np.asarray((0.5, 0.95, 0.99, *CHECKED_QUANTILES))), dtype=float)
    return FitResult(
        dist=name, params=fitted.params, n_params=k,
        ks_stat=float(ks.statistic), ks_pvalue=float(ks.pvalue), loglik=loglik,
        aic=2 * k - 2 * loglik, bic=k * math.log(x.size) - 2 * loglik,
        mean=float(d.mean()), std=float(d.std()), p50=float(q[0]), p95=float(q[1]),
        p99=float(q[2]), q_errors=tuple(float(v) for v in q[3:] / data_q - 1.0),
        shift=fitted.shift, model=d,
    )


def quantile_table(report: CalibrationReport) -> pd.DataFrame:
    """Quantiles of ``QUANTILES`` of the data (column ``data``) and of each fit (one column
    each), in s."""
    q = np.asarray(QUANTILES)
    table: dict[str, Any] = {"q": q, "data": np.quantile(report.samples, q)}
    for f in report.fits:
        table[f.dist] = np.asarray(f.frozen().ppf(q), dtype=float)
    return pd.DataFrame(table)
