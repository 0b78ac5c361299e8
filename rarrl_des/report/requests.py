"""``latency_summary.json``: the run's LLM calls per (policy, condition) in the names that
LLM-serving benchmarks use (vLLM's ``benchmark_serving``: ``mean_ttft_ms``,
``median_e2el_ms``, ``p99_e2el_ms``, ...), from ``requests.parquet``.

Per (policy, condition): ``total_requests``, ``completed`` (ok), ``failed``; mean, median, p90
and p99 in milliseconds of ``ttft`` (time to first token: null unless the latency model is
token-dependent), ``e2el`` (request to answer: queue wait + service + backoff) and ``queue``
(wait for a slot); with ``slo_e2el_ms`` also ``goodput``: the share of all calls that
succeeded within that end-to-end latency.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .._io import atomic_write_text
from ..errors import UserError

__all__ = ["LATENCY_METRICS", "latency_summary", "write_latency_summary", "parse_slo", "write_request_summary"]

#: ``name -> column`` of the summarized latencies (seconds in the column, ms in the summary).
LATENCY_METRICS = {"ttft": "ttft_s", "e2el": "latency_s", "queue": "wait_s"}
_STATS = (("mean", None), ("median", 0.5), ("p90", 0.9), ("p99", 0.99))


def _ms(values: np.ndarray, q: float | None) -> float | None:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return None
    return float(1000.0 * (v.mean() if q is None else np.quantile(v, q)))


def latency_summary(requests: pd.DataFrame, slo_e2el_ms: float | None = None) -> list[dict[str, Any]]:
    """One entry per (policy, condition), in order of first appearance (module docstring)."""
    out = []
    for (policy, condition), g in requests.groupby(["policy", "condition"], sort=False):
        ok = g["ok"].to_numpy(dtype=bool)
        entry: dict[str, Any] = {"policy": policy, "condition": condition,
                                 "total_requests": int(len(g)), "completed": int(ok.sum()),
                                 "failed": int((~ok).sum())}
        for name, col in LATENCY_METRICS.items():
            values = g[col].to_numpy(dtype=float)
            if name != "queue":
                values = values[ok]  # latencies of successful calls, as serving tools report
            for stat, q in _STATS:
                entry[f"{stat}_{name}_ms"] = _ms(values, q)
        if slo_e2el_ms is not None:
            good = ok & (g["latency_s"].to_numpy(dtype=float) * 1000.0 <= slo_e2el_ms)
            entry["slo_e2el_ms"] = float(slo_e2el_ms)
            entry["goodput"] = float(good.mean()) if len(g) else None
        out.append(entry)
    return out


def write_latency_summary(path: Path, requests: pd.DataFrame,
                          slo_e2el_ms: float | None = None) -> Path:
    """Write ``latency_summary(requests, slo_e2el_ms)`` as JSON (atomically)."""
    doc = latency_summary(requests, slo_e2el_ms)
    for entry in doc:
        for k, v in entry.items():
            if isinstance(v, float) and not math.isfinite(v):
                entry[k] = None
    return atomic_write_text(path, json.dumps(doc, indent=2) + "\n")


def write_request_summary(run_dir: Path, slo_e2el_ms: float | None = None) -> Path:
    """``run_dir/latency_summary.json`` from ``run_dir/requests.parquet``."""
    cols = ["policy", "condition", "ok", *LATENCY_METRICS.values()]
    requests = pd.read_parquet(Path(run_dir) / "requests.parquet", columns=cols)
    return write_latency_summary(Path(run_dir) / "latency_summary.json", requests, slo_e2el_ms)


def parse_slo(text: str | None) -> float | None:
    """``--slo e2el:MS`` -> MS (a positive finite number of milliseconds); None for None."""
    if text is None:
        return None
    name, _, value = text.partition(":")
    try:
        ms = float(value)
    except ValueError:
        ms = math.nan
    if name.strip() != "e2el" or not (math.isfinite(ms) and ms > 0):
        raise UserError(f"--slo {text!r}: expected e2el:MS, a positive number of milliseconds "
                        "(e.g. --slo e2el:2000)")
    return ms
