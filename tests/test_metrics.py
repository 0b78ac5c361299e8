"""Summary metrics against hand computations on a tiny synthetic set of episodes."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from rarrl_des.metrics import paired_pvalue, summarize

# Two policies x two seeds x three episodes, one robot. A is the reference.
SUCCESS = {"A": [1, 1, 0, 1, 0, 0], "B": [0, 1, 0, 0, 0, 0]}
TOKENS = {"A": [1000, 2000, 500, 0, 1000, 3000], "B": [0, 0, 0, 100, 0, 0]}
RI = {"A": [2, 4, 1, 0, 2, 6], "B": [0, 0, 0, 1, 0, 0]}
STEPS = {"A": [5, 8, 4, 6, 10, 12], "B": [7, 9, 5, 6, 11, 12]}
TIME = {"A": [10.0, 14.0, 6.0, 8.0, 20.0, 24.0], "B": [7.0, 9.0, 5.0, 6.0, 11.0, 12.0]}
BUDGET = 4000.0


def episodes(shock: bool = False) -> pd.DataFrame:
    rows = []
    for pol in ("A", "B"):
        for i in range(6):
            rows.append({
                "policy": pol, "condition": "shock" if shock else "base", "seed": i // 3,
                "episode": i % 3, "robot": 0, "success": bool(SUCCESS[pol][i]),
                "tokens": TOKENS[pol][i], "ri": RI[pol][i], "steps": STEPS[pol][i],
                "time_s": TIME[pol][i], "llm_time_s": TOKENS[pol][i] / 1000, "llm_wait_s": 0.1 * i,
                "budget_total": BUDGET, "return_": float(SUCCESS[pol][i]) - 0.1 * i,
                "shock_time_s": 3.0 if shock and i % 2 == 0 else math.nan,
                "ri_before_shock": RI[pol][i] // 2, "ri_after_shock": RI[pol][i] - RI[pol][i] // 2,
                "steps_before_shock": 2, "steps_after_shock": STEPS[pol][i] - 2,
            })
    return pd.DataFrame(rows)


def row(summary: pd.DataFrame, pol: str, cond: str = "base") -> pd.Series:
    r = summary[(summary["policy"] == pol) & (summary["condition"] == cond)]
    assert len(r) == 1
    return r.iloc[0]


def test_summary_matches_hand_computation():
    s = summarize(episodes(), reference="A", params={("A", "base"): "", ("B", "base"): "k=3"})
    assert list(s["policy"]) == ["A", "B"] and list(s["condition"]) == ["base", "base"]
    a, b = row(s, "A"), row(s, "B")
    assert (a["n_episodes"], a["n_seeds"], b["params"]) == (6, 2, "k=3")
    # TSR: 3/6; per seed 2/3 and 1/3 -> std (ddof 1) = sqrt(2 * (1/6)^2) = 0.2357
    assert a["tsr"] == pytest.approx(0.5)
    assert a["tsr_std"] == pytest.approx(math.sqrt(2) / 6)
    # SE over episodes: sd (ddof 1) of [1,1,0,1,0,0] = sqrt(0.3), over sqrt(6)
    assert a["tsr_se"] == pytest.approx(math.sqrt(0.3 / 6))
    assert b["tsr"] == pytest.approx(1 / 6)
    assert b["tsr_std"] == pytest.approx(math.sqrt(2) / 6)  # per seed 1/3, 0
    # EL, time, tokens, RI are per-episode means
    assert a["el"] == pytest.approx(45 / 6) and a["time_s"] == pytest.approx(82 / 6)
    assert a["tokens"] == pytest.approx(7500 / 6) and a["ri"] == pytest.approx(15 / 6)
    assert a["llm_time_s"] == pytest.approx(7.5 / 6) and a["llm_wait_s"] == pytest.approx(0.25)
    # RF = reasoning invocations per decision step (pooled)
    assert a["rf"] == pytest.approx(15 / 45) and b["rf"] == pytest.approx(1 / 50)
    # RE = mean of success / (1 + tokens / budget)
    re_a = (1 / 1.25 + 1 / 1.5 + 0 + 1 / 1.0 + 0 + 0) / 6
    assert a["re"] == pytest.approx(re_a)
    assert b["re"] == pytest.approx(1 / 6)
    assert a["return"] == pytest.approx((3 - 0.1 * 15) / 6)
    # No shock anywhere: no shock columns
    assert "rate_before_shock" not in s.columns


def test_paired_pvalues_against_the_reference():
    s = summarize(episodes(), reference="A")
    a, b = row(s, "A"), row(s, "B")
    assert math.isnan(a["p_tsr"]) and (a["reference"], b["reference"]) == ("A", "A")
    sa, sb = np.array(SUCCESS["A"], float), np.array(SUCCESS["B"], float)
    assert b["p_tsr"] == pytest.approx(stats.ttest_rel(sb, sa).pvalue)
    # and by hand: t = mean(d) / (sd(d) / sqrt(n)), two-sided, n - 1 dof
    d = sb - sa
    t = d.mean() / (d.std(ddof=1) / math.sqrt(6))
    assert b["p_tsr"] == pytest.approx(2 * stats.t.sf(abs(t), 5))
    ta, tb = np.array(TOKENS["A"], float), np.array(TOKENS["B"], float)
    assert b["p_tokens"] == pytest.approx(stats.ttest_rel(tb, ta).pvalue)
    assert b["p_time_s"] == pytest.approx(stats.ttest_rel(np.array(TIME["B"]), np.array(TIME["A"])).pvalue)


def test_pairing_is_by_episode_not_by_row_order():
    df = episodes()
    shuffled = pd.concat([df[df.policy == "A"], df[df.policy == "B"].iloc[::-1]])
    a = summarize(df, reference="A")
    b = summarize(shuffled, reference="A")
    assert row(a, "B")["p_tsr"] == pytest.approx(row(b, "B")["p_tsr"])
    assert row(a, "B")["p_tokens"] == pytest.approx(row(b, "B")["p_tokens"])


def test_paired_pvalue_is_nan_without_variation():
    assert math.isnan(paired_pvalue(np.array([1.0, 0.0, 1.0]), np.array([1.0, 0.0, 1.0])))
    assert math.isnan(paired_pvalue(np.array([1.0, 1.0]), np.array([0.0, 0.0])))  # constant d
    assert math.isnan(paired_pvalue(np.array([1.0]), np.array([0.0])))


def test_shock_splits():
    s = summarize(pd.concat([episodes(), episodes(shock=True)]), reference="A")
    assert list(s["condition"]) == ["base", "base", "shock", "shock"]
    a = row(s, "A", "shock")
    ri_before = [r // 2 for r in RI["A"]]  # [1, 2, 0, 0, 1, 3]
    ri_after = [r - r // 2 for r in RI["A"]]  # [1, 2, 1, 0, 1, 3]
    assert a["ri_before_shock"] == pytest.approx(sum(ri_before) / 6)
    assert a["ri_after_shock"] == pytest.approx(sum(ri_after) / 6)
    assert a["rate_before_shock"] == pytest.approx(sum(ri_before) / 12)
    assert a["rate_after_shock"] == pytest.approx(sum(ri_after) / (45 - 12))
    assert a["shocked_episodes"] == 3
    assert math.isnan(row(s, "A", "base").get("rate_before_shock", math.nan))


def test_rates_are_fractions_on_a_real_run():
    from conftest import SCENARIOS

    from rarrl_des.experiment import run_scenario
    from rarrl_des.scenario import load_scenario

    scn = load_scenario(SCENARIOS / "budget_shock.yaml",
                        ["policies=[{kind: never}, {kind: always}]", "evaluation.reference=always"])
    res = run_scenario(scn, seeds=2, episodes=15)
    s = res.summary
    for col in ("tsr", "rf", "re", "tsr_se", "tsr_std"):
        assert ((s[col] >= 0) & (s[col] <= 1)).all(), col
    for _, r in s.iterrows():  # recompute TSR from the episodes
        g = res.episodes[(res.episodes.policy == r.policy) & (res.episodes.condition == r.condition)]
        assert r.tsr == g.success.mean() and r.n_episodes == 30 and r.n_seeds == 2
