"""The calibration figure: the data against each fitted distribution (density and CDF)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .._io import atomic_write
from .fit import CalibrationReport

__all__ = ["plot_fit"]

_COLORS = {"lognormal": "tab:blue", "gamma": "tab:orange", "weibull": "tab:green",
           "shifted_lognormal": "tab:cyan", "shifted_gamma": "tab:brown",
           "shifted_weibull": "tab:olive", "mixture": "tab:red"}


def plot_fit(
    report: CalibrationReport,
    samples: Sequence[float] | np.ndarray | None,
    path: str | os.PathLike[str],
) -> Path:
    """Write a two-panel PNG: histogram (density) with each fitted pdf, and the empirical CDF
    with each fitted CDF. ``samples`` defaults to the report's samples. Written atomically."""
    x = np.sort(np.asarray(report.samples if samples is None else samples, dtype=float).ravel())
    out = Path(path)
    grid = np.linspace(0.0, float(x[-1]) * 1.08, 600)

    fig = Figure(figsize=(10, 4.2), dpi=110)
    FigureCanvasAgg(fig)
    ax_pdf, ax_cdf = fig.subplots(1, 2)
    _draw_data(ax_pdf, ax_cdf, x)
    for f in report.fits:
        d = f.frozen()
        best = f.dist == report.best
        label = f"{f.dist} (BIC {f.bic:.1f}{', best' if best else ''})"
        style = {
            "color": _COLORS.get(f.dist),
            "lw": 2.4 if best else 1.3,
            "ls": "-" if best else "--",
        }
        ax_pdf.plot(grid, d.pdf(grid), label=label, **style)
        ax_cdf.plot(grid, d.cdf(grid), label=label, **style)
    _label_axes(ax_pdf, ax_cdf, grid[-1])
    name = f" - {Path(report.source).name}" if report.source else ""
    bf = report.best_fit
    fig.suptitle(
        f"Latency calibration{name}: best fit {report.best} ({bf.params_text()}), "
        f"mean {bf.mean:.3g} s, p95 {bf.p95:.3g} s"
    )
    fig.tight_layout()
    atomic_write(out, lambda fh: fig.savefig(fh, format="png"), binary=True)
    return out


def _draw_data(ax_pdf: Any, ax_cdf: Any, x: np.ndarray) -> None:
    """The sorted samples ``x``: a density histogram and the empirical CDF."""
    bins = int(np.clip(np.sqrt(x.size) * 1.5, 10, 60))
    ax_pdf.hist(
        x, bins=bins, density=True, color="0.8", edgecolor="0.55", label=f"data (n={x.size})"
    )
    ecdf = np.arange(1, x.size + 1) / x.size
    ax_cdf.step(
        np.concatenate([[0.0], x]),
        np.concatenate([[0.0], ecdf]),
        where="post",
        color="black",
        lw=1.1,
        zorder=5,
        label="data (empirical CDF)",
    )


def _label_axes(ax_pdf: Any, ax_cdf: Any, x_max: float) -> None:
    ax_pdf.set_xlabel("latency (s)")
    ax_pdf.set_ylabel("density (1/s)")
    ax_pdf.set_title("Histogram and fitted densities")
    ax_cdf.set_xlabel("latency (s)")
    ax_cdf.set_ylabel("cumulative probability")
    ax_cdf.set_title("Empirical and fitted CDFs")
    ax_cdf.set_ylim(0, 1.02)
    for ax in (ax_pdf, ax_cdf):
        ax.set_xlim(0, x_max)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
