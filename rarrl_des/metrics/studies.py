"""What the studies report besides the summary: spreads over seeds (``per_seed``) and paired
differences between any two selections of the same episodes (``paired_diff``; crossed over
training seeds where a side has several)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Union

import numpy as np
import pandas as pd

from .crossed import crossed_interval, difference_matrix
from .summary import episode_re, paired_difference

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
    common random numbers). Where a side has several training seeds (a learned policy plays
    each episode once per seed), the difference is the crossed one of ``metrics.crossed``
    over training seeds and the shared episodes: ``diff`` its mean, ``diff_se`` and ``p`` its
    standard error and paired test, ``n`` the episodes."""
    key = ["seed", "episode", "robot"]

    def pick(sel: dict[str, str]) -> pd.DataFrame:
        m = np.ones(len(episodes), dtype=bool)
        for k, v in sel.items():
            m &= (episodes[k] == v).to_numpy()
        return episodes[m]

    ea, eb = pick(a), pick(b)
    if "train_seed" in episodes and max(ea["train_seed"].nunique(), eb["train_seed"].nunique()) > 1:
        d = difference_matrix(eb, ea, col)
        ci = crossed_interval(d.to_numpy())
        return {"diff": ci["mean"], "diff_se": ci["se"], "p": ci["p"], "n": d.shape[1]}
    xa = ea.groupby(key, sort=True)[col].mean().astype(float)
    xb = eb.groupby(key, sort=True)[col].mean().astype(float)
    common = xa.index.intersection(xb.index)
    return paired_difference(xb.loc[common].to_numpy(), xa.loc[common].to_numpy())
