"""Figures from results (PNG, matplotlib's Agg backend, no pyplot state).

Every function builds its own ``Figure``, writes the PNG atomically (temporary file, then
``os.replace``) and returns the path. A policy keeps the same colour in every figure
(``policy_colors``), a condition the same marker (``condition_markers``).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from rarrl_des._io import atomic_write
from rarrl_des.report.tables import significance_mark

DPI = 110
#: Fixed colours for the policies of the paper; other names take the next free tab10 colour.
KNOWN_POLICY_COLORS: dict[str, str] = {
    "never": "#7f7f7f",
    "always": "#d62728",
    "fixed": "#ff7f0e",
    "heuristic": "#2ca02c",
    "ppo": "#1f77b4",
    "rarrl": "#1f77b4",
    "constrained_ppo": "#9467bd",
}
_EXTRA_COLORS = [
    "#8c564b",
    "#e377c2",
    "#bcbd22",
    "#17becf",
    "#393b79",
    "#637939",
    "#8c6d31",
    "#843c39",
    "#7b4173",
    "#3182bd",
]
_LABEL_OFFSETS = [((6, 5), "left"), ((6, -12), "left"), ((-6, 5), "right"), ((-6, -12), "right")]
MARKERS = ["o", "s", "^", "D", "v", "P", "X", "*", "<", ">", "h", "p"]
#: Metrics stored as fractions in [0, 1]; figures show them in percent.
RATE_METRICS = frozenset({"tsr", "rf", "utilization", "rate_before_shock", "rate_after_shock"})
#: Timeline span colours by kind (``StepRecord.segments``), thinking split by role.
SPAN_COLORS: dict[str, str] = {
    "execute": "#9ecae1",
    "queue": "#fdae6b",
    "think": "#d62728",
    "think:planner": "#d62728",
    "think:verifier": "#6a3d9a",
}


def policy_colors(policies: Sequence[str]) -> dict[str, str]:
    """A stable colour per policy name (known names fixed, others in order of appearance)."""
    out: dict[str, str] = {}
    for p in policies:
        key = str(p)
        base = key.split("[")[0].split(" ")[0].lower()
        c = KNOWN_POLICY_COLORS.get(base)
        if c is None or c in out.values():
            unused = [f for f in _EXTRA_COLORS if f not in out.values()]
            c = unused[0] if unused else _EXTRA_COLORS[len(out) % len(_EXTRA_COLORS)]
        out[key] = c
    return out


def condition_markers(conditions: Sequence[str]) -> dict[str, str]:
    """A marker shape per condition, in order of appearance."""
    return {str(c): MARKERS[i % len(MARKERS)] for i, c in enumerate(conditions)}


# --------------------------------------------------------------------------------------------
# Plumbing


def _new_figure(width: float, height: float) -> tuple[Figure, Any]:
    fig = Figure(figsize=(width, height), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(1, 1, 1)


def _save(fig: Figure, path: str | os.PathLike[str]) -> Path:
    out = Path(path)
    if out.suffix.lower() != ".png":
        raise ValueError(f"figures are PNG files; got {out}")
    fig.tight_layout()
    atomic_write(out, lambda fh: fig.savefig(fh, format="png", dpi=DPI), binary=True)
    return out


def _require(df: pd.DataFrame, cols: Sequence[str], what: str) -> None:
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise KeyError(f"{what} needs column(s) {missing}; the frame has {list(df.columns)}")
    if df.empty:
        raise ValueError(f"{what}: the frame is empty")


def _col(df: pd.DataFrame, name: str | None, scale: float = 1.0) -> np.ndarray | None:
    if name is None or name not in df.columns:
        return None
    v = pd.to_numeric(df[name], errors="coerce").to_numpy(dtype=float) * scale
    return None if np.all(np.isnan(v)) else np.nan_to_num(v, nan=0.0)


def _order(values: pd.Series) -> list:
    return list(pd.unique(values))


# --------------------------------------------------------------------------------------------
# Summary figures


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
    _require(summary, ["policy", "tsr", "tokens"], "plot_tsr_vs_tokens")
    df = summary.reset_index(drop=True)
    if "condition" not in df.columns:
        df = df.assign(condition="default")
    policies, conditions = _order(df["policy"]), _order(df["condition"])
    colors, markers = policy_colors(policies), condition_markers(conditions)
    x, y = _col(df, "tokens"), _col(df, "tsr", 100.0)
    xerr, yerr = _col(df, "tokens_se"), _col(df, "tsr_se", 100.0)

    fig, ax = _new_figure(8.0, 5.5)
    for i, row in df.iterrows():
        ax.errorbar(
            x[i],
            y[i],
            xerr=None if xerr is None else xerr[i],
            yerr=None if yerr is None else yerr[i],
            fmt=markers[str(row["condition"])],
            color=colors[str(row["policy"])],
            markersize=8,
            markeredgecolor="black",
            markeredgewidth=0.6,
            ecolor=colors[str(row["policy"])],
            elinewidth=1.2,
            capsize=3,
            zorder=3,
        )
        if annotate:
            # one label position per condition so that near-coincident markers stay legible
            k = conditions.index(row["condition"]) % len(_LABEL_OFFSETS)
            (dx, dy), ha = _LABEL_OFFSETS[k]
            label = str(row["policy"])
            if 1 < len(conditions) <= 3:  # beyond that the marker legend says it
                label += f" ({row['condition']})"
            ax.annotate(
                label,
                (x[i], y[i]),
                xytext=(dx, dy),
                textcoords="offset points",
                fontsize=8,
                color="0.15",
                ha=ha,
            )
    if len(conditions) > 1:  # how each policy moves from one condition to the next
        for pol in policies:
            idx = [
                i
                for c in conditions
                for i in df.index[(df["policy"] == pol) & (df["condition"] == c)][:1]
            ]
            if len(idx) > 1:
                ax.plot(x[idx], y[idx], color=colors[str(pol)], lw=0.9, ls=":", zorder=2)
    ax.set_xlabel("tokens per episode")
    ax.set_ylabel("task success rate, TSR (%)")
    lo, hi = (
        np.nanmin(y - (0 if yerr is None else yerr)),
        np.nanmax(y + (0 if yerr is None else yerr)),
    )
    pad = max(3.0, 0.08 * (hi - lo))
    ax.set_ylim(max(-2.0, lo - pad), min(102.0, hi + pad) if hi <= 100 else hi + pad)
    x_hi = float(np.nanmax(x + (0 if xerr is None else xerr)))
    ax.set_xlim(
        min(0.0, float(np.nanmin(x))) - 0.03 * max(1.0, x_hi), x_hi + 0.15 * max(1.0, x_hi)
    )  # room for the labels on the right
    ax.grid(alpha=0.3)
    handles = [
        Line2D(
            [],
            [],
            ls="",
            marker="o",
            markersize=8,
            color=colors[str(p)],
            markeredgecolor="black",
            markeredgewidth=0.6,
            label=str(p),
        )
        for p in policies
    ]
    leg = ax.legend(
        handles=handles, title="policy", fontsize=8, title_fontsize=9, loc="lower right"
    )
    if len(conditions) > 1:
        ax.add_artist(leg)
        chandles = [
            Line2D(
                [],
                [],
                ls="",
                marker=markers[str(c)],
                markersize=8,
                color="0.5",
                markeredgecolor="black",
                markeredgewidth=0.6,
                label=str(c),
            )
            for c in conditions
        ]
        ax.legend(
            handles=chandles, title="condition", fontsize=8, title_fontsize=9, loc="lower center"
        )
    ax.set_title(title or "Task success against token use (error bars: SE over episodes)")
    return _save(fig, path)


def plot_metric_bars(
    summary: pd.DataFrame,
    metric: str,
    path: str | os.PathLike[str],
    ylabel: str,
    *,
    err: str | None = None,
    title: str | None = None,
    pct: bool | None = None,
) -> Path:
    """Grouped bars: one group per condition, one bar per policy, error bars from ``err``
    (default ``{metric}_se``), and ``*``/``**`` above a bar when ``p_{metric}`` says the
    difference from the reference is significant. Rates are shown in percent unless
    ``pct=False``."""
    _require(summary, ["policy", metric], "plot_metric_bars")
    df = summary.reset_index(drop=True)
    if "condition" not in df.columns:
        df = df.assign(condition="default")
    pct = (metric in RATE_METRICS) if pct is None else pct
    scale = 100.0 if pct else 1.0
    err = err if err is not None else f"{metric}_se"
    policies, conditions = _order(df["policy"]), _order(df["condition"])
    colors = policy_colors(policies)
    n_p = len(policies)
    width = 0.8 / n_p
    fig, ax = _new_figure(max(6.5, 1.2 + 0.55 * n_p * len(conditions) + 0.4 * len(conditions)), 5.0)
    top = 0.0
    for j, pol in enumerate(policies):
        sub = df[df["policy"] == pol].set_index("condition")
        xs, hs, es, marks = [], [], [], []
        for k, cond in enumerate(conditions):
            if cond not in sub.index:
                continue
            row = sub.loc[cond]
            if isinstance(row, pd.DataFrame):
                row = row.iloc[0]
            v = float(row[metric]) * scale
            e = float(row[err]) * scale if err in sub.columns and not _nan(row[err]) else 0.0
            xs.append(k - 0.4 + width * (j + 0.5))
            hs.append(v)
            es.append(e)
            marks.append(significance_mark(row.get(f"p_{metric}")))
        if not xs:
            continue
        ax.bar(
            xs,
            hs,
            width=width * 0.92,
            color=colors[str(pol)],
            edgecolor="black",
            linewidth=0.5,
            label=str(pol),
            yerr=es,
            capsize=3,
            error_kw={"elinewidth": 1.0, "ecolor": "0.2"},
            zorder=2,
        )
        for xi, h, e, m in zip(xs, hs, es, marks, strict=True):
            if m:
                ax.text(xi, h + e, m, ha="center", va="bottom", fontsize=10, fontweight="bold")
            top = max(top, h + e)
    ax.set_xticks(range(len(conditions)))
    ax.set_xticklabels(
        [str(c) for c in conditions],
        rotation=0 if len(conditions) < 6 else 30,
        ha="center" if len(conditions) < 6 else "right",
    )
    ax.set_xlabel("condition")
    ax.set_ylabel(ylabel)
    if top > 0:
        ax.set_ylim(top=top * 1.12)
    ax.grid(axis="y", alpha=0.3, zorder=0)
    ax.legend(title="policy", fontsize=8, title_fontsize=9, loc="best")
    note = "error bars: SE over episodes" if err.endswith("_se") else f"error bars: {err}"
    if f"p_{metric}" in df.columns:
        note += "; * p<0.05, ** p<0.01 vs reference"
    ax.set_title(title or f"{ylabel} by condition and policy ({note})", fontsize=10)
    return _save(fig, path)


def _nan(x: Any) -> bool:
    try:
        return math.isnan(float(x))
    except (TypeError, ValueError):
        return True


# --------------------------------------------------------------------------------------------
# Timeline


def plot_timeline(
    steps_by_policy: Mapping[str, Sequence[Any]],
    path: str | os.PathLike[str],
    title: str | None = None,
    *,
    outcomes: Mapping[str, bool | None] | None = None,
    shock_times: Mapping[str, float] | None = None,
) -> Path:
    """A Gantt chart of one episode per policy: one row per policy (one per robot when the
    steps come from several robots), spans from ``StepRecord.segments()`` coloured by kind —
    executing, waiting in the LLM queue, thinking (planner / verifier) — over wall-clock
    seconds. Failed actions are hatched. The episode's end is marked: a green star for a
    success, a red cross for a failure, a black bar when ``outcomes`` does not say; a dashed
    line marks a budget shock when ``shock_times`` gives one."""
    if not steps_by_policy:
        raise ValueError("plot_timeline: no policies given")
    outcomes = outcomes or {}
    shock_times = shock_times or {}
    rows: list[tuple[str, str, list]] = []  # (policy, row label, steps)
    for pol, steps in steps_by_policy.items():
        steps = list(steps)
        robots = sorted({getattr(s, "robot", 0) for s in steps})
        if len(robots) <= 1:
            rows.append((str(pol), str(pol), steps))
        else:
            for r in robots:
                rows.append(
                    (
                        str(pol),
                        f"{pol} · robot {r}",
                        [s for s in steps if getattr(s, "robot", 0) == r],
                    )
                )

    height = 0.6
    fig, ax = _new_figure(11.0, 1.6 + 0.65 * len(rows))
    t_max = 0.0
    kinds_seen: set[str] = set()
    failed_seen = False
    end_seen: set[str] = set()
    for i, (pol, _label, steps) in enumerate(rows):
        y0 = i - height / 2
        spans: dict[str, list[tuple[float, float]]] = {}
        failed_spans: list[tuple[float, float]] = []
        for s in steps:
            for kind, start, end, label in s.segments():
                if end <= start:
                    continue
                key = kind
                if kind == "think":
                    role = str(label).lower()
                    key = f"think:{role}" if f"think:{role}" in SPAN_COLORS else "think"
                spans.setdefault(key, []).append((start, end - start))
                if kind == "execute" and getattr(s, "failed", False):
                    failed_spans.append((start, end - start))
                t_max = max(t_max, end)
        for key, bars in spans.items():
            ax.broken_barh(
                bars,
                (y0, height),
                facecolors=SPAN_COLORS[key],
                edgecolor="white" if key == "execute" else "none",
                linewidth=0.4,
            )
            kinds_seen.add(key)
        if failed_spans:
            ax.broken_barh(
                failed_spans,
                (y0, height),
                facecolors="none",
                edgecolor="#08306b",
                hatch="///",
                linewidth=0.0,
            )
            failed_seen = True
        if steps:
            t_end = max(s.t_end for s in steps)
            t_max = max(t_max, t_end)
            outcome = outcomes.get(pol)
            if outcome is None:
                ax.plot([t_end, t_end], [y0 - 0.05, y0 + height + 0.05], color="black", lw=2.0)
                end_seen.add("end")
            else:
                ok = _as_success(outcome)
                ax.plot(
                    t_end,
                    i,
                    marker="*" if ok else "X",
                    markersize=15 if ok else 12,
                    color="#2ca02c" if ok else "#d62728",
                    markeredgecolor="black",
                    markeredgewidth=0.8,
                    zorder=5,
                    ls="",
                )
                end_seen.add("success" if ok else "failure")
        if pol in shock_times and not _nan(shock_times[pol]):
            ts = float(shock_times[pol])
            ax.plot([ts, ts], [y0 - 0.15, y0 + height + 0.15], color="black", ls="--", lw=1.2)
            end_seen.add("shock")
            t_max = max(t_max, ts)

    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels([r[1] for r in rows])
    ax.set_ylim(len(rows) - 0.5, -0.5)  # first policy on top
    ax.set_xlim(0, t_max * 1.03 if t_max > 0 else 1.0)
    ax.set_xlabel("wall-clock time (s)")
    ax.set_ylabel("policy")
    ax.grid(axis="x", alpha=0.3)
    names = {
        "execute": "executing an action",
        "queue": "waiting in the LLM queue",
        "think": "thinking (LLM call)",
        "think:planner": "thinking: planner",
        "think:verifier": "thinking: verifier",
    }
    handles: list[Any] = [
        Patch(facecolor=SPAN_COLORS[k], label=names[k]) for k in SPAN_COLORS if k in kinds_seen
    ]
    if failed_seen:
        handles.append(
            Patch(
                facecolor=SPAN_COLORS["execute"],
                edgecolor="#08306b",
                hatch="///",
                label="failed action",
            )
        )
    if "success" in end_seen:
        handles.append(
            Line2D(
                [],
                [],
                ls="",
                marker="*",
                markersize=12,
                color="#2ca02c",
                markeredgecolor="black",
                label="end: success",
            )
        )
    if "failure" in end_seen:
        handles.append(
            Line2D(
                [],
                [],
                ls="",
                marker="X",
                markersize=10,
                color="#d62728",
                markeredgecolor="black",
                label="end: failure",
            )
        )
    if "end" in end_seen:
        handles.append(Line2D([], [], color="black", lw=2.0, label="episode end"))
    if "shock" in end_seen:
        handles.append(Line2D([], [], color="black", ls="--", lw=1.2, label="budget shock"))
    ax.legend(
        handles=handles,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.12 - 0.35 / len(rows)),
        ncol=min(4, max(1, len(handles))),
        fontsize=8,
        frameon=False,
    )
    ax.set_title(title or "Episode timeline")
    return _save(fig, path)


def _as_success(outcome: Any) -> bool:
    if isinstance(outcome, str):
        return outcome.strip().lower() in {"success", "succeeded", "true", "ok", "1", "yes"}
    return bool(outcome)


# --------------------------------------------------------------------------------------------
# Generic helpers for sweeps and analysis studies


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
    _require(df, [x, y] + ([hue] if hue else []) + ([yerr] if yerr else []), "plot_lines")
    data = df.reset_index(drop=True)
    numeric_x = pd.api.types.is_numeric_dtype(data[x]) and not pd.api.types.is_bool_dtype(data[x])
    if numeric_x:
        categories = None
    else:
        categories = [str(v) for v in _order(data[x])]
        data = data.assign(**{x: data[x].astype(str).map({c: i for i, c in enumerate(categories)})})
    groups = (
        [(None, data)] if hue is None else [(h, data[data[hue] == h]) for h in _order(data[hue])]
    )
    colors = policy_colors([str(h) for h, _ in groups]) if hue else {"None": "#1f77b4"}

    fig, ax = _new_figure(8.0, 5.0)
    for k, (h, g) in enumerate(groups):
        g = g.sort_values(x)
        e = _col(g, yerr, yscale) if yerr else None
        ax.errorbar(
            g[x].to_numpy(dtype=float),
            g[y].to_numpy(dtype=float) * yscale,
            yerr=e,
            color=colors[str(h)],
            marker=MARKERS[k % len(MARKERS)],
            markersize=6,
            lw=1.6,
            capsize=3,
            label=None if h is None else str(h),
        )
    if categories is not None:
        ax.set_xticks(range(len(categories)))
        ax.set_xticklabels(categories, rotation=0 if len(categories) < 8 else 30)
    else:
        if logx:
            ax.set_xscale("log")
        swept = np.unique(data[x].dropna().to_numpy(dtype=float))
        if 1 < swept.size <= 12:  # tick exactly the swept values
            ax.set_xticks(swept)
            ax.set_xticklabels([f"{v:g}" for v in swept])
            ax.minorticks_off()
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    if hue is not None:
        ax.legend(title=hue_label or hue, fontsize=8, title_fontsize=9, loc="best")
    if title:
        ax.set_title(title)
    return _save(fig, path)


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
) -> Path:
    """A heat map of ``value`` over two swept axes (mean over repeated cells), every cell
    annotated with ``fmt``; empty cells are grey. ``center`` switches to a diverging map
    centred on that value (e.g. 0 for a difference)."""
    _require(df, [x, y, value], "plot_heatmap")
    grid = df.pivot_table(index=y, columns=x, values=value, aggfunc="mean", sort=True) * scale
    z = grid.to_numpy(dtype=float)
    n_y, n_x = z.shape
    fig, ax = _new_figure(max(5.5, 1.8 + 0.9 * n_x), max(4.0, 1.4 + 0.55 * n_y))
    masked = np.ma.masked_invalid(z)
    kw: dict[str, Any] = {"cmap": cmap}
    if center is not None:
        finite = z[np.isfinite(z)]
        span = float(np.max(np.abs(finite - center))) if finite.size else 1.0
        kw = {
            "cmap": cmap if cmap != "viridis" else "RdBu_r",
            "vmin": center - span,
            "vmax": center + span,
        }
    import matplotlib as mpl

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
    norm = im.norm
    for iy in range(n_y):
        for ix in range(n_x):
            v = z[iy, ix]
            if not np.isfinite(v):
                ax.text(ix, iy, "n/a", ha="center", va="center", fontsize=8, color="0.3")
                continue
            r, g, b, _ = cm(norm(v))
            dark = 0.299 * r + 0.587 * g + 0.114 * b < 0.5
            ax.text(
                ix,
                iy,
                fmt.format(v),
                ha="center",
                va="center",
                fontsize=9,
                color="white" if dark else "black",
            )
    return _save(fig, path)


def _tick(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)
