"""Generic charts for sweeps, studies and training: lines over a swept value, heat maps."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import matplotlib as mpl
import numpy as np
import pandas as pd

from .style import (
    MARKERS,
    beside,
    column,
    in_order,
    legend_room,
    new_figure,
    new_grid,
    policy_colors,
    require,
    save,
)

__all__ = ["plot_heatmap", "plot_learning_curve", "plot_lines"]


def plot_lines(
    df: pd.DataFrame,
    x: str,
    y: str,
    hue: str | None,
    path: str | os.PathLike[str],
    xlabel: str,
    ylabel: str,
    yerr: str | None = None,
    *,
    title: str | None = None,
    logx: bool = False,
    yscale: float = 1.0,
    hue_label: str | None = None,
) -> Path:
    """One line per ``hue`` value of ``y`` against a swept ``x`` (numeric x sorted; other x
    values shown as categories in order of appearance), with ``yerr`` error bars. Values are
    multiplied by ``yscale`` (e.g. 100 for a rate shown in percent)."""
    require(df, [x, y] + ([hue] if hue else []) + ([yerr] if yerr else []), "plot_lines")
    data = df.reset_index(drop=True)
    numeric_x = pd.api.types.is_numeric_dtype(data[x]) and not pd.api.types.is_bool_dtype(data[x])
    if numeric_x:
        categories = None
    else:
        categories = [str(v) for v in in_order(data[x])]
        data = data.assign(**{x: data[x].astype(str).map({c: i for i, c in enumerate(categories)})})
    groups = (
        [(None, data)] if hue is None else [(h, data[data[hue] == h]) for h in in_order(data[hue])]
    )
    colors = policy_colors([str(h) for h, _ in groups]) if hue else {"None": "#1f77b4"}

    fig, ax = new_figure(9.0, 5.0)
    step = _dodge(data[x], categories, logx, len(groups))
    for k, (h, g) in enumerate(groups):
        g = g.sort_values(x)
        off = (k - (len(groups) - 1) / 2) * step  # side by side: equal values stay visible
        xs = g[x].to_numpy(dtype=float)
        ax.errorbar(xs * (1.0 + off) if logx else xs + off, g[y].to_numpy(dtype=float) * yscale,
                    yerr=column(g, yerr, yscale) if yerr else None, color=colors[str(h)],
                    marker=MARKERS[k % len(MARKERS)], markersize=6, lw=1.6, capsize=3,
                    label=None if h is None else str(h))
    _x_ticks(ax, data[x], categories, logx)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    if hue is not None:
        beside(ax, title=hue_label or hue)
    if title:
        ax.set_title(title)
    return save(fig, path, rect=legend_room(fig, ax) if hue is not None else None)


def _dodge(xs: pd.Series, categories: list[str] | None, logx: bool, n: int) -> float:
    """How far apart the lines are drawn at each x (a fraction on a log axis): a small share
    of the x range, so that equal values of several policies do not hide each other."""
    if n < 2:
        return 0.0
    if categories is not None:
        return 0.12 / n
    if logx:
        return 0.04 / n
    v = xs.dropna().to_numpy(dtype=float)
    span = float(v.max() - v.min()) if v.size else 0.0
    return (span if span > 0 else 1.0) * 0.03 / n


def _x_ticks(ax: Any, xs: pd.Series, categories: list[str] | None, logx: bool) -> None:
    """Categories by name; a few swept numbers exactly; else matplotlib's ticks."""
    if categories is not None:
        ax.set_xticks(range(len(categories)))
        ax.set_xticklabels(categories, rotation=0 if len(categories) < 8 else 30)
        return
    if logx:
        ax.set_xscale("log")
    swept = np.unique(xs.dropna().to_numpy(dtype=float))
    if 1 < swept.size <= 12:  # tick exactly the swept values
        ax.set_xticks(swept)
        ax.set_xticklabels([f"{v:g}" for v in swept])
        ax.minorticks_off()


#: The learning curve's panels: (training-log column, axis label, scale).
_CURVE_PANELS = (("return_mean", "episode return", 1.0), ("tsr", "TSR (%)", 100.0),
                 ("tokens_mean", "tokens per episode", 1.0))


def _validation_column(log: pd.DataFrame, metric: str) -> str | None:
    """The validation-seed evaluation column of ``metric`` in a training log, if it has one
    (``val_tsr``, ``validation_tsr``, ``val_return_mean``, ...)."""
    base = metric.removesuffix("_mean")
    for c in log.columns:
        name = str(c)
        for prefix in ("val_", "validation_", "eval_"):
            if name.startswith(prefix) and name[len(prefix):].removesuffix("_mean") == base:
                return name
    return None


