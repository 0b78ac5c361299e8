"""The sweep's figures: metrics against the swept keys, drawn through ``report.figures``.

One swept axis gives line plots (hue = policy), two give heat maps (one per policy); more are
not drawn (a note says so). One set of figures per condition, one figure per metric.
``report.figures`` (and so matplotlib) is imported only when a figure is drawn.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pandas as pd

from .cells import Sweep

__all__ = ["PLOT_METRICS", "axis_label", "write_plots"]

#: The metrics plotted against the swept parameters: (column, axis label, scale, heat-map format).
PLOT_METRICS = (
    ("tsr", "task success rate, TSR (%)", 100.0, "{:.0f}"),
    ("time_s", "time per episode (s)", 1.0, "{:.1f}"),
    ("tokens", "tokens per episode", 1.0, "{:.0f}"),
    ("llm_wait_s", "LLM queue wait per episode (s)", 1.0, "{:.2f}"),
)


#: The unit of a swept key, by the last part of its path (the axis shows ``key (unit)``).
_UNITS = {"inflation": "x nominal", "concurrency": "slots", "robots": "robots",
          "cv_scale": "x nominal CV", "fraction": "share cut", "total": "tokens"}


def axis_label(key: str) -> str:
    """A swept key as an axis label: the path a user sets, with its unit when known
    (``llm.latency.inflation (x nominal)``, ``llm.latency.mean_s (s)``)."""
    last = key.rsplit(".", 1)[-1]
    unit = _UNITS.get(last) or ("s" if last.endswith("_s") else None)
    return f"{key} ({unit})" if unit else key


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", str(s)).strip("_") or "x"


def _axes(frame: pd.DataFrame, sweep: Sweep) -> list[str]:
    """The swept keys that take more than one value (a zip's keys move together: the first)."""
    varying = [k for k in sweep.keys if k in frame.columns and frame[k].nunique(dropna=False) > 1]
    if sweep.kind == "zip":
        return varying[:1]
    return varying


def _plot_axes(frame: pd.DataFrame, sweep: Sweep) -> tuple[list[str], list[str]]:
    """The axes to plot against (none: nothing to draw) and the notes that explain the choice."""
    axes = _axes(frame, sweep)
    if not axes:
        return [], ["no swept key takes more than one value among the finished cells: nothing to plot"]
    notes = []
    if sweep.kind == "zip" and len([k for k in sweep.keys if frame[k].nunique() > 1]) > 1:
        others = [k for k in sweep.keys if k != axes[0]]
        notes.append(f"zip: {', '.join(others)} move together with {axes[0]}; plots use {axes[0]} as x")
    if len(axes) > 2:
        notes.append(f"{len(axes)} swept axes ({', '.join(axes)}): plots cover one or two axes, so "
                     "none were drawn; see sweep.csv (e.g. pandas pivot_table on two of them)")
        return [], notes
    return axes, notes


def write_plots(frame: pd.DataFrame, sweep: Sweep, folder: Path) -> tuple[list[str], list[str]]:
    """Line plots (one swept axis, hue = policy) or heat maps (two axes, one per policy and
    metric), per condition. Returns (figure paths relative to the sweep folder, notes)."""
    if folder.exists():
        shutil.rmtree(folder, ignore_errors=True)
    axes, notes = _plot_axes(frame, sweep)
    if not axes:
        return [], notes
    conds = list(dict.fromkeys(frame["condition"]))
    folder.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    for cond in conds:
        sub = frame[frame["condition"] == cond]
        suffix = f"__{_slug(cond)}" if len(conds) > 1 else ""
        title = f" ({cond})" if len(conds) > 1 else ""
        for metric in PLOT_METRICS:
            if metric[0] in sub.columns:
                paths += _plot_metric(sub, axes, metric, folder, suffix, title)
    return [str(p.relative_to(folder.parent)) for p in paths], notes


def _plot_metric(sub: pd.DataFrame, axes: list[str], metric: tuple[str, str, float, str],
                 folder: Path, suffix: str, title: str) -> list[Path]:
    """One condition's figures of one metric: a line plot, or a heat map per policy."""
    # Imported here: every cell worker imports this package and never draws, and matplotlib
    # (through report.figures) would cost each one about a second of CPU at start.
    from ..report import figures

    name, label, scale, fmt = metric
    if len(axes) == 1:
        x = axes[0]
        p = folder / f"{name}_vs_{_slug(x)}{suffix}.png"
        err = f"{name}_se" if f"{name}_se" in sub.columns else None
        figures.plot_lines(sub, x, name, "policy", p, axis_label(x), label, err,
                           title=f"{label} against {x}{title}", yscale=scale, hue_label="policy")
        return [p]
    x, y = axes
    paths = []
    # One colour scale per metric across the policies' maps (of cell means, as drawn).
    means = sub.groupby(["policy", x, y])[name].mean() * scale
    vmin, vmax = float(means.min()), float(means.max())
    for pol in dict.fromkeys(sub["policy"]):
        p = folder / f"{name}__{_slug(pol)}{suffix}.png"
        figures.plot_heatmap(sub[sub["policy"] == pol], x, y, name, p, axis_label(x),
                             axis_label(y),
                             f"{label}: {pol}{title}", fmt=fmt, scale=scale, cbar_label=label,
                             vmin=vmin, vmax=vmax)
        paths.append(p)
    return paths
