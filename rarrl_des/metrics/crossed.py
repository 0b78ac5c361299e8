"""Crossed intervals: uncertainty over training seeds and test episodes together.

Every training seed of a learned row plays the *same* test episodes, so its outcomes form a
matrix ``Y[s, e]`` (training seed ``s``, test episode ``e`` = (test seed, episode)) whose
episodes are shared: the luck of an episode counts under every seed. The mean of ``Y`` then
has the variance of a two-way crossed design (seed effect ``a_s``, episode effect ``b_e``,
noise),

    var(mean) = sigma_a^2 / S + sigma_b^2 / E + sigma^2 / (S E),

estimated without bias by ``(MS_seeds + MS_episodes - MS_residual) / (S E)`` from the two-way
mean squares (floored at the larger one-way term, ``var(row means) / S`` or ``var(column
means) / E``), with a t quantile at Satterthwaite's degrees of freedom. Resampling the
episodes separately inside each seed (the stratified bootstrap this replaces) treats one
episode as ``S`` independent draws and is too narrow; the crossed (pigeonhole) bootstrap,
seeds and episodes drawn jointly, covers too little at 5 seeds (docs/decisions.md D68).

A learned - baseline difference is the same matrix: ``D[s, e] = Y_learned[s, e] -
y_baseline[e]``; its interval and the two-sided p-value of "mean = 0" are the paired test.

``episodes_for_paired_difference``: the power calculation of docs/metrics.md.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy import stats

#: The unit of an episode: (test seed, episode); a fleet's robots are averaged in it.
EPISODE = ["seed", "episode"]


def episode_matrix(g: pd.DataFrame, col: str) -> pd.DataFrame:
    """``col`` of one (policy, condition) group as a training seed x episode matrix (rows
    sorted by ``train_seed``, columns by (seed, episode)); a fleet's robots are averaged per
    episode, and episodes that some training seed lacks are dropped."""
    y = g.assign(_v=g[col].astype(float)).groupby(["train_seed"] + EPISODE)["_v"].mean()
    return y.unstack(EPISODE).sort_index().dropna(axis=1)


def difference_matrix(learned: pd.DataFrame, baseline: pd.DataFrame, col: str) -> pd.DataFrame:
    """``learned - baseline`` of ``col`` on the episodes both played. A side with one training
    seed (a baseline) has one value per episode, subtracted from every row of the other; two
    sides with the same training seeds (two learned variants) pair row by row; otherwise the
    side with fewer seeds is averaged over them per episode."""
    y, b = episode_matrix(learned, col), episode_matrix(baseline, col)
    common = y.columns.intersection(b.columns)
    y, b = y[common], b[common]
    if len(y) > 1 and y.index.equals(b.index):
        return y - b
    if len(b) > len(y):
        return -(b - y.mean(axis=0).to_numpy()[None, :])
    return y - b.mean(axis=0).to_numpy()[None, :]


def crossed_variance(y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Variance of the mean of ``y`` (``... x S x E``: the last two axes are training seeds
    and episodes; leading axes are independent matrices) and its Satterthwaite degrees of
    freedom, as arrays of the leading shape."""
    y = np.asarray(y, dtype=float)
    s, e = y.shape[-2:]
    r, c, m = y.mean(-1), y.mean(-2), y.mean((-2, -1))
    ms_b = s * c.var(-1, ddof=1)
    if s == 1:
        return ms_b / (s * e), np.full(m.shape, e - 1.0)
    ms_a = e * r.var(-1, ddof=1)
    resid = y - r[..., :, None] - c[..., None, :] + m[..., None, None]
    ms_r = (resid ** 2).sum((-2, -1)) / ((s - 1) * (e - 1))
    total = ms_a + ms_b - ms_r
    with np.errstate(divide="ignore", invalid="ignore"):
        df = total ** 2 / (ms_a ** 2 / (s - 1) + ms_b ** 2 / (e - 1)
                           + ms_r ** 2 / ((s - 1) * (e - 1)))
    # The floor: S E var(row means) / S = MS_seeds, S E var(column means) / E = MS_episodes.
    floor = np.maximum(ms_a, ms_b)
    df = np.where(total >= floor, df, np.where(ms_a >= ms_b, s - 1.0, e - 1.0))
    return np.maximum(total, floor) / (s * e), df


def crossed_interval(y: np.ndarray, confidence: float = 0.95,
                     bounds: tuple[float, float] | None = None) -> dict[str, float]:
    """The mean of a training seed x episode matrix, its standard error ``se``, degrees of
    freedom ``df``, ``confidence`` interval (``low``, ``high``; clipped to ``bounds`` where
    given: a rate's [0, 1]) and the two-sided p-value of "mean = 0" (``p``). A matrix with no
    variance (a constant policy, or a difference that is the same on every episode) gives the
    interval ``[mean, mean]`` and p NaN; one row gives the plain t interval over episodes."""
    y = np.asarray(y, dtype=float)
    if y.ndim != 2 or y.shape[1] < 2:
        m = float(y.mean()) if y.size else math.nan
        return {"mean": m, "se": math.nan, "df": math.nan, "low": math.nan,
                "high": math.nan, "p": math.nan}
    m = float(y.mean())
    v, df = (float(x) for x in crossed_variance(y))
    if not v > 0:
        return {"mean": m, "se": 0.0, "df": df, "low": m, "high": m, "p": math.nan}
    se = math.sqrt(v)
    q = float(stats.t.ppf(0.5 + confidence / 2.0, df))
    lo, hi = m - q * se, m + q * se
    if bounds is not None:
        lo, hi = max(lo, bounds[0]), min(hi, bounds[1])
    return {"mean": m, "se": se, "df": df, "low": lo, "high": hi,
            "p": float(2.0 * stats.t.sf(abs(m) / se, df))}


def episodes_for_paired_difference(delta: float, p_a: float, p_b: float, rho: float,
                                   alpha: float = 0.05, power: float = 0.8) -> int:
    """Episodes needed for a two-sided paired test at level ``alpha`` to detect a TSR
    difference ``delta`` with probability ``power``, where the two policies succeed with
    probabilities ``p_a`` and ``p_b`` and their paired successes correlate ``rho``:
    ``n = (z_{1-alpha/2} + z_{power})^2 var(d) / delta^2`` with ``var(d) = p_a(1-p_a) +
    p_b(1-p_b) - 2 rho sqrt(p_a(1-p_a) p_b(1-p_b))`` (docs/metrics.md, "How many episodes")."""
    va, vb = p_a * (1 - p_a), p_b * (1 - p_b)
    var_d = va + vb - 2.0 * rho * math.sqrt(va * vb)
    z = stats.norm.ppf(1 - alpha / 2) + stats.norm.ppf(power)
    return math.ceil(z ** 2 * var_d / delta ** 2)
