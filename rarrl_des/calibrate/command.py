"""``rarrl-des calibrate``: load a trace, fit, print the summary and the block, write the files."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd
from rich.console import Console
from rich.table import Table

from .._io import atomic_write
from ..errors import UserError
from ..traces import load_latency_samples
from .block import BLOCK_DISTS, latency_block
from .fit import MIN_FIT_SAMPLES, CalibrationReport, fit_latency, quantile_table
from .plot import plot_fit

__all__ = ["run_calibrate"]

#: The fit table's columns and how each is justified.
_FIT_COLUMNS = (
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
)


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
    if dist is not None and dist not in BLOCK_DISTS:
        raise UserError(f"unknown --dist {dist!r}; choose one of {', '.join(BLOCK_DISTS)}")
    con = console if console is not None else Console()
    trace = Path(path)
    samples = load_latency_samples(trace, column=column, min_samples=MIN_FIT_SAMPLES)
    report = fit_latency(samples, source=trace)
    out = Path(out_dir) if out_dir is not None else trace.parent / f"{trace.stem}_calibration"

    _print_data(con, trace, report, samples)
    con.print(_fits_table(report))
    qt = quantile_table(report)
    con.print(_quantiles_table(qt))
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


def _print_data(con: Console, trace: Path, report: CalibrationReport, samples: np.ndarray) -> None:
    """One line on the samples, and a warning if they look like milliseconds."""
    con.print(
        f"[bold]{trace}[/bold]: {report.n} samples, mean {report.mean:.4g} s, "
        f"std {report.std:.4g} s, min {samples.min():.4g} s, max {samples.max():.4g} s"
    )
    if np.median(samples) > 30:
        con.print(
            "[yellow]warning:[/yellow] median latency above 30 s - are these milliseconds? "
            "The trace must be in seconds."
        )


def _fits_table(report: CalibrationReport) -> Table:
    """The fits as a console table (the best one in bold)."""
    fits = Table(
        title="Fits (location fixed at 0; KS p-values are optimistic: parameters fitted on the same data)"
    )
    for col, justify in _FIT_COLUMNS:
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
    return fits


def _quantiles_table(qt: pd.DataFrame) -> Table:
    """A ``quantile_table`` as a console table."""
    qtab = Table(title="Quantiles (s): data vs fits")
    for col in qt.columns:
        qtab.add_column(str(col), justify="right")
    for row in qt.itertuples(index=False):
        qtab.add_row(f"{row[0]:.2f}", *(f"{v:.4g}" for v in row[1:]))
    return qtab
