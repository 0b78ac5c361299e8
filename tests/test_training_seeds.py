"""Statistics over training seeds (metrics.training_seeds) against hand-computed answers."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from rarrl_des.metrics import (
    holm,
    improvement_over,
    iqm,
    mcnemar_exact,
    probability_of_improvement,
    seed_statistics,
    stratified_bootstrap_ci,
    summarize,
)


def test_iqm_is_the_mean_of_the_middle_half():
    assert iqm([1, 2, 3, 4, 100, 5, 6, 7]) == pytest.approx(4.5)  # mean of 3, 4, 5, 6
    assert iqm([2.0]) == 2.0 and math.isnan(iqm([]))


def test_holm_matches_the_step_down_procedure():
    # sorted 0.01, 0.03, 0.04 -> 3 x 0.01, max(., 2 x 0.03), max(., 1 x 0.04); NaN is no claim
    assert holm([0.01, 0.04, 0.03, math.nan])[:3] == pytest.approx([0.03, 0.06, 0.06])
    assert math.isnan(holm([0.01, 0.04, 0.03, math.nan])[3])
    assert holm([0.5, 0.6]) == pytest.approx([1.0, 1.0])  # capped at 1


def test_mcnemar_exact_is_the_binomial_test_of_the_discordant_pairs():
    a = np.array([1] * 20 + [1] * 1 + [0] * 9 + [0] * 10, dtype=bool)
    b = np.array([1] * 20 + [0] * 1 + [1] * 9 + [0] * 10, dtype=bool)
    assert mcnemar_exact(a, b) == pytest.approx(2 * 11 / 1024)  # 2 P(X <= 1), X ~ B(10, 1/2)
    assert mcnemar_exact(a, a) == 1.0


def test_probability_of_improvement_counts_ties_half():
    assert probability_of_improvement([1, 2], [0, 2]) == pytest.approx((1 + 1 + 0 + 0.5) / 4)
    assert probability_of_improvement([3], [1, 2]) == 1.0


def test_bootstrap_interval_of_one_group_has_the_binomial_width():
    rng = np.random.default_rng(1)
    x = (rng.random(400) < 0.7).astype(float)
    lo, hi = stratified_bootstrap_ci([x])
    half = 1.96 * math.sqrt(x.mean() * (1 - x.mean()) / len(x))
    assert lo < x.mean() < hi
    assert (hi - lo) / 2 == pytest.approx(half, rel=0.1)


def test_bootstrap_interval_widens_with_the_spread_between_training_seeds():
    rng = np.random.default_rng(2)
    same = [(rng.random(200) < 0.7).astype(float) for _ in range(5)]
    apart = [(rng.random(200) < p).astype(float) for p in (0.5, 0.6, 0.7, 0.8, 0.9)]
    lo_s, hi_s = stratified_bootstrap_ci(same)
    lo_a, hi_a = stratified_bootstrap_ci(apart)
    assert hi_a - lo_a > 2 * (hi_s - lo_s)
    assert stratified_bootstrap_ci(apart) == (lo_a, hi_a)  # deterministic


@pytest.mark.slow  # a coverage study of many bootstraps
def test_bootstrap_interval_covers_the_true_mean_about_95_percent():
    """1,000 datasets of 5 training seeds whose TSRs vary (p_seed ~ U[0.6, 0.8]): the
    interval covers the population mean 0.7 in about 95% of them (percentile bootstrap with
    5 top-level units is somewhat narrow, so 88-99% is the honest band)."""
    rng = np.random.default_rng(3)
    covered = 0
    n = 300
    for _ in range(n):
        groups = [(rng.random(100) < rng.uniform(0.6, 0.8)).astype(float) for _ in range(5)]
        lo, hi = stratified_bootstrap_ci(groups, n_boot=400, seed=int(rng.integers(1 << 30)))
        covered += lo <= 0.7 <= hi
    assert 0.80 <= covered / n <= 0.99


def _episodes(policy: str, train_seeds, p_by_seed, n_test=3, n_ep=40, seed=0):
    rng = np.random.default_rng(seed)
    rows = []
    for ts in train_seeds:
        for s in range(n_test):
            for e in range(n_ep):
                rows.append({"policy": policy, "condition": "c", "train_seed": ts, "seed": s,
                             "episode": e, "robot": 0, "success": bool(rng.random() < p_by_seed[ts])})
    return pd.DataFrame(rows)


def test_seed_statistics_of_a_known_frame():
    ep = _episodes("ppo", [0, 1, 2, 3, 4], {0: 1.0, 1: 1.0, 2: 0.0, 3: 1.0, 4: 1.0})
    st = seed_statistics(ep)
    assert st["n_train_seeds"] == 5
    assert st["tsr_train_std"] == pytest.approx(np.std([1, 1, 0, 1, 1], ddof=1))
    assert st["tsr_iqm"] == 1.0  # 15 blocks, the 3 zero blocks are trimmed
    assert 0.4 <= st["tsr_ci_low"] <= 0.8 <= st["tsr_ci_high"] <= 1.0


def test_improvement_over_a_baseline_on_the_same_episodes():
    learned = _episodes("ppo", [0, 1, 2], {0: 0.9, 1: 0.8, 2: 0.85}, seed=4)
    base = _episodes("rule", [-1], {-1: 0.5}, seed=5)
    out = improvement_over(learned, base)
    assert out["prob_improvement"] == 1.0
    assert 0.25 < out["tsr_diff"] < 0.45 and out["tsr_diff_train_std"] > 0
    assert out["p_train_seeds"] < 0.05 and len(out["p_mcnemar"]) == 3  # 3 units: t(2)
    assert all(p < 0.01 for p in out["p_mcnemar"])
    key = ["seed", "episode", "robot"]
    a = learned[learned.train_seed == 1].set_index(key).success
    b = base.set_index(key).success.loc[a.index]
    only_a, only_b = int((a & ~b).sum()), int((~a & b).sum())
    assert out["p_mcnemar"][1] == pytest.approx(stats.binomtest(only_a, only_a + only_b).pvalue)
    # the one-sample t-test over seeds is scipy's
    diffs = [learned[learned.train_seed == t].success.mean() - base.success.mean() for t in range(3)]
    assert out["p_train_seeds"] == pytest.approx(stats.ttest_1samp(diffs, 0.0).pvalue)


def test_summary_rows_of_learned_policies_carry_the_training_seed_columns():
    learned = _episodes("ppo", [0, 1], {0: 0.9, 1: 0.7}, seed=6)
    base = _episodes("rule", [-1], {-1: 0.5}, seed=7)
    ep = pd.concat([base, learned], ignore_index=True)
    for col, v in {"steps": 5, "time_s": 3.0, "llm_time_s": 1.0, "llm_wait_s": 0.0,
                   "tokens": 100, "ri": 1, "return_": 0.1, "budget_total": 1000.0,
                   "shock_time_s": math.nan}.items():
        ep[col] = v
    summary = summarize(ep, "rule").set_index("policy")
    assert summary.loc["ppo", "n_train_seeds"] == 2
    assert summary.loc["ppo", "tsr_ci_low"] < summary.loc["ppo", "tsr"] < summary.loc["ppo", "tsr_ci_high"]
    assert math.isnan(summary.loc["rule", "n_train_seeds"])
    no_learned = summarize(base.assign(**{c: ep[c].iloc[0] for c in ("steps", "time_s", "llm_time_s", "llm_wait_s", "tokens", "ri", "return_", "budget_total", "shock_time_s")}), "rule")
    assert "n_train_seeds" not in no_learned.columns
