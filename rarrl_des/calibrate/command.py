"""``rarrl-des calibrate``: load a trace, fit, print the summary and the blocks, write the files."""

from __future__ import annotations

import contextlib
import os
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
from rich.console import Console
from rich.table import Table

from .._io import (
    atomic_write,
    check_replaceable,
    check_writable,
    commit_dir,
    stage_dir,
)
from ..errors import DataFileError, UserError
from ..scenario.fields import MAX_CV, MAX_SECONDS, MIN_CV
from ..traces import LlmperfTrace, load_latency_samples, load_llmperf
from .block import BLOCK_DISTS, faults_block, latency_block, token_dependent_block
from .fit import CHECKED_QUANTILES, MIN_FIT_SAMPLES, CalibrationReport, fit_latency, quantile_table
from .plot import plot_fit

__all__ = ["MIN_LATENCY_S", "run_calibrate"]

#: Shortest latency a trace may hold (s): below a microsecond it is no LLM call (and values
#: near 1e-300 give blocks that ``validate`` refuses and figures that cannot be drawn).
MIN_LATENCY_S = 1e-6

#: The fit table's columns and how each is justified.
_FIT_COLUMNS = (("dist", "left"), ("KS p", "right"), ("AIC", "right"),
                ("BIC", "right"), ("dBIC", "right"),
                *((f"p{round(100 * q)} err", "right") for q in CHECKED_QUANTILES), ("", "left"))


def run_calibrate(
    path: str | os.PathLike[str],
    column: str | None = None,
    out_dir: str | os.PathLike[str] | None = None,
    dist: str | None = None,
    console: Console | None = None,
    token_dependent: bool = False,
    overwrite: bool = False,
) -> CalibrationReport:
    """Body of ``rarrl-des calibrate``: load, fit, print the tables and the YAML block(s), and
    write ``calibration_fit.png``, ``latency_block.yaml``, ``calibration.csv`` and
    ``calibration_quantiles.csv`` (and ``faults_block.yaml`` when an llmperf file has
    failures) into ``out_dir`` (default ``<trace stem>_calibration/`` next to the trace).
    ``dist`` picks the block's distribution (default: the recommended fit);
    ``token_dependent`` writes the TTFT + ITL x tokens block of an llmperf file instead.
    ``out_dir`` is a new folder, or (``overwrite``) a calibration folder this tool wrote,
    replaced whole: never a user's folder, and no file of an earlier calibration stays."""
    if dist is not None and dist not in BLOCK_DISTS:
        raise UserError(f"unknown --dist {dist!r}; choose one of {', '.join(BLOCK_DISTS)}")
    con = console if console is not None else Console()
    trace = Path(path)
    llmperf = load_llmperf(trace) if trace.suffix.lower() == ".json" else None
    if token_dependent and llmperf is None:
        raise UserError(f"{trace}: --token-dependent needs an llmperf JSON file (TTFT and tokens)")
    out = Path(out_dir) if out_dir is not None else trace.parent / f"{trace.stem}_calibration"
    _check_out(out, overwrite)
    samples = load_latency_samples(trace, column=column, min_samples=MIN_FIT_SAMPLES)
    _check_range(trace, samples)
    report = fit_latency(samples, source=trace)

    _print_data(con, trace, report, samples, llmperf)
    con.print(_fits_table(report))
    qt = quantile_table(report)
    con.print(_quantiles_table(qt))
    if report.warning is not None and dist is None:
        con.print(f"[yellow]warning:[/yellow] {report.warning}", soft_wrap=True)
    if token_dependent:
        assert llmperf is not None
        block = _token_block(trace, llmperf)
    else:
        chosen = report.recommended if dist is None else dist
        block = latency_block(report, dist, path=trace if chosen == "empirical" else None,
                              column=column)
    faults = faults_block(llmperf) if llmperf is not None else None
    con.print("Paste under [bold]llm:[/bold] in a scenario:")
    con.print(block + (faults or ""), markup=False, highlight=False, end="", soft_wrap=True)
    files = _write(out, overwrite, report, samples, qt, block, faults)
    report.outputs.update(files)
    con.print(f"wrote {', '.join(str(p) for p in files.values())}", soft_wrap=True)
    return report


def _token_block(trace: Path, llmperf: LlmperfTrace) -> str:
    """The token-dependent block: TTFT and the time per output token, each fitted."""
    ttft = fit_latency(llmperf.ttft_s, source=trace)
    itl = fit_latency(llmperf.itl_s, source=trace)
    return token_dependent_block(ttft, itl, float(llmperf.output_tokens.mean()))


