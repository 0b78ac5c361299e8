"""Uncertainty over training seeds: a learned policy is a distribution over training runs.

A learned row of a run is trained with several seeds and every seed's policy plays the same
test episodes (common random numbers), so its episodes form blocks ``(train_seed, seed)``.
What is reported (docs/metrics.md, "Training seeds"):

- ``tsr_iqm``: the interquartile mean (Agarwal et al., 2021) of the blocks' TSRs;
- ``tsr_ci_low`` / ``tsr_ci_high``: a 95% bootstrap interval of the TSR, stratified by
  training seed (each replicate resamples the training seeds, then the episodes within each
  resampled seed);
- ``tsr_train_std``: the spread over training seeds of their pooled TSR;
- ``probability_of_improvement``: P(X > Y) + P(X = Y) / 2 over paired blocks;
- exact McNemar p-values for paired successes at small n, and Holm's correction over a
  family of claims.

Everything is deterministic: the bootstrap draws from a fixed seed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd
from scipy import stats

#: Bootstrap replicates of ``stratified_bootstrap_ci`` (the 95% bounds move by < 0.5 pp
#: between seeds of the bootstrap at 2,000 replicates for TSRs of a few hundred episodes).
N_BOOTSTRAP = 2000
#: Seed of the bootstrap's random generator (results are identical run to run).
BOOTSTRAP_SEED = 20241217


def iqm(x: Sequence[float]) -> float:
    """Interquartile mean: the mean of the middle 50% (``scipy.stats.trim_mean(x, 0.25)``)."""
    a = np.asarray(x, dtype=float)
    return float(stats.trim_mean(a, 0.25)) if len(a) else math.nan


def stratified_bootstrap_ci(groups: Sequence[np.ndarray], confidence: float = 0.95,
                            n_boot: int = N_BOOTSTRAP, seed: int = BOOTSTRAP_SEED
                            ) -> tuple[float, float]:
    """Percentile interval of the pooled mean of ``groups`` (one array of per-episode values
    per training seed): each replicate draws the training seeds with replacement, then each
    drawn seed's values with replacement. With one group it is the plain episode bootstrap."""
    groups = [np.asarray(g, dtype=float) for g in groups if len(g)]
    if not groups:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    k = len(groups)
    sizes = np.array([len(g) for g in groups])
    means = np.empty(n_boot)
    for b in range(n_boot):
        picked = rng.integers(k, size=k)
        total = 0.0
        count = 0
        for j in picked:
            g = groups[j]
            total += g[rng.integers(sizes[j], size=sizes[j])].sum()
            count += sizes[j]
        means[b] = total / count
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(means, [alpha, 1.0 - alpha])
    return float(lo), float(hi)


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
    success_by_seed = [s.to_numpy(dtype=float) for _, s in
                       g.groupby("train_seed", sort=True)["success"]]
    pooled = np.array([s.mean() for s in success_by_seed])
    lo, hi = stratified_bootstrap_ci(success_by_seed)
    return {
        "n_train_seeds": len(success_by_seed),
        "tsr_train_std": float(pooled.std(ddof=1)) if len(pooled) > 1 else 0.0,
        "tsr_iqm": iqm(block_tsr(g).to_numpy()),
        "tsr_ci_low": lo,
        "tsr_ci_high": hi,
    }


def improvement_over(learned: pd.DataFrame, baseline: pd.DataFrame) -> dict[str, object]:
    """How a learned policy compares with a baseline on the same episodes.

    ``prob_improvement``: the share of paired ``(train_seed, seed)`` blocks where the learned
    TSR is above the baseline's on the same test seed (ties count half). ``tsr_diff``: the mean
    over training seeds of each seed's paired TSR difference, ``tsr_diff_train_std`` its spread,
    ``p_train_seeds`` the one-sample t-test of those differences (training seeds are the units:
    NaN below two seeds), ``p_mcnemar``: the exact McNemar p-value of each training seed's
    paired successes (a list, one per seed).
    """
    key = ["seed", "episode", "robot"]
    base = baseline.set_index(key)["success"].astype(bool)
    base_block = baseline.groupby("seed")["success"].mean()
    diffs, mcnemar = [], []
    for _ts, sub in learned.groupby("train_seed", sort=True):
        s = sub.set_index(key)["success"].astype(bool)
        common = s.index.intersection(base.index)
        diffs.append(float(s.loc[common].mean() - base.loc[common].mean()))
        mcnemar.append(mcnemar_exact(s.loc[common].to_numpy(), base.loc[common].to_numpy()))
    blocks = block_tsr(learned)
    xs = blocks.to_numpy()
    ys = base_block.reindex(blocks.index.get_level_values("seed")).to_numpy()
    d = np.array(diffs)
    return {
        "prob_improvement": float(np.mean((xs > ys) + 0.5 * (xs == ys))) if len(xs) else math.nan,
        "tsr_diff": float(d.mean()) if len(d) else math.nan,
        "tsr_diff_train_std": float(d.std(ddof=1)) if len(d) > 1 else 0.0,
        "p_train_seeds": (float(stats.ttest_1samp(d, 0.0).pvalue)
                          if len(d) > 1 and np.ptp(d) > 0 else math.nan),
        "p_mcnemar": mcnemar,
    }
