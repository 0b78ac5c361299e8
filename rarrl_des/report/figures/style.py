"""What every figure shares: colours, markers, a fresh Agg figure, the atomic PNG save.

A policy keeps the same colour in every figure (``policy_colors``, keyed by its label: kind or
paper name), a condition the same marker (``condition_markers``). No pyplot state: each figure
is its own ``Figure``.
"""

from __future__ import annotations

import math
import os
import re
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..._io import atomic_write

DPI = 110
#: One colour per policy in every figure, by kind (and for a learned policy evaluated by
#: sampling, a lighter shade of its colour).
KNOWN_POLICY_COLORS: dict[str, str] = {
    "never": "#7f7f7f",
    "always": "#d62728",
    "fixed": "#ff7f0e",
    "heuristic": "#2ca02c",
    "stage_rule": "#8c564b",
    "switched_rule": "#c49c94",  # the stage rule's brown, lighter
    "ppo": "#1f77b4",
    "constrained_ppo": "#9467bd",
    "ppo_sampled": "#7fb8e6",
    "constrained_ppo_sampled": "#c3a8de",
    "ppo_nominal": "#0b3d66",  # the latency study's RARRL trained at 1x only: a darker blue
}
#: The paper's names (``report.labels.PAPER_NAMES``) and other spellings of the same policies.
_ALIASES: dict[str, str] = {
    "no reasoning": "never", "full reasoning": "always", "rarrl": "ppo",
    "rarrl (greedy)": "ppo", "rarrl (sampled)": "ppo_sampled",
    "constrained ppo": "constrained_ppo", "constrained ppo (sampled)": "constrained_ppo_sampled",
    "stage rule": "stage_rule", "switched rule": "switched_rule",
    "rarrl (trained at 1x)": "ppo_nominal",
}
#: Colours of the other labels: each label always takes the same one (a hash of the label),
#: unless a policy of the same figure has it already.
_EXTRA_COLORS = [
    "#e377c2",
    "#bcbd22",
    "#17becf",
    "#393b79",
    "#637939",
    "#8c6d31",
    "#843c39",
    "#7b4173",
    "#3182bd",
    "#e6550d",
    "#31a354",
    "#756bb1",
]
MARKERS = ["o", "s", "^", "D", "v", "P", "X", "*", "<", ">", "h", "p"]
#: Metrics stored as fractions in [0, 1]; figures show them in percent.
RATE_METRICS = frozenset({"tsr", "rf", "utilization", "rate_before_shock", "rate_after_shock"})


def policy_key(label: str) -> str:
    """The policy a label names: ``RARRL`` and ``ppo`` -> ``ppo``, ``fixed (k=3)`` ->
    ``fixed``; another label as it is (lower case)."""
    s = " ".join(str(label).strip().lower().split())
    if s in _ALIASES or s in KNOWN_POLICY_COLORS:
        return _ALIASES.get(s, s)
    head = re.split(r"[\s\[(]", s, maxsplit=1)[0]
    head = _ALIASES.get(head, head)
    return head if head in KNOWN_POLICY_COLORS else s


def policy_colors(policies: Sequence[str]) -> dict[str, str]:
    """A colour per policy label, the same in every figure: known policies (by kind or by the
    paper's name) have theirs, other labels a colour chosen by a hash of the label; two
    labels of one figure never share one."""
    out: dict[str, str] = {}
    for p in policies:
        key = str(p)
        if key in out:
            continue
        c = KNOWN_POLICY_COLORS.get(policy_key(key))
        if c is None or c in out.values():
            start = zlib.crc32(key.encode()) % len(_EXTRA_COLORS)
            free = [_EXTRA_COLORS[(start + k) % len(_EXTRA_COLORS)]
                    for k in range(len(_EXTRA_COLORS))]
            c = next((f for f in free if f not in out.values()), free[0])
        out[key] = c
    return out


def condition_markers(conditions: Sequence[str]) -> dict[str, str]:
    """A marker shape per condition, in order of appearance."""
    return {str(c): MARKERS[i % len(MARKERS)] for i, c in enumerate(conditions)}


