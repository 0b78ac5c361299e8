"""Who adapts? The TSR of each policy in each condition, and its paired change from the first.

The change is paired: the same (seed, episode, robot) in both conditions (common random
numbers), so its confidence interval is much narrower than the two TSRs' and shows which
policies lose success under the condition and which do not. Without episode records (a
sweep keeps only each cell's summary) the interval is the unpaired one over test seeds
(``summary_changes``): wider, so conservative.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from .style import in_order, new_grid, policy_colors, require, save

__all__ = ["paired_changes", "plot_condition_change", "summary_changes"]

_KEYS = ["seed", "episode", "robot"]


def paired_changes(episodes: pd.DataFrame, first: str) -> pd.DataFrame:
    """``policy, condition, change, ci_low, ci_high, n`` (TSR points): each policy's mean
    paired success change from condition ``first`` to every other condition, with a 95%
    t-interval over the matched episodes (test split only, when a split column is given)."""
    df = episodes if "split" not in episodes.columns else episodes[episodes["split"] == "test"]
    keys = [k for k in _KEYS if k in df.columns]
    out = []
    for pol, sub in df.groupby("policy", sort=False):
        base = sub[sub["condition"] == first].set_index(keys)["success"].astype(float)
        for cond in in_order(sub["condition"]):
            if cond == first:
                continue
            other = sub[sub["condition"] == cond].set_index(keys)["success"].astype(float)
            d = (other - base).dropna().to_numpy() * 100.0
            n = len(d)
            mean = float(d.mean()) if n else float("nan")
            half = (float(stats.t.ppf(0.975, n - 1) * d.std(ddof=1) / np.sqrt(n))
                    if n > 1 else float("nan"))
            out.append({"policy": pol, "condition": cond, "change": mean,
                        "ci_low": mean - half, "ci_high": mean + half, "n": n})
    return pd.DataFrame(out, columns=["policy", "condition", "change", "ci_low", "ci_high", "n"])


def summary_changes(summary: pd.DataFrame, first: str) -> pd.DataFrame:
    """``paired_changes``' columns from summary rows alone: each policy's TSR change from
    condition ``first``, with the unpaired 95% t-interval over test seeds (``tsr_std`` over
    ``n_seeds`` seeds in each condition, clipped to the possible -100..+100 points; NaN with
    fewer than two seeds)."""
    require(summary, ["policy", "condition", "tsr", "tsr_std", "n_seeds"], "summary_changes")
    out = []
    for pol, sub in summary.groupby("policy", sort=False):
        rows = sub.set_index("condition")
        if first not in rows.index:
            continue
        a = rows.loc[first]
        for cond in in_order(sub["condition"]):
            if cond == first:
                continue
            b = rows.loc[cond]
            n = int(min(a["n_seeds"], b["n_seeds"]))
            se = np.sqrt(a["tsr_std"] ** 2 / a["n_seeds"] + b["tsr_std"] ** 2 / b["n_seeds"])
            half = float(stats.t.ppf(0.975, n - 1) * se * 100.0) if n > 1 else float("nan")
            mean = 100.0 * float(b["tsr"] - a["tsr"])
            out.append({"policy": pol, "condition": cond, "change": mean,
                        "ci_low": float(np.clip(mean - half, -100.0, 100.0)),
                        "ci_high": float(np.clip(mean + half, -100.0, 100.0)),
                        "n": n})
    return pd.DataFrame(out, columns=["policy", "condition", "change", "ci_low", "ci_high", "n"])


def plot_condition_change(summary: pd.DataFrame, episodes: pd.DataFrame | None,
                          path: str | os.PathLike[str], *, title: str | None = None,
                          labels: Callable[[str], str] | None = None) -> Path:
    """Two panels: left, each policy's TSR (%) in each condition (lines from condition to
    condition, the axis fitted to the values rather than starting at 0); right, each policy's
    paired TSR change from the first condition, with 95% CIs and a zero line. ``episodes``
    None: the change and its unpaired interval from the summary (``summary_changes``).
    ``labels``: how a policy label is shown (``report.labels.paper_name``, say)."""
    require(summary, ["policy", "condition", "tsr"], "plot_condition_change")
    if labels is not None:
        summary = summary.assign(policy=summary["policy"].map(labels))
        if episodes is not None:
            episodes = episodes.assign(policy=episodes["policy"].map(labels))
    policies, conditions = in_order(summary["policy"]), in_order(summary["condition"])
    colors = policy_colors(policies)
    if episodes is None:
        changes = summary_changes(summary, conditions[0])
        title = title or f"TSR change from '{conditions[0]}' (95% CI over seeds, unpaired)"
    else:
        require(episodes, ["policy", "condition", "success"], "plot_condition_change")
        changes = paired_changes(episodes, conditions[0])
    fig, axes = new_grid(12.0, 0.9 + max(3.6, 0.42 * len(policies) * max(1, len(conditions) - 1)),
                         ncols=2)
    ax, bx = axes[0]
    step = min(0.08, 0.32 / max(1, len(policies)))  # side by side: equal TSRs stay visible
    for j, pol in enumerate(policies):
        sub = summary[summary["policy"] == pol].set_index("condition")
        xs = [k for k, c in enumerate(conditions) if c in sub.index]
        ys = [100.0 * float(sub.loc[conditions[k], "tsr"]) for k in xs]
        off = (j - (len(policies) - 1) / 2) * step
        ax.plot([x + off for x in xs], ys, marker="o", color=colors[str(pol)], label=str(pol),
                lw=1.6, ms=6, markeredgecolor="black", markeredgewidth=0.5)
    ax.set_xticks(range(len(conditions)))
    ax.set_xticklabels([str(c) for c in conditions], rotation=0 if len(conditions) < 5 else 25,
                       ha="center" if len(conditions) < 5 else "right", fontsize=8)
    ax.set_ylabel("TSR (%)")
    ax.set_title("TSR by condition (axis not from 0)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(title="policy", fontsize=8, title_fontsize=9, loc="upper center",
              bbox_to_anchor=(0.5, -0.1), ncol=min(4, len(policies)))  # below: never over a line
    _draw_changes(bx, changes, policies, conditions[1:], colors)
    bx.set_title(title or f"Paired TSR change from '{conditions[0]}' (95% CI)", fontsize=10)
    return save(fig, path)


def _draw_changes(ax, changes: pd.DataFrame, policies: list, others: list,
                  colors: dict[str, str]) -> None:
    """Horizontal bars: one row per (condition, policy), grouped by condition."""
    labels, y = [], 0
    for cond in others:
        for pol in policies:
            row = changes[(changes["policy"] == pol) & (changes["condition"] == cond)]
            if row.empty:
                continue
            r = row.iloc[0]
            lo, hi = r["change"] - r["ci_low"], r["ci_high"] - r["change"]
            err = None if np.isnan(lo) else [[lo], [hi]]
            ax.barh(y, r["change"], xerr=err, color=colors[str(pol)], edgecolor="black",
                    linewidth=0.5, capsize=3, height=0.7)
            ci = "" if err is None else f" [{r['ci_low']:+.1f}, {r['ci_high']:+.1f}]"
            ax.annotate(f"{r['change']:+.1f}{ci}", (0.0, y - 0.36), xytext=(4, 0),
                        textcoords="offset points", xycoords=("axes fraction", "data"),
                        va="bottom", fontsize=7.5, color="0.2")  # above the bar
            labels.append(f"{pol}" if len(others) == 1 else f"{pol} · {cond}")
            y += 1
        y += 0.5 if len(others) > 1 else 0
    ax.set_yticks(np.arange(len(labels)) if len(others) == 1 else _grouped_ticks(
        changes, policies, others))
    ax.set_yticklabels(labels, fontsize=8)
    ax.invert_yaxis()
    ax.axvline(0.0, color="black", lw=0.8)
    lo, hi = ax.get_xlim()
    ax.set_xlim(min(lo, -1.0), max(hi, 1.0))  # no change at all: +-1 point, not +-0.04
    ax.set_xlabel("change in TSR (percentage points)")
    ax.grid(axis="x", alpha=0.3)


def _grouped_ticks(changes: pd.DataFrame, policies: list, others: list) -> list[float]:
    ticks, y = [], 0.0
    for cond in others:
        for pol in policies:
            if ((changes["policy"] == pol) & (changes["condition"] == cond)).any():
                ticks.append(y)
                y += 1
        y += 0.5
    return ticks
