"""The tables and the figure of the latency-aware fleet study (``fleet_latency_aware``), from
its robot-episode rows: the methods averaged over train seeds, RARRL+lat minus RARRL paired on
the same episodes, and grouped bars per setting and condition."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib as mpl
import numpy as np
import pandas as pd

from ..metrics import paired_difference, summarize_group
from ..report import format_pm, significance_mark, write_table
from ..report.figures.style import new_grid, save
from ..report.labels import paper_name

PAPER = "RARRL"
AWARE = "RARRL+lat"
MIX = "mix"  # suffix of the policies trained on a mixture of latency levels
#: Columns of ``summary_table`` averaged over train seeds.
SUMMARY_METRICS = ("tsr", "time_s", "tokens", "llm_wait_s", "wait_p95_s", "throughput_per_h",
                   "utilization", "return", "ri", "el")
#: (column of the paired table, episode column) of ``paired_table``.
PAIRED_METRICS = (("tsr", "success"), ("return", "return_"), ("time_s", "time_s"),
                  ("tokens", "tokens"), ("llm_wait_s", "llm_wait_s"), ("ri", "ri"))


def summary_table(ep: pd.DataFrame) -> pd.DataFrame:
    """One row per (setting, condition, policy): metrics averaged over train seeds (RARRL
    rows: ``*_std`` = std over train seeds)."""
    rows = []
    keys = ["setting", "condition", "policy"]
    for key, g in ep.groupby(keys, sort=False):
        per = []
        for ts, gs in g.groupby("train_seed", sort=True):
            r = summarize_group(gs)
            r["train_seed"] = ts
            per.append(r)
        df = pd.DataFrame(per)
        row = dict(zip(keys, key, strict=True))
        row["robots"] = int(g["robots_n"].iloc[0])
        row["slots"] = int(g["slots"].iloc[0])
        row["params"] = g["params"].iloc[0]
        row["n_train_seeds"] = int((df["train_seed"] >= 0).sum())
        for m in SUMMARY_METRICS:
            if m in df:
                row[m] = float(df[m].mean())
                row[f"{m}_std"] = float(df[m].std(ddof=1)) if len(df) > 1 else math.nan
        row["n_episodes"] = int(df["n_episodes"].sum())
        rows.append(row)
    return pd.DataFrame(rows)


def paired_table(ep: pd.DataFrame) -> pd.DataFrame:
    """RARRL+lat minus RARRL (each trained the same way) on the same test episodes and train
    seeds."""
    rows = []
    key = ["train_seed", "seed", "episode", "robot"]
    for (setting, cond), g in ep.groupby(["setting", "condition"], sort=False):
        for pol in [p for p in dict.fromkeys(g["policy"]) if p.startswith(AWARE)]:
            ref = f"{PAPER} ({MIX})" if f"({MIX}" in pol else PAPER
            a = g[g["policy"] == ref].set_index(key)
            b = g[g["policy"] == pol].set_index(key)
            common = a.index.intersection(b.index)
            row = {"setting": setting, "condition": cond, "policy": pol, "reference": ref,
                   "n": len(common)}
            for col, src in PAIRED_METRICS:
                d = paired_difference(b.loc[common, src].astype(float).to_numpy(),
                                      a.loc[common, src].astype(float).to_numpy())
                row[f"d_{col}"], row[f"d_{col}_se"], row[f"p_{col}"] = d["diff"], d["diff_se"], d["p"]
            rows.append(row)
    return pd.DataFrame(rows)


def _summary_shown(tab: pd.DataFrame) -> pd.DataFrame:
    def pmc(r: pd.Series, m: str, scale: float = 1.0, dec: int = 1) -> str:
        s = r.get(f"{m}_std")
        return format_pm(r[m], s if r["n_train_seeds"] > 1 else None, scale=scale, decimals=dec)

    return pd.DataFrame([{
        "setting": r["setting"], "condition": r["condition"],
        "Method": paper_name(r["policy"]) + (f" ({r['params']})" if r["params"] else ""),
        "TSR (%)": pmc(r, "tsr", 100), "Time (s)": pmc(r, "time_s"), "Tokens": pmc(r, "tokens", dec=0),
        "Queue wait (s)": pmc(r, "llm_wait_s", dec=2), "Wait p95 (s)": pmc(r, "wait_p95_s", dec=2),
        "Throughput (/h)": pmc(r, "throughput_per_h", dec=0), "Return": pmc(r, "return", dec=3),
        "RI": pmc(r, "ri", dec=2),
    } for _, r in tab.iterrows()])


def _paired_shown(pair: pd.DataFrame) -> pd.DataFrame:
    def d(r: pd.Series, m: str, scale: float = 1.0, dec: int = 1) -> str:
        return format_pm(r[f"d_{m}"], r[f"d_{m}_se"], scale=scale, decimals=dec,
                         mark=significance_mark(r[f"p_{m}"]))

    return pd.DataFrame([{
        "setting": r["setting"], "condition": r["condition"], "policy": r["policy"],
        "ΔTSR (pp)": d(r, "tsr", 100), "ΔReturn": d(r, "return", dec=3),
        "ΔTime (s)": d(r, "time_s", dec=2), "ΔTokens": d(r, "tokens", dec=0),
        "ΔQueue wait (s)": d(r, "llm_wait_s", dec=2), "n": int(r["n"]),
    } for _, r in pair.iterrows()])


def write_tables(ep: pd.DataFrame, sizes: dict[str, Any], out: Path) -> tuple[list[str], pd.DataFrame]:
    """``latency_aware`` and ``latency_aware_paired`` (CSV and Markdown); the Markdown blocks
    and the summary table. ``sizes``: test, validation, steps, train_seeds (for the legend)."""
    tab, pair = summary_table(ep), paired_table(ep)
    sections = [write_table(
        tab, out, "latency_aware", shown=_summary_shown(tab),
        title="Latency-aware observation under endpoint contention",
        legend=(f"{sizes['test']}, the same episodes for every "
                f"method. RARRL / RARRL+lat: fleet PPO ({sizes['steps']:,} steps, train seeds "
                f"{', '.join(map(str, sizes['train_seeds']))}), paper observation / + recent LLM latency and queue "
                "wait; mean ± std over train seeds. Heuristic tuned on validation seeds "
                f"({sizes['validation']}) by return. Queue wait: per robot-episode; wait p95: over "
                "the episode's calls; throughput: successes per hour of fleet makespan. "
                "'ref as shipped': the latency features divided by the scenario's "
                "observation.latency_ref_s; 'ref fixed': by the training world's mean (the same "
                "world at the default 0.82 s)."))]
    sections.append(write_table(
        pair, out, "latency_aware_paired", shown=_paired_shown(pair),
        title="RARRL+lat minus RARRL (trained alike), paired on the same test episodes and train seeds",
        legend="± SE over robot-episodes; `*` p < 0.05, `**` p < 0.01 (paired t-test)."))
    return sections, tab


def notes(quick: bool) -> list[str]:
    out = [
        "The latency features are `min(x / ref, 10) / 10` with `ref = latency_ref_s`, which the "
        "scenario builder sets to the latency model's mean *after* `inflation` (and after a "
        "changed `mean_s`): the features are then blind to a uniformly slower provider. The "
        "`ref fixed` rows rebuild the world with `latency_ref_s` = the training world's mean.",
        "Each robot observes only its own last calls: a robot that has not thought lately sees "
        "stale waits, not the queue it would join now.",
    ]
    if quick:
        out.append("--quick: smoke-test sizes; the policies are barely trained, numbers are not meaningful")
    return out


def figure(tab: pd.DataFrame, path: Path) -> Path:
    """Grouped bars per setting x condition: TSR, queue wait per episode, throughput."""
    groups = list(dict.fromkeys(zip(tab["setting"], tab["condition"], strict=True)))
    pols = list(dict.fromkeys(tab["policy"]))
    order = ["never", "always", "heuristic", PAPER, AWARE, f"{AWARE} (ref as shipped)",
             f"{AWARE} (ref fixed)", f"{PAPER} ({MIX})", f"{AWARE} ({MIX}, ref fixed)"]
    pols = [p for p in order if p in pols] + [p for p in pols if p not in order]
    metrics = (("tsr", "TSR (%)", 100.0), ("llm_wait_s", "queue wait per robot-episode (s)", 1.0),
               ("throughput_per_h", "throughput (tasks / h)", 1.0))
    fig, axes = new_grid(4.6 * len(metrics) + 2.0, 4.4, ncols=len(metrics))
    colors = {p: mpl.colormaps["tab10"].colors[k % 10] for k, p in enumerate(pols)}
    width = 0.85 / max(1, max(len(set(tab[(tab["setting"] == sg) & (tab["condition"] == cd)]["policy"]))
                              for sg, cd in groups))
    seen: set[str] = set()
    for ax, (m, label, scale) in zip(axes[0], metrics, strict=True):
        for gi, (sg, cd) in enumerate(groups):
            g = tab[(tab["setting"] == sg) & (tab["condition"] == cd)]
            present = [p for p in pols if p in set(g["policy"])]
            for k, pol in enumerate(present):
                r = g[g["policy"] == pol].iloc[0]
                v = float(r[m]) * scale if np.isfinite(r[m]) else 0.0
                e = r.get(f"{m}_std", np.nan)
                e = float(e) * scale if np.isfinite(e) else None
                ax.bar(gi + (k - (len(present) - 1) / 2) * width, v, width, yerr=e, capsize=2,
                       color=colors[pol], label=None if pol in seen else paper_name(pol))
                seen.add(pol)
        ax.set_xticks(range(len(groups)))
        ax.set_xticklabels([f"{sg.replace(' robots / ', ' r / ').replace(' slots', ' s').replace(' slot', ' s')}"
                            f"\n{cd}" for sg, cd in groups], fontsize=8)
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
    handles, labels = axes[0][0].get_legend_handles_labels()
    axes[0][-1].legend(handles, labels, fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0),
                       frameon=False)
    fig.suptitle("Latency-aware (RARRL+lat) vs paper observation (RARRL) under endpoint contention "
                 "(r: robots, s: slots; error bars: std over train seeds)", fontsize=9)
    return save(fig, path)