def plot_learning_curve(log: pd.DataFrame, path: str | os.PathLike[str], title: str) -> Path:
    """Return, TSR and tokens against environment steps, from a training log (``rl.train``):
    the training rollouts' means and, where the log has them, the evaluation on validation
    seeds (a ``val_<metric>`` column, drawn as points: ``rl.train`` writes ``val_return``,
    ``val_tsr`` and ``val_tokens``; a log without some of them draws the others), and the
    row ``selected`` as the best validation return (a star)."""
    require(log, ["global_step"], "plot_learning_curve")
    panels = [p for p in _CURVE_PANELS if p[0] in log.columns]
    fig, axes = new_grid(4.2 * max(1, len(panels)), 3.8, ncols=max(1, len(panels)))
    steps = log["global_step"].to_numpy(dtype=float)
    sel = (log["selected"].astype(str).str.lower() == "true").to_numpy() if "selected" in log \
        else np.zeros(len(log), dtype=bool)
    for ax, (col, label, scale) in zip(axes[0], panels, strict=False):
        ax.plot(steps, log[col].to_numpy(dtype=float) * scale, color="#1f77b4", lw=1.4,
                label="training rollouts")
        val = _validation_column(log, col)
        if val is not None:
            v = pd.to_numeric(log[val], errors="coerce").to_numpy(dtype=float) * scale
            ok = np.isfinite(v)
            ax.plot(steps[ok], v[ok], color="#d62728", marker="o", ms=4, lw=1.0,
                    label="validation seeds")
            if sel.any():
                ax.plot(steps[sel], v[sel], linestyle="none", marker="*", ms=13,
                        color="#ffbf00", markeredgecolor="black",
                        label="best validation return (policy_best.pt)")
        ax.set_xlabel("environment steps")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    fig.suptitle(title, fontsize=11)
    return save(fig, path)


def plot_heatmap(
    df: pd.DataFrame,
    x: str,
    y: str,
    value: str,
    path: str | os.PathLike[str],
    xlabel: str,
    ylabel: str,
    title: str,
    *,
    fmt: str = "{:.2f}",
    cmap: str = "viridis",
    cbar_label: str | None = None,
    scale: float = 1.0,
    center: float | None = None,
    vmin: float | None = None,
    vmax: float | None = None,
) -> Path:
    """A heat map of ``value`` over two swept axes (mean over repeated cells), every cell
    annotated with ``fmt``; empty cells are grey. ``center`` switches to a diverging map
    centred on that value (e.g. 0 for a difference). ``vmin``/``vmax`` (after ``scale``) fix
    the colour scale, e.g. one scale for every policy's map of a metric; a range of one value
    (all zero, say) is widened so its cells are coloured, not blank."""
    require(df, [x, y, value], "plot_heatmap")
    grid = df.pivot_table(index=y, columns=x, values=value, aggfunc="mean", sort=True) * scale
    z = grid.to_numpy(dtype=float)
    n_y, n_x = z.shape
    fig, ax = new_figure(max(5.5, 1.8 + 0.9 * n_x), max(4.0, 1.4 + 0.55 * n_y))
    masked = np.ma.masked_invalid(z)
    kw: dict[str, Any] = {"cmap": cmap}
    finite = z[np.isfinite(z)]
    lo = vmin if vmin is not None else (float(finite.min()) if finite.size else 0.0)
    hi = vmax if vmax is not None else (float(finite.max()) if finite.size else 1.0)
    if hi <= lo:  # one value everywhere: a range around it, or every cell is blank
        pad = max(abs(lo) * 0.1, 1e-9) if lo else 1.0
        lo, hi = lo - pad, hi + pad
    kw.update(vmin=lo, vmax=hi)
    if center is not None:
        finite = z[np.isfinite(z)]
        span = float(np.max(np.abs(finite - center))) if finite.size else 1.0
        kw = {
            "cmap": cmap if cmap != "viridis" else "RdBu_r",
            "vmin": center - span,
            "vmax": center + span,
        }
    cm = mpl.colormaps[kw.pop("cmap")].with_extremes(bad="0.85")
    im = ax.imshow(masked, aspect="auto", origin="lower", cmap=cm, **kw)
    cbar = fig.colorbar(im, ax=ax)
    cbar.set_label(cbar_label or value)
    ax.set_xticks(range(n_x))
    ax.set_xticklabels([_tick(v) for v in grid.columns], rotation=0 if n_x < 8 else 30)
    ax.set_yticks(range(n_y))
    ax.set_yticklabels([_tick(v) for v in grid.index])
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    _annotate_cells(ax, z, cm, im.norm, fmt)
    return save(fig, path)


def _annotate_cells(ax: Any, z: np.ndarray, cm: Any, norm: Any, fmt: str) -> None:
    """Each cell's value (dark text on light cells, white on dark ones); n/a where empty."""
    n_y, n_x = z.shape
    for iy in range(n_y):
        for ix in range(n_x):
            v = z[iy, ix]
            if not np.isfinite(v):
                ax.text(ix, iy, "n/a", ha="center", va="center", fontsize=8, color="0.3")
                continue
            r, g, b, _ = cm(norm(v))
            dark = 0.299 * r + 0.587 * g + 0.114 * b < 0.5
            ax.text(ix, iy, fmt.format(v), ha="center", va="center", fontsize=9,
                    color="white" if dark else "black")


def _tick(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)
