"""Metrics of DESIGN.md 6 from episode records (docs/metrics.md defines each exactly).

``summarize`` gives a run's summary rows (statistics over episodes, paired t-tests against the
reference); ``per_seed`` and ``paired_diff`` are what the studies report besides: spreads over
seeds, and paired differences between any two selections of the same episodes.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Union

import numpy as np
import pandas as pd
from scipy import stats

#: Per-episode columns compared with a paired t-test against the reference policy.
PAIRED = {"tsr": "success", "time_s": "time_s", "tokens": "tokens", "llm_time_s": "llm_time_s"}


def _se(x: np.ndarray) -> float:
    return float(np.std(x, ddof=1) / math.sqrt(len(x))) if len(x) > 1 else math.nan


def paired_pvalue(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sided paired t-test p-value (NaN when the differences are all equal)."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    if len(d) < 2 or np.all(d == d[0]):
        return math.nan
    return float(stats.ttest_rel(a, b).pvalue)


def episode_re(episodes: pd.DataFrame) -> np.ndarray:
    """Per-episode resource efficiency (docs/metrics.md): success / (1 + tokens / budget)."""
    success = episodes["success"].to_numpy(dtype=float)
    tokens = episodes["tokens"].to_numpy(dtype=float)
    budget = episodes["budget_total"].to_numpy(dtype=float)
    return success / (1.0 + tokens / budget)


def paired_difference(b: np.ndarray, a: np.ndarray) -> dict[str, float]:
    """``mean(b - a)`` of paired values, its standard error and the paired t-test p-value
    (NaN where there are too few pairs), and the number of pairs ``n``."""
    b, a = np.asarray(b, dtype=float), np.asarray(a, dtype=float)
    d = b - a
    return {"diff": float(d.mean()) if len(d) else math.nan, "diff_se": _se(d),
            "p": paired_pvalue(b, a), "n": len(d)}


def summarize_group(g: pd.DataFrame) -> dict:
    """Summary statistics of one (policy, condition) group of episodes."""
    success = g["success"].to_numpy(dtype=float)
    seed_tsr = g.groupby("seed")["success"].mean().to_numpy(dtype=float)
    steps = g["steps"].to_numpy(dtype=float)
    row = {
        "n_episodes": len(g),
        "n_seeds": int(g["seed"].nunique()),
        "tsr": float(success.mean()),
        "tsr_std": float(seed_tsr.std(ddof=1)) if len(seed_tsr) > 1 else 0.0,
        "tsr_se": _se(success),
    }
    for col, src in (("el", "steps"), ("time_s", "time_s"), ("llm_time_s", "llm_time_s"),
                     ("llm_wait_s", "llm_wait_s"), ("tokens", "tokens"), ("ri", "ri")):
        x = g[src].to_numpy(dtype=float)
        row[col] = float(x.mean())
        row[f"{col}_se"] = _se(x)
    row["rf"] = float(g["ri"].sum() / max(1.0, steps.sum()))
    row["re"] = float(np.mean(episode_re(g)))
    row["return"] = float(g["return_"].mean())
    if "fleet_robots" in g and g["fleet_robots"].max() > 1:
        # Fleet figures, per episode then averaged: an episode is one world of N robots.
        ep = g.groupby(["seed", "episode"]).agg(
            successes=("success", "sum"), makespan=("makespan_s", "first"),
            util=("endpoint_utilization", "first"), p50=("wait_p50_s", "first"),
            p95=("wait_p95_s", "first"))
        row["fleet_robots"] = int(g["fleet_robots"].max())
        row["throughput_per_h"] = float((3600.0 * ep["successes"] / ep["makespan"]).mean())
        row["utilization"] = float(ep["util"].mean())
        row["wait_p50_s"] = float(ep["p50"].mean())
        row["wait_p95_s"] = float(ep["p95"].mean())
    if g["shock_time_s"].notna().any():
        row["ri_before_shock"] = float(g["ri_before_shock"].mean())
        row["ri_after_shock"] = float(g["ri_after_shock"].mean())
        row["rate_before_shock"] = float(g["ri_before_shock"].sum() / max(1, g["steps_before_shock"].sum()))
        row["rate_after_shock"] = float(g["ri_after_shock"].sum() / max(1, g["steps_after_shock"].sum()))
        row["shocked_episodes"] = int(g["shock_time_s"].notna().sum())
    return row


def summarize(episodes: pd.DataFrame, reference: str, params: dict[tuple[str, str], str] | None = None) -> pd.DataFrame:
    """One row per (policy, condition), with paired t-tests against ``reference``."""
    key = ["seed", "episode", "robot"]
    rows = []
    order = list(dict.fromkeys(episodes["policy"]))
    conds = list(dict.fromkeys(episodes["condition"]))
    for cond in conds:
        ec = episodes[episodes["condition"] == cond]
        ref = ec[ec["policy"] == reference].set_index(key).sort_index()
        for pol in order:
            g = ec[ec["policy"] == pol]
            if g.empty:
                continue
            row = {"policy": pol, "condition": cond,
                   "params": (params or {}).get((pol, cond), "")}
            row.update(summarize_group(g))
            gi = g.set_index(key).sort_index()
            common = gi.index.intersection(ref.index)
            for name, col in PAIRED.items():
                if pol == reference or len(common) < 2:
                    row[f"p_{name}"] = math.nan
                else:
                    row[f"p_{name}"] = paired_pvalue(gi.loc[common, col].to_numpy(dtype=float),
                                                     ref.loc[common, col].to_numpy(dtype=float))
            row["reference"] = reference
            rows.append(row)
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------------------------
# Statistics the studies report besides the summary

#: A per-episode quantity: an episode column, or a function of the episodes frame.
EpisodeMetric = Union[str, Callable[[pd.DataFrame], np.ndarray]]

#: What ``per_seed`` aggregates by default: name -> episode column (or function).
SEED_METRICS: dict[str, EpisodeMetric] = {
    "tsr": "success", "el": "steps", "re": episode_re, "ri": "ri", "tokens": "tokens",
    "time_s": "time_s", "llm_time_s": "llm_time_s",
}


def per_seed(episodes: pd.DataFrame, by: Sequence[str] = ("policy", "condition"),
             metrics: dict[str, EpisodeMetric] | None = None) -> pd.DataFrame:
    """Mean and std over seeds of each metric's per-seed mean: columns ``m`` and ``m_std``
    (std 0 for one seed), and ``n_seeds``, one row per ``by`` group in order of appearance.

    ``rf`` is the pooled per-step reasoning rate of each seed (``sum ri / sum steps``).
    """
    metrics = metrics or SEED_METRICS
    ep = episodes.copy()
    cols = {}
    for name, src in metrics.items():
        ep[f"_{name}"] = src(ep) if callable(src) else ep[src].astype(float)
        cols[name] = f"_{name}"
    g = ep.groupby(list(by) + ["seed"], sort=False)
    seed_df = g[list(cols.values())].mean()
    seed_df["_rf"] = g["ri"].sum() / g["steps"].sum().clip(lower=1)
    seed_df = seed_df.reset_index()
    out = []
    for key, sub in seed_df.groupby(list(by), sort=False):
        key = key if isinstance(key, tuple) else (key,)
        row = dict(zip(by, key, strict=True))
        row["n_seeds"] = len(sub)
        for name in list(metrics) + ["rf"]:
            x = sub[f"_{name}"].to_numpy(dtype=float)
            row[name] = float(x.mean())
            row[f"{name}_std"] = float(x.std(ddof=1)) if len(x) > 1 else 0.0
        out.append(row)
    return pd.DataFrame(out)


def paired_diff(episodes: pd.DataFrame, col: str, a: dict[str, str], b: dict[str, str]) -> dict[str, float]:
    """``paired_difference`` of ``col`` between the episodes selected by ``b`` and by ``a``
    (each a mapping column -> value), on the episodes both have (same seed, episode and robot:
    common random numbers)."""
    key = ["seed", "episode", "robot"]

    def pick(sel: dict[str, str]) -> pd.Series:
        m = np.ones(len(episodes), dtype=bool)
        for k, v in sel.items():
            m &= (episodes[k] == v).to_numpy()
        return episodes[m].set_index(key)[col].astype(float)

    xa, xb = pick(a), pick(b)
    common = xa.index.intersection(xb.index)
    return paired_difference(xb.loc[common].to_numpy(), xa.loc[common].to_numpy())
