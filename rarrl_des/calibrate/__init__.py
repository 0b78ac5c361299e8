"""Calibrate the LLM latency model from a trace of measured call latencies.

``rarrl-des calibrate LATENCIES.csv`` fits lognormal, gamma and Weibull distributions (location
fixed at 0) to the samples, compares them (KS statistic and p-value, log-likelihood, AIC),
prints a quantile table against the data, draws a fit plot and writes an ``llm.latency`` block
ready to paste into a scenario. Reading traces is ``rarrl_des.traces`` (also the loader behind
``dist: empirical`` traces in scenarios); ``load_latency_samples`` is re-exported here.

Modules, bottom first: ``fit`` (the families, fit results, the quantile table), ``block``
(the ``llm.latency`` YAML block), ``plot`` (the fit figure), ``command`` (``run_calibrate``
and the console summary).
"""

from ..traces import load_latency_samples
from .block import BLOCK_DISTS, latency_block
from .command import run_calibrate
from .fit import (
    FIT_DISTS,
    MIN_FIT_SAMPLES,
    QUANTILES,
    CalibrationReport,
    FitResult,
    fit_latency,
    quantile_table,
)
from .plot import plot_fit

__all__ = [
    "BLOCK_DISTS", "FIT_DISTS", "MIN_FIT_SAMPLES", "QUANTILES", "CalibrationReport", "FitResult",
    "fit_latency", "latency_block", "load_latency_samples", "plot_fit", "quantile_table",
    "run_calibrate",
]
