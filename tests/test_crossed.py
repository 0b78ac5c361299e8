"""Crossed intervals over training seeds and shared test episodes (metrics.crossed).

The coverage checks simulate 4,000 data sets at a time (vectorised: one array of shape
(4000, seeds, episodes)); the binomial standard error of a 95% coverage is then 0.34 points,
so the 93-97% band is about six standard errors wide on each side.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from rarrl_des.metrics.crossed import (
    crossed_interval,
    crossed_variance,
    difference_matrix,
    episode_matrix,
    episodes_for_paired_difference,
)

R, S, E = 4000, 5, 100


def _coverage(y: np.ndarray, truth: float) -> float:
    v, df = crossed_variance(y)
    m = y.mean((1, 2))
    q = stats.t.ppf(0.975, df)
    return float(np.where(v > 0, np.abs(m - truth) <= q * np.sqrt(v), m == truth).mean())


def _latent(rng, sa, sb, se):
    """Seed effect + shared episode effect + noise, (R, S, E)."""
    return (rng.normal(0, sa, (R, S, 1)) + rng.normal(0, sb, (R, 1, E))
            + rng.normal(0, se, (R, S, E)))


def test_coverage_with_a_seed_effect_and_a_shared_episode_effect():
    rng = np.random.default_rng(11)
    y = _latent(rng, 0.1, 0.3, 0.5)
    assert 0.93 <= _coverage(y, 0.0) <= 0.97
    # successes: a probit of the same latent, TSR Phi(0.5 / sd) = 0.80
    sd = math.sqrt(0.1 ** 2 + 0.3 ** 2 + 0.5 ** 2)
    assert 0.93 <= _coverage((y > -0.5).astype(float), stats.norm.cdf(0.5 / sd)) <= 0.97


def test_coverage_of_a_learned_minus_baseline_difference_on_shared_episodes():
    rng = np.random.default_rng(12)
    b = rng.normal(0, 0.5, (R, 1, E))  # the episode's difficulty, shared by both policies
    learned = (rng.normal(0, 0.1, (R, S, 1)) + b + rng.normal(0, 0.5, (R, S, E)) > -0.6)
    base = (b + rng.normal(0, 0.5, (R, 1, E)) > -0.4)
    sd_l, sd_b = math.sqrt(0.01 + 0.25 + 0.25), math.sqrt(0.5)
    truth = stats.norm.cdf(0.6 / sd_l) - stats.norm.cdf(0.4 / sd_b)
    assert 0.93 <= _coverage(learned.astype(float) - base, truth) <= 0.97


def test_coverage_when_every_training_seed_plays_the_same_outcomes():
    """RARRL as the never-thinking policy: the seeds agree, the episodes do not. The old
    stratified bootstrap covered about 60% here (it counted each episode five times)."""
    rng = np.random.default_rng(13)
    shared = np.broadcast_to(rng.normal(0, 1, (R, 1, E)) > -0.5, (R, S, E)).astype(float)
    assert 0.93 <= _coverage(shared, stats.norm.cdf(0.5)) <= 0.97
    # ... and the interval is the one-seed (episode) t interval exactly
    one = crossed_interval(shared[0, :1])
    five = crossed_interval(shared[0])
    assert five["low"] == pytest.approx(one["low"], rel=1e-12)
    assert five["high"] == pytest.approx(one["high"], rel=1e-12)
    x = shared[0, 0]
    half = stats.t.ppf(0.975, E - 1) * x.std(ddof=1) / math.sqrt(E)
    assert (one["low"], one["high"]) == pytest.approx((x.mean() - half, x.mean() + half))


def test_a_constant_policy_has_a_point_interval_and_no_p_value():
    out = crossed_interval(np.ones((S, E)))
    assert (out["low"], out["high"], out["se"]) == (1.0, 1.0, 0.0) and math.isnan(out["p"])
    same = crossed_interval(np.zeros((S, E)))  # learned - baseline identical on every episode
    assert (same["low"], same["high"]) == (0.0, 0.0) and math.isnan(same["p"])


def test_the_variance_is_the_two_way_anova_estimate():
    y = np.array([[1.0, 0.0, 1.0, 1.0], [1.0, 1.0, 0.0, 1.0], [0.0, 0.0, 1.0, 1.0]])
    s, e = y.shape
    r, c, m = y.mean(1), y.mean(0), y.mean()
    ms_a, ms_b = e * r.var(ddof=1), s * c.var(ddof=1)
    ms_r = ((y - r[:, None] - c[None, :] + m) ** 2).sum() / ((s - 1) * (e - 1))
    v, df = crossed_variance(y)
    total = ms_a + ms_b - ms_r
    assert total < max(ms_a, ms_b)  # this matrix hits the floor: the larger one-way term
    assert float(v) == pytest.approx(max(ms_a, ms_b) / (s * e))
    y2 = np.array([[1.0, 0.0, 1.0, 0.0], [1.0, 1.0, 1.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    r, c, m = y2.mean(1), y2.mean(0), y2.mean()
    ms_a, ms_b = e * r.var(ddof=1), s * c.var(ddof=1)
    ms_r = ((y2 - r[:, None] - c[None, :] + m) ** 2).sum() / ((s - 1) * (e - 1))
    v, df = crossed_variance(y2)
    assert float(v) == pytest.approx((ms_a + ms_b - ms_r) / (s * e))
    sat = (ms_a + ms_b - ms_r) ** 2 / (ms_a ** 2 / 2 + ms_b ** 2 / 3 + ms_r ** 2 / 6)
    assert float(df) == pytest.approx(sat)
    out = crossed_interval(y2)
    assert out["p"] == pytest.approx(2 * stats.t.sf(m / math.sqrt(v), sat))


def _frame(values: dict[int, list[float]], col: str = "success") -> pd.DataFrame:
    rows = [{"train_seed": ts, "seed": e // 2, "episode": e % 2, "robot": 0, col: v}
            for ts, vals in values.items() for e, v in enumerate(vals)]
    return pd.DataFrame(rows)


def test_episode_and_difference_matrices_pair_on_test_episodes():
    learned = _frame({1: [1, 0, 1, 1], 0: [0, 0, 1, 1]})
    base = _frame({-1: [1, 1, 0, 1]})
    y = episode_matrix(learned, "success")
    assert list(y.index) == [0, 1] and y.to_numpy().tolist() == [[0, 0, 1, 1], [1, 0, 1, 1]]
    d = difference_matrix(learned, base, "success")
    assert d.to_numpy().tolist() == [[-1, -1, 1, 0], [0, -1, 1, 0]]


def test_episodes_for_a_three_point_paired_difference():
    # p = 0.90 and 0.93, rho = 0.5: var(d) = 0.09 + 0.0651 - 2 * 0.5 * sqrt(0.09 * 0.0651)
    var_d = 0.09 + 0.0651 - math.sqrt(0.09 * 0.0651)
    z = 1.959963984540054 + 0.8416212335729143
    assert episodes_for_paired_difference(0.03, 0.90, 0.93, 0.5) == math.ceil(z ** 2 * var_d / 0.0009)
    assert episodes_for_paired_difference(0.03, 0.90, 0.93, 0.5) == 686  # 685.1
    # uncorrelated: the unpaired count; rho = 1 and equal p: the variance vanishes
    assert episodes_for_paired_difference(0.03, 0.9, 0.9, 0.0) == math.ceil(z ** 2 * 0.18 / 0.0009)
    assert episodes_for_paired_difference(0.03, 0.9, 0.9, 1.0) == 0


def test_two_learned_sides_pair_by_training_seed_and_a_single_seed_side_is_subtracted():
    full = _frame({0: [1, 1, 0, 1], 1: [0, 1, 1, 1]})
    variant = _frame({0: [1, 0, 0, 1], 1: [0, 0, 1, 0]})
    assert difference_matrix(variant, full, "success").to_numpy().tolist() == [
        [0, -1, 0, 0], [0, -1, 0, -1]]
    base = _frame({-1: [1, 0, 0, 0]})
    # the baseline minus the learned rows: the learned side keeps its rows
    assert difference_matrix(base, full, "success").to_numpy().tolist() == [
        [0, -1, 0, -1], [1, -1, -1, -1]]


def test_a_rate_s_interval_is_clipped_to_its_range():
    y = np.array([[1.0] * 19 + [0.0], [0.0] * 10 + [1.0] * 10])  # 2 seeds: t(1), very wide
    free, clipped = crossed_interval(y), crossed_interval(y, bounds=(0.0, 1.0))
    assert free["high"] > 1.0 and clipped["high"] == 1.0
    assert clipped["low"] == max(0.0, free["low"]) and clipped["p"] == free["p"]