def new_figure(width: float, height: float) -> tuple[Figure, Any]:
    """A figure of one axes, on the Agg canvas."""
    fig = Figure(figsize=(width, height), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(1, 1, 1)


def new_grid(width: float, height: float, ncols: int = 1, nrows: int = 1) -> tuple[Figure, Any]:
    """A figure of ``nrows x ncols`` axes (always a 2-D array: ``axes[row][col]``), on Agg."""
    fig = Figure(figsize=(width, height), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, squeeze=False)


def label_bars(ax: Any, x: Sequence[float], labels: Sequence[str], xlabel: str, legend_title: str,
               legend_fontsize: float, **tick_kw: Any) -> None:
    """The category axis of a grouped bar chart: a tick and label per group at ``x``, the axis
    label, a horizontal grid and the legend of the bars."""
    ax.set_xticks(x)
    ax.set_xticklabels(labels, fontsize=8, **tick_kw)
    ax.set_xlabel(xlabel)
    ax.grid(axis="y", alpha=0.3)
    # The legend in a row (or two) above the tallest bar, never over a bar: headroom for it.
    names = ax.get_legend_handles_labels()[1]
    n = len(names)
    column_px = ((0.6 * max((len(t) for t in names), default=1) + 3.0) * legend_fontsize
                 * ax.figure.dpi / 72.0)  # a label and its patch, roughly
    ncol = max(1, min(n, 4, int(0.95 * ax.get_window_extent().width // column_px)))
    rows = math.ceil(n / ncol) if n else 0
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, hi + (hi - lo) * (0.1 + 0.09 * rows))
    ax.legend(title=legend_title, fontsize=legend_fontsize, title_fontsize=8, loc="upper center",
              ncol=ncol)


def save(fig: Figure, path: str | os.PathLike[str],
         rect: Sequence[float] | None = None) -> Path:
    """Lay out (within ``rect`` of the figure, default all of it: room for a figure legend)
    and write ``fig`` as a PNG, atomically."""
    out = Path(path)
    if out.suffix.lower() != ".png":
        raise ValueError(f"figures are PNG files; got {out}")
    fig.tight_layout(rect=rect)
    atomic_write(out, lambda fh: fig.savefig(fh, format="png", dpi=DPI), binary=True)
    return out


def beside(ax: Any, **kw: Any) -> Any:
    """The axes' legend beside them, on the right (never over the data); ``legend_room``
    then makes room for it."""
    return ax.legend(fontsize=8, title_fontsize=9, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                     **kw)


def legend_room(fig: Figure, ax: Any) -> tuple[float, float, float, float]:
    """The part of ``fig`` to lay the axes out in (``save``'s ``rect``) so that the legends
    beside them fit: ``tight_layout`` does not count legends outside the axes, so lay out
    once, measure how far they stick out on the right, and leave that much room."""
    fig.tight_layout()
    fig.canvas.draw()  # (legend extents are known once drawn)
    legends = [a for a in ax.artists if hasattr(a, "get_window_extent")]
    legends += [ax.get_legend()] if ax.get_legend() is not None else []
    right = max((lg.get_window_extent().x1 for lg in legends), default=0.0)
    width = fig.get_size_inches()[0] * fig.dpi
    over = max(0.0, right + 8 - width) / width
    return (0.0, 0.0, max(0.5, 1.0 - over), 1.0)


def require(df: pd.DataFrame, cols: Sequence[str], what: str) -> None:
    """Refuse a frame without the columns a figure needs, or an empty one."""
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise KeyError(f"{what} needs column(s) {missing}; the frame has {list(df.columns)}")
    if df.empty:
        raise ValueError(f"{what}: the frame is empty")


def column(df: pd.DataFrame, name: str | None, scale: float = 1.0) -> np.ndarray | None:
    """A numeric column times ``scale`` (NaN -> 0), or None when absent or all NaN."""
    if name is None or name not in df.columns:
        return None
    v = pd.to_numeric(df[name], errors="coerce").to_numpy(dtype=float) * scale
    return None if np.all(np.isnan(v)) else np.nan_to_num(v, nan=0.0)


def in_order(values: pd.Series) -> list:
    """The distinct values in order of appearance."""
    return list(pd.unique(values))


def is_nan(x: Any) -> bool:
    """NaN, None or not a number."""
    try:
        return math.isnan(float(x))
    except (TypeError, ValueError):
        return True
