"""The study's figures: the indices (one panel per output) and the decision-switch maps.

Morris: the mu*-sigma plane, each parameter a point with mu*'s 95 % interval (right: it
matters; up: through interactions or non-linearity). Sobol: S1 and ST bars with their 95 %
intervals. A decision's map: the share of cells whose tuned action is one of ``actions`` (or the mean tuned
k) over the two parameters that move it most, the others averaged over.
``report.figures`` (and so matplotlib) is imported only when a figure is drawn.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from .spec import DecisionSpec
from .study import Study

__all__ = ["short", "write_figures"]


def short(path: str) -> str:
    """A parameter path as a label: its last two parts (``latency.inflation``)."""
    return ".".join(path.split(".")[-2:])


def _grid(n: int, width: float = 4.2, height: float = 3.4):
    # matplotlib through report.figures: only in the process that draws (see the docstring)
    from ..report.figures.style import new_grid

    ncols = min(n, 3)
    nrows = math.ceil(n / ncols)
    fig, axes = new_grid(width * ncols, height * nrows, ncols, nrows)
    flat = [ax for row in axes for ax in row]
    for ax in flat[n:]:
        ax.set_visible(False)
    return fig, flat


def _save(fig, path: Path) -> Path:
    # matplotlib through report.figures: only in the process that draws (see the docstring)
    from ..report.figures.style import save

    return save(fig, path)


def morris_figure(indices: pd.DataFrame, outputs: list[str], path: Path) -> Path:
    """The mu*-sigma plane, one panel per output."""
    fig, axes = _grid(len(outputs))
    for ax, out in zip(axes, outputs, strict=False):
        sub = indices[indices["output"] == out].pivot_table(
            index="parameter", columns="index", values="value", sort=False)
        conf = indices[(indices["output"] == out) & (indices["index"] == "mu_star")].set_index(
            "parameter")["conf"]
        ax.errorbar(sub["mu_star"], sub["sigma"], xerr=conf.reindex(sub.index), fmt="o",
                    ms=5, capsize=3, color="#1f77b4", ecolor="#9ecae1")
        top = sub["mu_star"].max()
        at: dict[tuple[float, float], list[str]] = {}  # parameters at the same point: one label
        for name, r in sub.iterrows():
            if top > 0 and r["mu_star"] >= 0.05 * top:
                at.setdefault((r["mu_star"], r["sigma"]), []).append(short(str(name)))
        for (mx, sy), names in at.items():
            ax.annotate("\n".join(names), (mx, sy), fontsize=7, xytext=(4, 3),
                        textcoords="offset points")
        lim = max(float(sub["mu_star"].max() + conf.max()), float(sub["sigma"].max()), 1e-9)
        ax.plot([0, lim], [0, lim], ls=":", color="#999999", lw=0.8)
        ax.set_xlim(left=0)
        ax.set_ylim(bottom=0)
        ax.set_xlabel("mu* (mean |elementary effect|)")
        ax.set_ylabel("sigma (spread of the effects)")
        ax.set_title(out, fontsize=9)
        ax.grid(alpha=0.3)
    return _save(fig, path)


def sobol_figure(indices: pd.DataFrame, outputs: list[str], params: list[str], path: Path) -> Path:
    """S1 and ST bars with their intervals, one panel per output."""
    fig, axes = _grid(len(outputs), width=max(4.2, 0.55 * len(params) + 1.5))
    x = np.arange(len(params))
    for ax, out in zip(axes, outputs, strict=False):
        sub = indices[indices["output"] == out]
        for off, idx, color in ((-0.2, "S1", "#1f77b4"), (0.2, "ST", "#ff7f0e")):
            s = sub[sub["index"] == idx].set_index("parameter").reindex(params)
            ax.bar(x + off, s["value"], width=0.4, yerr=s["conf"], capsize=2, color=color,
                   label=idx, error_kw={"elinewidth": 0.8})
        ax.axhline(0, color="#333333", lw=0.6)
        ax.set_xticks(x)
        ax.set_xticklabels([short(p) for p in params], rotation=40, ha="right", fontsize=7)
        ax.set_ylabel("share of the variance")
        ax.set_title(out, fontsize=9)
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=7)
    return _save(fig, path)


def _ranked(indices: pd.DataFrame, out: str, method: str, params: list[str]) -> list[str]:
    """The parameters by their influence on ``out`` (mu* or ST), most first."""
    idx = "mu_star" if method == "morris" else "ST"
    s = indices[(indices["output"] == out) & (indices["index"] == idx)].set_index("parameter")
    return sorted(params, key=lambda p: -float(s["value"].get(p, 0.0)))


def _bins(values: pd.Series) -> tuple[pd.Series, list[str]]:
    """Up to 6 bins of a parameter's values (its distinct values when there are few)."""
    uniq = np.sort(values.unique())
    if len(uniq) <= 6:
        return values.map({v: i for i, v in enumerate(uniq)}), [f"{v:.4g}" for v in uniq]
    edges = np.linspace(values.min(), values.max(), 7)
    codes = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, 5)
    return pd.Series(codes, index=values.index), [f"{(a + b) / 2:.4g}" for a, b in
                                                  zip(edges[:-1], edges[1:], strict=True)]


