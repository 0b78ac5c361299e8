"""A run's summary rows (DESIGN.md 6; docs/metrics.md defines each column exactly):
statistics over episodes, paired t-tests against the reference policy on common random
numbers, and, for learned policies trained with several seeds, the statistics over training
seeds of ``metrics.training_seeds``.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy import stats

from .crossed import crossed_interval, difference_matrix
from .training_seeds import seed_statistics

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
    if "train_seed" in g and (g["train_seed"] >= 0).any():  # a learned policy's training seeds
        row.update(seed_statistics(g))
    if g["shock_time_s"].notna().any():
        row["ri_before_shock"] = float(g["ri_before_shock"].mean())
        row["ri_after_shock"] = float(g["ri_after_shock"].mean())
        row["rate_before_shock"] = float(g["ri_before_shock"].sum() / max(1, g["steps_before_shock"].sum()))
        row["rate_after_shock"] = float(g["ri_after_shock"].sum() / max(1, g["steps_after_shock"].sum()))
        row["shocked_episodes"] = int(g["shock_time_s"].notna().sum())
    return row


def _per_episode(g: pd.DataFrame, key: list[str]) -> pd.DataFrame:
    """The paired columns by episode; a policy trained with several seeds gives the mean over
    its training seeds of each episode (where the row or the reference has several training
    seeds, the test runs on the training seed x episode matrix instead)."""
    cols = list(PAIRED.values())
    if "train_seed" in g and g["train_seed"].nunique() > 1:
        return g.groupby(key)[cols].mean().sort_index()
    return g.set_index(key)[cols].sort_index()


def summarize(episodes: pd.DataFrame, reference: str, params: dict[tuple[str, str], str] | None = None) -> pd.DataFrame:
    """One row per (policy, condition), with paired t-tests against ``reference``."""
    key = ["seed", "episode", "robot"]
    rows = []
    order = list(dict.fromkeys(episodes["policy"]))
    conds = list(dict.fromkeys(episodes["condition"]))
    for cond in conds:
        ec = episodes[episodes["condition"] == cond]
        ref_g = ec[ec["policy"] == reference]
        ref = _per_episode(ref_g, key)
        for pol in order:
            g = ec[ec["policy"] == pol]
            if g.empty:
                continue
            row = {"policy": pol, "condition": cond,
                   "params": (params or {}).get((pol, cond), "")}
            row.update(summarize_group(g))
            gi = _per_episode(g, key)
            common = gi.index.intersection(ref.index)
            crossed = "train_seed" in g and max(g["train_seed"].nunique(),
                                                ref_g["train_seed"].nunique()) > 1
            for name, col in PAIRED.items():
                if pol == reference or len(common) < 2:
                    row[f"p_{name}"] = math.nan
                elif crossed:  # training seeds x shared episodes (metrics.crossed)
                    d = difference_matrix(g, ref_g, col).to_numpy()
                    row[f"p_{name}"] = crossed_interval(d)["p"]
                else:
                    row[f"p_{name}"] = paired_pvalue(gi.loc[common, col].to_numpy(dtype=float),
                                                     ref.loc[common, col].to_numpy(dtype=float))
            row["reference"] = reference
            rows.append(row)
    return pd.DataFrame(rows)
