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
    summarize,
)
from rarrl_des.metrics.crossed import crossed_interval, difference_matrix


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


def _episodes(policy: str, train_seeds, p_by_seed, n_test=3, n_ep=40, seed=0):
    rng = np.random.default_rng(seed)
    rows = []
    for ts in train_seeds:
        for s in range(n_test):
            for e in range(n_ep):
                rows.append({"policy": policy, "condition": "c", "train_seed": ts, "seed": s,
                             "episode": e, "robot": 0, "success": bool(rng.random() < p_by_seed[ts]),
                             "return_": float(rng.normal())})
    return pd.DataFrame(rows)


def test_seed_statistics_of_a_known_frame():
    ep = _episodes("ppo", [0, 1, 2, 3, 4], {0: 1.0, 1: 1.0, 2: 0.0, 3: 1.0, 4: 1.0})
    st = seed_statistics(ep)
    assert st["n_train_seeds"] == 5
    assert st["tsr_train_std"] == pytest.approx(np.std([1, 1, 0, 1, 1], ddof=1))
    assert st["tsr_iqm"] == 1.0  # 15 blocks, the 3 zero blocks are trimmed
    assert (st["tsr_train_min"], st["tsr_train_max"], st["tsr_train_spread"]) == (0.0, 1.0, 1.0)
    # the crossed interval of the 5 x 120 matrix: every episode the same, the seeds apart
    y = np.array([[1.0] * 120, [1.0] * 120, [0.0] * 120, [1.0] * 120, [1.0] * 120])
    half = stats.t.ppf(0.975, 4) * np.std([1, 1, 0, 1, 1], ddof=1) / np.sqrt(5)
    assert 0.8 + half > 1.0  # clipped to the rate's range
    assert (st["tsr_ci_low"], st["tsr_ci_high"]) == pytest.approx((0.8 - half, 1.0))
    assert crossed_interval(y)["low"] == pytest.approx(0.8 - half)
    ret = ep.groupby("train_seed")["return_"].mean()
    assert st["return_train_min"] == pytest.approx(ret.min())
    assert st["return_train_spread"] == pytest.approx(ret.max() - ret.min())
    m = ep.pivot_table(index="train_seed", columns=["seed", "episode"], values="return_")
    ci = crossed_interval(m.to_numpy())
    assert (st["return_ci_low"], st["return_ci_high"]) == pytest.approx((ci["low"], ci["high"]))


def test_improvement_over_a_baseline_on_the_same_episodes():
    learned = _episodes("ppo", [0, 1, 2], {0: 0.9, 1: 0.8, 2: 0.85}, seed=4)
    base = _episodes("rule", [-1], {-1: 0.5}, seed=5)
    out = improvement_over(learned, base)
    assert out["prob_improvement"] == 1.0
    assert 0.25 < out["tsr_diff"] < 0.45 and out["tsr_diff_train_std"] > 0
    assert out["p_tsr"] < 0.01 and len(out["p_mcnemar"]) == 3
    assert all(p < 0.01 for p in out["p_mcnemar"])
    key = ["seed", "episode", "robot"]
    a = learned[learned.train_seed == 1].set_index(key).success
    b = base.set_index(key).success.loc[a.index]
    only_a, only_b = int((a & ~b).sum()), int((~a & b).sum())
    assert out["p_mcnemar"][1] == pytest.approx(stats.binomtest(only_a, only_a + only_b).pvalue)
    # the mean difference is the mean over seeds of each seed's paired difference, and the
    # paired test is the crossed one of the learned - baseline matrix
    diffs = [learned[learned.train_seed == t].success.mean() - base.success.mean() for t in range(3)]
    assert out["tsr_diff"] == pytest.approx(np.mean(diffs))
    assert out["tsr_diff_train_std"] == pytest.approx(np.std(diffs, ddof=1))
    d = (learned.pivot_table(index="train_seed", columns=["seed", "episode"], values="success")
         - base.pivot_table(index="train_seed", columns=["seed", "episode"], values="success")
         .to_numpy())
    ci = crossed_interval(d.to_numpy())
    assert (out["tsr_diff_ci_low"], out["tsr_diff_ci_high"], out["p_tsr"]) == pytest.approx(
        (ci["low"], ci["high"], ci["p"]))
    assert {"return_diff", "return_diff_ci_low", "return_diff_ci_high", "p_return"} <= set(out)


def test_summary_rows_of_learned_policies_carry_the_training_seed_columns():
    learned = _episodes("ppo", [0, 1], {0: 0.9, 1: 0.7}, seed=6)
    base = _episodes("rule", [-1], {-1: 0.5}, seed=7)
    ep = pd.concat([base, learned], ignore_index=True)
    for col, v in {"steps": 5, "time_s": 3.0, "llm_time_s": 1.0, "llm_wait_s": 0.0,
                   "tokens": 100, "ri": 1, "budget_total": 1000.0,
                   "shock_time_s": math.nan}.items():
        ep[col] = v
    summary = summarize(ep, "rule").set_index("policy")
    assert summary.loc["ppo", "n_train_seeds"] == 2
    assert summary.loc["ppo", "tsr_ci_low"] < summary.loc["ppo", "tsr"] < summary.loc["ppo", "tsr_ci_high"]
    assert summary.loc["ppo", "return_ci_low"] < summary.loc["ppo", "return"] < summary.loc["ppo", "return_ci_high"]
    # the paired test of a row with several training seeds is the crossed one
    d = difference_matrix(learned, base, "success").to_numpy()
    assert summary.loc["ppo", "p_tsr"] == pytest.approx(crossed_interval(d)["p"])
    assert summary.loc["ppo", "p_tsr"] != pytest.approx(stats.ttest_rel(
        learned.groupby(["seed", "episode"]).success.mean(),
        base.set_index(["seed", "episode"]).success.astype(float)).pvalue)
    assert math.isnan(summary.loc["rule", "n_train_seeds"])
    no_learned = summarize(base.assign(**{c: ep[c].iloc[0] for c in ("steps", "time_s", "llm_time_s", "llm_wait_s", "tokens", "ri", "return_", "budget_total", "shock_time_s")}), "rule")
    assert "n_train_seeds" not in no_learned.columns


def test_a_baseline_against_a_learned_reference_is_tested_on_the_reference_s_seeds():
    learned = _episodes("ppo", [0, 1, 2], {0: 0.9, 1: 0.6, 2: 0.8}, seed=8)
    base = _episodes("rule", [-1], {-1: 0.7}, seed=9)
    ep = pd.concat([base, learned], ignore_index=True)
    for col, v in {"steps": 5, "time_s": 3.0, "llm_time_s": 1.0, "llm_wait_s": 0.0,
                   "tokens": 100, "ri": 1, "budget_total": 1000.0,
                   "shock_time_s": math.nan}.items():
        ep[col] = v
    summary = summarize(ep, "ppo").set_index("policy")
    d = difference_matrix(base, learned, "success")
    assert d.shape == (3, 120)  # the reference keeps its 3 training seeds
    assert summary.loc["rule", "p_tsr"] == pytest.approx(crossed_interval(d.to_numpy())["p"])
