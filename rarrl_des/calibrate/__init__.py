"""Calibrate the LLM latency model from a trace of measured call latencies.

``rarrl-des calibrate LATENCIES.csv`` (or an llmperf ``.json``) fits lognormal, gamma and
Weibull distributions, each with location 0 and with a fitted shift, and a two-component
lognormal mixture to the samples, compares them (KS, AIC, BIC, the p50/p90/p95/p99 errors),
warns when the best one is rejected (the block then replays the trace), draws a fit plot and
writes an ``llm.latency`` block (and, from an llmperf file's failures, an ``llm.faults``
block) ready to paste into a scenario. Reading traces is ``rarrl_des.traces`` (also the loader behind
``dist: empirical`` traces in scenarios); ``load_latency_samples`` is re-exported here.

Modules, bottom first: ``families`` (the fitted distributions), ``fit`` (fit results, the
choice, the quantile table), ``block``
(the ``llm.latency`` YAML block), ``plot`` (the fit figure), ``command`` (``run_calibrate``
and the console summary).
"""

from ..traces import load_latency_samples
from .block import BLOCK_DISTS, faults_block, latency_block, model_fields, token_dependent_block
from .command import run_calibrate
from .families import LognormalMixture, fit_lognormal_mixture
from .fit import (
    CHECKED_QUANTILES,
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
    "BLOCK_DISTS", "CHECKED_QUANTILES", "FIT_DISTS", "LognormalMixture", "faults_block",
    "fit_lognormal_mixture", "model_fields", "token_dependent_block", "MIN_FIT_SAMPLES", "QUANTILES", "CalibrationReport", "FitResult",
    "fit_latency", "latency_block", "load_latency_samples", "plot_fit", "quantile_table",
    "run_calibrate",
]
