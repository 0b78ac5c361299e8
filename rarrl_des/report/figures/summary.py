"""The run directory's summary figures: success against cost, and a metric by condition."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.lines import Line2D

from ..tables import significance_mark
from .style import (
    RATE_METRICS,
    beside,
    column,
    condition_markers,
    in_order,
    is_nan,
    legend_room,
    new_figure,
    policy_colors,
    require,
    save,
)

__all__ = ["place_labels", "plot_metric_bars", "plot_tsr_vs_tokens"]

#: Where a marker's label may go (points from the marker, alignment), nearest first.
_LABEL_OFFSETS = [(6, 4, "left"), (6, -12, "left"), (-6, 4, "right"), (-6, -12, "right"),
                  (6, 16, "left"), (6, -24, "left"), (-6, 16, "right"), (-6, -24, "right"),
                  (6, 28, "left"), (6, -36, "left"), (-6, 28, "right"), (-6, -36, "right")]


def plot_tsr_vs_tokens(
    summary: pd.DataFrame,
    path: str | os.PathLike[str],
    *,
    title: str | None = None,
    annotate: bool = True,
) -> Path:
    """Success against cost: one marker per (policy, condition) — colour = policy, shape =
    condition — at x = tokens per episode, y = TSR (%), with SE error bars on both axes
    (``tokens_se``, ``tsr_se`` when present) and a policy label next to each marker."""
    require(summary, ["policy", "tsr", "tokens"], "plot_tsr_vs_tokens")
    df = summary.reset_index(drop=True)
    if "condition" not in df.columns:
        df = df.assign(condition="default")
    policies, conditions = in_order(df["policy"]), in_order(df["condition"])
    colors, markers = policy_colors(policies), condition_markers(conditions)
    x, y = column(df, "tokens"), column(df, "tsr", 100.0)
    xerr, yerr = column(df, "tokens_se"), column(df, "tsr_se", 100.0)

    fig, ax = new_figure(9.5, 5.5)  # (room for the legends beside the axes)
    for i, row in df.iterrows():
        color = colors[str(row["policy"])]
        ax.errorbar(x[i], y[i], xerr=None if xerr is None else xerr[i],
                    yerr=None if yerr is None else yerr[i], fmt=markers[str(row["condition"])],
                    color=color, markersize=8, markeredgecolor="black", markeredgewidth=0.6,
                    ecolor=color, elinewidth=1.2, capsize=3, zorder=3)
    if len(conditions) > 1:  # how each policy moves from one condition to the next
        for pol in policies:
            idx = [i for c in conditions
                   for i in df.index[(df["policy"] == pol) & (df["condition"] == c)][:1]]
            if len(idx) > 1:
                ax.plot(x[idx], y[idx], color=colors[str(pol)], lw=0.9, ls=":", zorder=2)
    ax.set_xlabel("tokens per episode")
    ax.set_ylabel("task success rate, TSR (%)")
    _tsr_limits(ax, x, y, xerr, yerr)
    if annotate:
        place_labels(ax, [(x[i], y[i], _label_of(row, conditions)) for i, row in df.iterrows()])
    ax.grid(alpha=0.3)
    # The legends beside the axes, never over a marker or its label.
    leg = beside(ax, handles=[_marker_handle("o", colors[str(p)], p) for p in policies],
                 title="policy")
    if len(conditions) > 1:
        ax.add_artist(leg)
        ax.legend(handles=[_marker_handle(markers[str(c)], "0.5", c) for c in conditions],
                  title="condition", fontsize=8, title_fontsize=9, loc="lower left",
                  bbox_to_anchor=(1.01, 0.0))
    ax.set_title(title or "Task success against token use (error bars: SE over episodes)")
    return save(fig, path, rect=legend_room(fig, ax))


def _label_of(row: pd.Series, conditions: list) -> str:
    label = str(row["policy"])
    if 1 < len(conditions) <= 3:  # beyond that the marker legend says it
        label += f" ({row['condition']})"
    return label


def place_labels(ax: Any, items: list[tuple[float, float, str]], fontsize: float = 8) -> None:
    """Each label beside its marker, at the first of a few offsets where its box overlaps
    no label placed before and no marker (else where it overlaps least): near-coincident
    points (two learned policies, say) keep legible labels."""
    scale = ax.figure.dpi / 72.0  # points -> pixels
    points = [ax.transData.transform((px, py)) for px, py, _ in items]
    marker = 6 * scale
    taken = [(u - marker, v - marker, u + marker, v + marker) for u, v in points]
    for (u, v), (px, py, label) in zip(points, items, strict=True):
        w, h = 0.6 * fontsize * len(label) * scale, 1.25 * fontsize * scale
        best, best_cost = None, float("inf")
        for k, (dx, dy, ha) in enumerate(_LABEL_OFFSETS):
            x0 = u + dx * scale - (w if ha == "right" else 0.0)
            box = (x0, v + dy * scale, x0 + w, v + dy * scale + h)
            cost = sum(_overlap(box, t) for t in taken) + 0.01 * k
            if cost < best_cost:
                best, best_cost = (dx, dy, ha, box), cost
            if cost < 1.0:
                break
        dx, dy, ha, box = best
        taken.append(box)
        ax.annotate(label, (px, py), xytext=(dx, dy), textcoords="offset points",
                    fontsize=fontsize, color="0.15", ha=ha,
                    arrowprops=None if abs(dy) < 14 else {"arrowstyle": "-", "color": "0.6",
                                                          "lw": 0.6})


def _overlap(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    """The area two boxes ``(x0, y0, x1, y1)`` share."""
    return (max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
            * max(0.0, min(a[3], b[3]) - max(a[1], b[1])))


def _tsr_limits(ax: Any, x: np.ndarray, y: np.ndarray, xerr: np.ndarray | None,
                yerr: np.ndarray | None) -> None:
    lo = np.nanmin(y - (0 if yerr is None else yerr))
    hi = np.nanmax(y + (0 if yerr is None else yerr))
    pad = max(3.0, 0.08 * (hi - lo))
    ax.set_ylim(max(-2.0, lo - pad), min(102.0, hi + pad) if hi <= 100 else hi + pad)
    x_hi = float(np.nanmax(x + (0 if xerr is None else xerr)))
    ax.set_xlim(
        min(0.0, float(np.nanmin(x))) - 0.03 * max(1.0, x_hi), x_hi + 0.15 * max(1.0, x_hi)
    )  # room for the labels on the right


def _marker_handle(marker: str, color: str, label: Any) -> Line2D:
    return Line2D([], [], ls="", marker=marker, markersize=8, color=color,
                  markeredgecolor="black", markeredgewidth=0.6, label=str(label))


def plot_metric_bars(
    summary: pd.DataFrame,
    metric: str,
    path: str | os.PathLike[str],
    ylabel: str,
    *,
    err: str | None = None,
    title: str | None = None,
    pct: bool | None = None,
    xlabel: str = "condition",
) -> Path:
    """Grouped bars: one group per condition (the ``condition`` column, whatever it holds:
    ``xlabel`` names it on the axis), one bar per policy, error bars from ``err``
    (default ``{metric}_se``), and ``*``/``**`` above a bar when ``p_{metric}`` says the
    difference from the reference is significant. Rates are shown in percent unless
    ``pct=False``."""
    require(summary, ["policy", metric], "plot_metric_bars")
    df = summary.reset_index(drop=True)
    if "condition" not in df.columns:
        df = df.assign(condition="default")
    pct = (metric in RATE_METRICS) if pct is None else pct
    scale = 100.0 if pct else 1.0
    err = err if err is not None else f"{metric}_se"
    policies, conditions = in_order(df["policy"]), in_order(df["condition"])
    colors = policy_colors(policies)
    width = 0.8 / len(policies)
    fig, ax = new_figure(
        max(6.5, 1.2 + 0.55 * len(policies) * len(conditions) + 0.4 * len(conditions)), 5.0)
    top = 0.0
    for j, pol in enumerate(policies):
        bars = _bars_of(df[df["policy"] == pol].set_index("condition"), conditions, metric, err,
                        scale, j, width)
        if bars is not None:
            top = max(top, _draw_bars(ax, bars, width, colors[str(pol)], str(pol)))
    ax.set_xticks(range(len(conditions)))
    ax.set_xticklabels(
        [str(c) for c in conditions],
        rotation=0 if len(conditions) < 6 else 30,
        ha="center" if len(conditions) < 6 else "right",
    )
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if top > 0:
        ax.set_ylim(top=top * 1.12)
    ax.grid(axis="y", alpha=0.3, zorder=0)
    # beside the axes: never over a bar
    beside(ax, title="policy")
    note = "error bars: SE over episodes" if err.endswith("_se") else f"error bars: {err}"
    if f"p_{metric}" in df.columns:
        refs = in_order(df["reference"].dropna()) if "reference" in df.columns else []
        note += f"; * p<0.05, ** p<0.01 vs {refs[0] if len(refs) == 1 else 'the reference'}"
    ax.set_title(title or f"{ylabel} by {xlabel} and policy\n({note})", fontsize=10)
    return save(fig, path, rect=legend_room(fig, ax))



def _bars_of(sub: pd.DataFrame, conditions: list, metric: str, err: str, scale: float, j: int,
             width: float) -> tuple[list, list, list, list] | None:
    """``(x, height, error, significance mark)`` of one policy's bars, or None if it has none."""
    xs, hs, es, marks = [], [], [], []
    for k, cond in enumerate(conditions):
        if cond not in sub.index:
            continue
        row = sub.loc[cond]
        if isinstance(row, pd.DataFrame):
            row = row.iloc[0]
        xs.append(k - 0.4 + width * (j + 0.5))
        hs.append(float(row[metric]) * scale)
        es.append(float(row[err]) * scale if err in sub.columns and not is_nan(row[err]) else 0.0)
        marks.append(significance_mark(row.get(f"p_{metric}")))
    return (xs, hs, es, marks) if xs else None


def _draw_bars(ax: Any, bars: tuple[list, list, list, list], width: float, color: str,
               label: str) -> float:
    """One policy's bars and their marks; returns the highest bar top (error included)."""
    xs, hs, es, marks = bars
    ax.bar(xs, hs, width=width * 0.92, color=color, edgecolor="black", linewidth=0.5,
           label=label, yerr=es, capsize=3, error_kw={"elinewidth": 1.0, "ecolor": "0.2"},
           zorder=2)
    top = 0.0
    for xi, h, e, m in zip(xs, hs, es, marks, strict=True):
        if m:
            ax.text(xi, h + e, m, ha="center", va="bottom", fontsize=10, fontweight="bold")
        top = max(top, h + e)
    return top