def _write(out: Path, overwrite: bool, report: CalibrationReport, samples: np.ndarray,
           qt: pd.DataFrame, block: str, faults: str | None) -> dict[str, Path]:
    """The files, into a staged folder committed whole (kind ``calibration``)."""
    names = {"plot": "calibration_fit.png", "block": "latency_block.yaml",
             "fits": "calibration.csv", "quantiles": "calibration_quantiles.csv"}
    if faults is not None:
        names["faults"] = "faults_block.yaml"
    tmp = stage_dir(out, overwrite, "calibration folder", "calibration")
    try:
        plot_fit(report, samples, tmp / names["plot"])
        atomic_write(tmp / names["block"], lambda fh: fh.write(block))
        atomic_write(tmp / names["fits"], lambda fh: report.fit_table().to_csv(fh, index=False))
        atomic_write(tmp / names["quantiles"], lambda fh: qt.to_csv(fh, index=False))
        if faults is not None:
            atomic_write(tmp / names["faults"], lambda fh: fh.write(faults))
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    commit_dir(tmp, out, "calibration", overwrite)
    return {k: out / v for k, v in names.items()}


def _check_out(out: Path, overwrite: bool) -> None:
    """Fail before fitting if the output folder may not or cannot be written (one line): an
    existing file, a folder that is not a calibration of ours (or one without ``overwrite``).
    The folders the probe makes are removed again, so a calibration that fails later leaves
    nothing behind; ``_write`` makes them."""
    if out.exists() and not out.is_dir():
        raise UserError(f"{out}: --out is an existing file; give a folder")
    check_replaceable(out, overwrite, "calibration folder", "calibration")
    made = [p for p in Path(out).resolve().parents if not p.exists()]  # deepest first
    try:
        check_writable(out, "calibration folder")
    finally:
        for p in made:
            with contextlib.suppress(OSError):
                p.rmdir()


def _check_range(trace: Path, x: np.ndarray) -> None:
    """Latencies a scenario can hold: between ``MIN_LATENCY_S`` and a day, with a spread
    (std / mean) that a latency model computes (what ``validate`` accepts)."""
    lo, hi = float(x.min()), float(x.max())
    if lo < MIN_LATENCY_S or hi > MAX_SECONDS:
        bad = lo if lo < MIN_LATENCY_S else hi
        raise DataFileError(f"{trace}: latency {bad:g} s is outside [{MIN_LATENCY_S:g}, "
                            f"{MAX_SECONDS:g}] s; the trace must hold LLM call latencies in seconds")
    cv = float(x.std() / x.mean())
    if cv < MIN_CV or cv > MAX_CV:
        raise DataFileError(f"{trace}: the latencies' std / mean is {cv:.3g}; a latency model "
                            f"computes {MIN_CV:g} to {MAX_CV:g}")


def _print_data(con: Console, trace: Path, report: CalibrationReport, samples: np.ndarray,
                llmperf: LlmperfTrace | None) -> None:
    """One line on the samples (and the failures), and a warning if they look like ms."""
    con.print(
        f"[bold]{trace}[/bold]: {report.n} samples, mean {report.mean:.4g} s, "
        f"std {report.std:.4g} s, min {samples.min():.4g} s, max {samples.max():.4g} s",
        soft_wrap=True,
    )
    if llmperf is not None:
        con.print(f"{llmperf.n_records} requests: {llmperf.n_ok} ok, {llmperf.n_rate_limited} "
                  f"rate-limited (429), {llmperf.n_failed} other failures")
    if np.median(samples) > 30:
        con.print(
            "[yellow]warning:[/yellow] median latency above 30 s - are these milliseconds? "
            "The trace must be in seconds."
        )


def _fits_table(report: CalibrationReport) -> Table:
    """The fits as a console table (the best one in bold)."""
    fits = Table(title="Fits (best = lowest BIC; KS p-values are optimistic: parameters "
                       "fitted on the same data; parameters in calibration.csv)")
    for col, justify in _FIT_COLUMNS:
        fits.add_column(col, justify=justify)  # type: ignore[arg-type]
    rec = report.recommended
    for f in report.fits:
        tags = [t for t, on in (("best", f.dist == report.best), ("chosen", f.dist == rec),
                                ("rejected", f.rejected)) if on]
        fits.add_row(f.dist, f"{f.ks_pvalue:.3g}", f"{f.aic:.1f}",
                     f"{f.bic:.1f}", f"{f.bic - report.best_fit.bic:.1f}",
                     *(f"{100 * e:+.1f}%" for e in f.q_errors), " ".join(tags),
                     style="bold" if f.dist == rec else None)
    return fits


def _quantiles_table(qt: pd.DataFrame) -> Table:
    """A ``quantile_table`` as a console table."""
    qtab = Table(title="Quantiles (s): data vs fits")
    for col in qt.columns:
        qtab.add_column(str(col), justify="right")
    for row in qt.itertuples(index=False):
        qtab.add_row(f"{row[0]:.2f}", *(f"{v:.4g}" for v in row[1:]))
    return qtab