def decision_figure(study: Study, samples: pd.DataFrame, indices: pd.DataFrame,
                    path: Path) -> Path:
    """Per decision: the share of cells whose action is one of ``actions`` (a k decision: the mean tuned k) over
    the two most influential parameters, with the cell count in each bin."""
    decisions: list[DecisionSpec] = list(study.spec.decisions)
    fig, axes = _grid(len(decisions), width=4.6, height=3.8)
    for ax, d in zip(axes, decisions, strict=False):
        px, py = _ranked(indices, d.name, study.method, study.parameters)[:2]
        bx, lx = _bins(samples[px])
        by, ly = _bins(samples[py])
        grid = np.full((len(ly), len(lx)), np.nan)
        count = np.zeros_like(grid)
        for (i, j), g in samples[d.name].groupby([by, bx]):
            grid[i, j], count[i, j] = g.mean(), len(g)
        is_k = d.stage is None
        im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis" if is_k else "RdBu_r",
                       vmin=None if is_k else 0.0, vmax=None if is_k else 1.0)
        lo, hi = (0.0, 1.0) if not is_k else (np.nanmin(grid), max(np.nanmax(grid), 1e-9))
        for (i, j), n in np.ndenumerate(count):
            if n:
                shade = (grid[i, j] - lo) / (hi - lo) if hi > lo else 0.5
                dark = shade < 0.35 if is_k else abs(shade - 0.5) > 0.3
                ax.text(j, i, f"{grid[i, j]:.{1 if is_k else 2}f}\n({int(n)})", ha="center",
                        va="center", fontsize=6, color="white" if dark else "black")
        ax.set_xticks(range(len(lx)))
        ax.set_xticklabels(lx, fontsize=7)
        ax.set_yticks(range(len(ly)))
        ax.set_yticklabels(ly, fontsize=7)
        ax.set_xlabel(px, fontsize=8)
        ax.set_ylabel(py, fontsize=8)
        what = "mean tuned k" if is_k else f"share of cells: {d.stage} -> {'/'.join(d.actions or ['THINK'])}"
        ax.set_title(f"{d.name}: {what}", fontsize=8)
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    return _save(fig, path)


def write_figures(study: Study, samples: pd.DataFrame, indices: pd.DataFrame,
                  folder: Path) -> list[Path]:
    """The indices' figure and (with decisions) the decision-switch map, in ``folder``."""
    names = [o.name for o in [*study.spec.outputs, *study.spec.decisions]]
    if study.method == "morris":
        paths = [morris_figure(indices, names, folder / "morris.png")]
    else:
        paths = [sobol_figure(indices, names, study.parameters, folder / "sobol.png")]
    if study.spec.decisions:
        paths.append(decision_figure(study, samples, indices, folder / "decisions.png"))
    return paths
