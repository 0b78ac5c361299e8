"""Uncertainty over training seeds: a learned policy is a distribution over training runs.

A learned row of a run is trained with several seeds and every seed's policy plays the same
test episodes (common random numbers), so its episodes form blocks ``(train_seed, seed)`` and
its outcomes a training seed x episode matrix with shared episodes (``metrics.crossed``).
What is reported (docs/metrics.md, "Training seeds"):

- ``tsr_iqm``: the interquartile mean (Agarwal et al., 2021) of the blocks' TSRs;
- ``tsr_ci_low`` / ``tsr_ci_high``, ``return_ci_low`` / ``return_ci_high``: the crossed 95%
  intervals of the TSR and the return (training seeds and shared episodes together);
- the training seeds' agreement: ``tsr_train_std`` and the min, max and spread (max - min)
  over training seeds of each seed's TSR and return;
- ``probability_of_improvement``: P(X > Y) + P(X = Y) / 2 over paired blocks;
- paired differences from a baseline with crossed intervals and p-values, exact McNemar
  p-values for paired successes at small n, and Holm's correction over a family of claims.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd
from scipy import stats

from .crossed import crossed_interval, difference_matrix, episode_matrix

#: The per-episode columns with training-seed statistics: name -> episode column.
SEED_COLUMNS = {"tsr": "success", "return": "return_"}
#: Where a value's interval is clipped: a TSR lies in [0, 1], a TSR difference in [-1, 1].
BOUNDS = {"tsr": (0.0, 1.0), "return": None}
DIFF_BOUNDS = {"tsr": (-1.0, 1.0), "return": None}


def iqm(x: Sequence[float]) -> float:
    """Interquartile mean: the mean of the middle 50% (``scipy.stats.trim_mean(x, 0.25)``)."""
    a = np.asarray(x, dtype=float)
    return float(stats.trim_mean(a, 0.25)) if len(a) else math.nan


def probability_of_improvement(x: Sequence[float], y: Sequence[float]) -> float:
    """P(X > Y) + P(X = Y) / 2 over all pairs of ``x`` and ``y`` values (the Mann-Whitney
    statistic divided by ``len(x) * len(y)``; Agarwal et al., 2021)."""
    a, b = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if not len(a) or not len(b):
        return math.nan
    greater = (a[:, None] > b[None, :]).sum()
    equal = (a[:, None] == b[None, :]).sum()
    return float((greater + 0.5 * equal) / (len(a) * len(b)))


def mcnemar_exact(a: Sequence[bool], b: Sequence[bool]) -> float:
    """Two-sided exact McNemar p-value of paired binary outcomes (a binomial test of the
    discordant pairs against 1/2); 1.0 when no pair is discordant."""
    a, b = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    only_a = int((a & ~b).sum())
    only_b = int((~a & b).sum())
    n = only_a + only_b
    if n == 0:
        return 1.0
    return float(stats.binomtest(only_a, n, 0.5).pvalue)


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm-Bonferroni adjusted p-values (same order as given; NaN stays NaN and is not
    counted in the family)."""
    p = np.asarray(pvalues, dtype=float)
    idx = [i for i in np.argsort(p, kind="stable") if not math.isnan(p[i])]
    m = len(idx)
    out = [math.nan] * len(p)
    running = 0.0
    for rank, i in enumerate(idx):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = float(running)
    return out


def block_tsr(episodes: pd.DataFrame) -> pd.Series:
    """TSR of each ``(train_seed, seed)`` block of one policy and condition."""
    return episodes.groupby(["train_seed", "seed"], sort=True)["success"].mean()


def seed_statistics(g: pd.DataFrame) -> dict[str, float]:
    """The training-seed columns of one learned (policy, condition) group of episodes."""
    out: dict[str, float] = {"n_train_seeds": int(g["train_seed"].nunique())}
    for name, col in SEED_COLUMNS.items():
        pooled = g.groupby("train_seed", sort=True)[col].mean().to_numpy(dtype=float)
        ci = crossed_interval(episode_matrix(g, col).to_numpy(), bounds=BOUNDS[name])
        if name == "tsr":
            out["tsr_train_std"] = float(pooled.std(ddof=1)) if len(pooled) > 1 else 0.0
            out["tsr_iqm"] = iqm(block_tsr(g).to_numpy())
        out.update({f"{name}_ci_low": ci["low"], f"{name}_ci_high": ci["high"],
                    f"{name}_train_min": float(pooled.min()),
                    f"{name}_train_max": float(pooled.max()),
                    f"{name}_train_spread": float(np.ptp(pooled))})
    return out


def improvement_over(learned: pd.DataFrame, baseline: pd.DataFrame) -> dict[str, object]:
    """How a learned policy compares with a baseline on the same episodes.

    ``prob_improvement``: the share of paired ``(train_seed, seed)`` blocks where the learned
    TSR is above the baseline's on the same test seed (ties count half). For ``m`` in ``tsr``
    and ``return``: ``m_diff``, the mean paired difference (over training seeds and shared
    episodes), ``m_diff_train_std`` the spread over training seeds of each seed's paired
    difference, ``m_diff_ci_low`` / ``_high`` its crossed 95% interval and ``p_m`` the crossed
    paired test (``metrics.crossed``: NaN where the difference is the same on every episode).
    ``p_mcnemar``: the exact McNemar p-value of each training seed's paired successes (a
    list, one per seed).
    """
    out: dict[str, object] = {}
    for name, col in SEED_COLUMNS.items():
        d = difference_matrix(learned, baseline, col)
        per_seed = d.mean(axis=1).to_numpy()
        ci = crossed_interval(d.to_numpy(), bounds=DIFF_BOUNDS[name])
        out.update({f"{name}_diff": ci["mean"],
                    f"{name}_diff_train_std": (float(per_seed.std(ddof=1))
                                               if len(per_seed) > 1 else 0.0),
                    f"{name}_diff_ci_low": ci["low"], f"{name}_diff_ci_high": ci["high"],
                    f"p_{name}": ci["p"]})
    key = ["seed", "episode", "robot"]
    base = baseline.set_index(key)["success"].astype(bool)
    mcnemar = []
    for _ts, sub in learned.groupby("train_seed", sort=True):
        s = sub.set_index(key)["success"].astype(bool)
        common = s.index.intersection(base.index)
        mcnemar.append(mcnemar_exact(s.loc[common].to_numpy(), base.loc[common].to_numpy()))
    blocks = block_tsr(learned)
    xs = blocks.to_numpy()
    ys = (baseline.groupby("seed")["success"].mean()
          .reindex(blocks.index.get_level_values("seed")).to_numpy())
    out["prob_improvement"] = (float(np.mean((xs > ys) + 0.5 * (xs == ys)))
                               if len(xs) else math.nan)
    out["p_mcnemar"] = mcnemar
    return out
