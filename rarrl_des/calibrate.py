"""Calibrate the LLM latency model from a trace of measured call latencies.

``rarrl-des calibrate LATENCIES.csv`` fits lognormal, gamma and Weibull distributions (location
fixed at 0) to the samples, compares them (KS statistic and p-value, log-likelihood, AIC),
prints a quantile table against the data, draws a fit plot and writes an ``llm.latency`` block
ready to paste into a scenario. ``load_latency_samples`` is also the loader behind
``dist: empirical`` traces in scenarios.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
from scipy import stats

from rarrl_des._io import atomic_write
from rarrl_des.errors import DataFileError, UserError
from rarrl_des.traces import is_number as _is_number
from rarrl_des.traces import load_latency_samples

if TYPE_CHECKING:
    from rich.console import Console

__all__ = [
    "FIT_DISTS",
    "QUANTILES",
    "CalibrationReport",
    "FitResult",
    "fit_latency",
    "latency_block",
    "load_latency_samples",
    "plot_fit",
    "quantile_table",
    "run_calibrate",
]

#: Distributions fitted, in the order they are reported.
FIT_DISTS: tuple[str, ...] = ("lognormal", "gamma", "weibull")
#: Every ``dist`` a latency block may name.
BLOCK_DISTS: tuple[str, ...] = (*FIT_DISTS, "empirical")
#: Quantile levels of the quantile table.
QUANTILES: tuple[float, ...] = (0.05, 0.25, 0.5, 0.75, 0.95, 0.99)
#: Fewest samples ``fit_latency`` accepts: below this the three shapes cannot be told apart.
MIN_FIT_SAMPLES = 20

_SCIPY_DISTS = {"lognormal": stats.lognorm, "gamma": stats.gamma, "weibull": stats.weibull_min}
_N_PARAMS = 2  # shape and scale; location is fixed at 0, so it is not a free parameter


# --------------------------------------------------------------------------------------------
# Fitting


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
    """Files written by :func:`run_calibrate` (key -> path)."""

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


# --------------------------------------------------------------------------------------------
# Scenario block


def latency_block(
    report: CalibrationReport,
    dist: str | None = None,
    *,
    path: str | os.PathLike[str] | None = None,
    column: str | None = None,
    indent: int = 0,
) -> str:
    """YAML ``latency:`` block for a scenario's ``llm:`` section.

    ``dist`` defaults to the best fit. Lognormal gives ``mean_s`` and ``p95_s`` of the fit,
    gamma and Weibull ``mean_s`` and ``std_s``; ``empirical`` replays the samples from ``path``
    (default: the report's source file; it is read relative to the scenario file) and
    ``column``. ``inflation`` and ``cv_scale`` are written at their neutral value 1.0.
    ``indent`` shifts the whole block right, e.g. 2 to paste it straight under ``llm:``.
    """
    dist = report.best if dist is None else dist
    if dist not in BLOCK_DISTS:
        raise UserError(f"unknown latency dist {dist!r}; choose one of {', '.join(BLOCK_DISTS)}")
    src = report.source or "samples"
    if dist == "empirical":
        trace = path if path is not None else report.source
        if trace is None:
            raise UserError("an empirical latency block needs the path of the trace file")
        head = f"# empirical replay of {report.n} samples (mean {report.mean:.4g} s); path is relative to the scenario file"
        body = {"dist": "empirical", "path": Path(trace).as_posix()}
        if column is not None:
            body["column"] = column
    else:
        f = report.fit(dist)
        head = (
            f"# {dist} fitted to {report.n} samples from {src} ({f.params_text()}; "
            f"KS {f.ks_stat:.3f}, AIC {f.aic:.1f}{', best' if dist == report.best else ''})"
        )
        body = {"dist": dist, "mean_s": _sig(f.mean)}
        if dist == "lognormal":
            body["p95_s"] = _sig(f.p95)
        else:
            body["std_s"] = _sig(f.std)
    body["inflation"] = 1.0
    body["cv_scale"] = 1.0
    lines = [head, "latency:"] + [f"  {k}: {_yaml_scalar(v)}" for k, v in body.items()]
    pad = " " * indent
    return "".join(f"{pad}{line}\n" for line in lines)


def _sig(x: float, digits: int = 4) -> float:
    return float(f"{x:.{digits}g}")


def _yaml_scalar(v: Any) -> str:
    if isinstance(v, float):
        return repr(v)
    s = str(v)
    # Quote strings that YAML would read as something else (numbers, booleans, null, syntax).
    plain = (
        s
        and not any(ch in s for ch in ":#{}[],&*!|>'\"%@`")
        and s.strip() == s
        and s.lower() not in {"true", "false", "yes", "no", "on", "off", "null", "~"}
        and not _is_number(s)
    )
    return s if plain else json.dumps(s)


# --------------------------------------------------------------------------------------------
# Plot


def plot_fit(
    report: CalibrationReport,
    samples: Sequence[float] | np.ndarray | None,
    path: str | os.PathLike[str],
) -> Path:
    """Write a two-panel PNG: histogram (density) with each fitted pdf, and the empirical CDF
    with each fitted CDF. ``samples`` defaults to the report's samples. Written atomically."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    x = np.sort(np.asarray(report.samples if samples is None else samples, dtype=float).ravel())
    out = Path(path)
    grid = np.linspace(0.0, float(x[-1]) * 1.08, 600)
    colors = {"lognormal": "tab:blue", "gamma": "tab:orange", "weibull": "tab:green"}

    fig = Figure(figsize=(10, 4.2), dpi=110)
    FigureCanvasAgg(fig)
    ax_pdf, ax_cdf = fig.subplots(1, 2)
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
    for f in report.fits:
        d = f.frozen()
        best = f.dist == report.best
        label = f"{f.dist} (AIC {f.aic:.1f}{', best' if best else ''})"
        style = {
            "color": colors.get(f.dist),
            "lw": 2.4 if best else 1.3,
            "ls": "-" if best else "--",
        }
        ax_pdf.plot(grid, d.pdf(grid), label=label, **style)
        ax_cdf.plot(grid, d.cdf(grid), label=label, **style)
    ax_pdf.set_xlabel("latency (s)")
    ax_pdf.set_ylabel("density (1/s)")
    ax_pdf.set_title("Histogram and fitted densities")
    ax_cdf.set_xlabel("latency (s)")
    ax_cdf.set_ylabel("cumulative probability")
    ax_cdf.set_title("Empirical and fitted CDFs")
    ax_cdf.set_ylim(0, 1.02)
    for ax in (ax_pdf, ax_cdf):
        ax.set_xlim(0, grid[-1])
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    name = f" - {Path(report.source).name}" if report.source else ""
    bf = report.best_fit
    fig.suptitle(
        f"Latency calibration{name}: best fit {report.best} ({bf.params_text()}), "
        f"mean {bf.mean:.3g} s, p95 {bf.p95:.3g} s"
    )
    fig.tight_layout()
    atomic_write(out, lambda fh: fig.savefig(fh, format="png"), binary=True)
    return out


# --------------------------------------------------------------------------------------------
# CLI body


def run_calibrate(
    path: str | os.PathLike[str],
    column: str | None = None,
    out_dir: str | os.PathLike[str] | None = None,
    dist: str | None = None,
    console: Console | None = None,
) -> CalibrationReport:
    """Body of ``rarrl-des calibrate``: load, fit, print the tables and the YAML block, and
    write ``calibration_fit.png``, ``latency_block.yaml``, ``calibration.csv`` and
    ``calibration_quantiles.csv`` into ``out_dir`` (default ``<trace stem>_calibration/`` next
    to the trace). ``dist`` picks the block's distribution (default: the best fit)."""
    from rich.console import Console
    from rich.table import Table

    if dist is not None and dist not in BLOCK_DISTS:
        raise UserError(f"unknown --dist {dist!r}; choose one of {', '.join(BLOCK_DISTS)}")
    con = console if console is not None else Console()
    trace = Path(path)
    samples = load_latency_samples(trace, column=column, min_samples=MIN_FIT_SAMPLES)
    report = fit_latency(samples, source=trace)
    out = Path(out_dir) if out_dir is not None else trace.parent / f"{trace.stem}_calibration"

    con.print(
        f"[bold]{trace}[/bold]: {report.n} samples, mean {report.mean:.4g} s, "
        f"std {report.std:.4g} s, min {samples.min():.4g} s, max {samples.max():.4g} s"
    )
    if np.median(samples) > 30:
        con.print(
            "[yellow]warning:[/yellow] median latency above 30 s - are these milliseconds? "
            "The trace must be in seconds."
        )

    fits = Table(
        title="Fits (location fixed at 0; KS p-values are optimistic: parameters fitted on the same data)"
    )
    for col, justify in [
        ("dist", "left"),
        ("params", "left"),
        ("KS", "right"),
        ("p", "right"),
        ("AIC", "right"),
        ("dAIC", "right"),
        ("mean s", "right"),
        ("std s", "right"),
        ("p95 s", "right"),
        ("", "left"),
    ]:
        fits.add_column(col, justify=justify)  # type: ignore[arg-type]
    for f in report.fits:
        is_best = f.dist == report.best
        fits.add_row(
            f.dist,
            f.params_text(),
            f"{f.ks_stat:.4f}",
            f"{f.ks_pvalue:.3g}",
            f"{f.aic:.2f}",
            f"{f.aic - report.best_fit.aic:.2f}",
            f"{f.mean:.4g}",
            f"{f.std:.4g}",
            f"{f.p95:.4g}",
            "[bold green]best[/bold green]" if is_best else "",
            style="bold" if is_best else None,
        )
    con.print(fits)

    qt = quantile_table(report)
    qtab = Table(title="Quantiles (s): data vs fits")
    for col in qt.columns:
        qtab.add_column(str(col), justify="right")
    for row in qt.itertuples(index=False):
        qtab.add_row(f"{row[0]:.2f}", *(f"{v:.4g}" for v in row[1:]))
    con.print(qtab)

    block = latency_block(report, dist, path=trace if dist == "empirical" else None, column=column)
    con.print("Paste under [bold]llm:[/bold] in a scenario:")
    con.print(block, markup=False, highlight=False, end="", soft_wrap=True)

    files = {
        "plot": out / "calibration_fit.png",
        "block": out / "latency_block.yaml",
        "fits": out / "calibration.csv",
        "quantiles": out / "calibration_quantiles.csv",
    }
    plot_fit(report, samples, files["plot"])
    atomic_write(files["block"], lambda fh: fh.write(block))
    atomic_write(files["fits"], lambda fh: report.fit_table().to_csv(fh, index=False))
    atomic_write(files["quantiles"], lambda fh: qt.to_csv(fh, index=False))
    report.outputs.update(files)
    con.print(f"wrote {', '.join(str(p) for p in files.values())}", soft_wrap=True)
    return report
