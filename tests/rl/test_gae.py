"""GAE against hand computations: bootstrapping, terminations, truncations, per-second gammas."""

from __future__ import annotations

import numpy as np
import pytest

from rarrl_des.rl.ppo import compute_gae


def col(xs, dtype=float):
    """A [T, 1] column (one env)."""
    return np.asarray(xs, dtype=dtype)[:, None]


def test_no_episode_end_bootstraps_with_last_value():
    g, lam = 0.9, 0.8
    r, v = [1.0, 2.0, 3.0, 4.0], [0.5, 1.0, 1.5, 2.0]
    d0 = 1 + g * 1.0 - 0.5
    d1 = 2 + g * 1.5 - 1.0
    d2 = 3 + g * 2.0 - 1.5
    d3 = 4 + g * 2.5 - 2.0  # V(obs after the rollout) = 2.5
    a3 = d3
    a2 = d2 + g * lam * a3
    a1 = d1 + g * lam * a2
    a0 = d0 + g * lam * a1
    no = col([0, 0, 0, 0], bool)
    adv, ret = compute_gae(col(r), col(v), np.array([2.5]), no, no, col([0] * 4), g, lam)
    np.testing.assert_allclose(adv[:, 0], [a0, a1, a2, a3], rtol=1e-12)
    np.testing.assert_allclose(ret[:, 0], np.array([a0, a1, a2, a3]) + v, rtol=1e-12)


def test_termination_is_zero_and_truncation_bootstraps_with_final_value():
    g, lam = 0.9, 0.8
    r, v = [1.0] * 5, [0.1, 0.2, 0.3, 0.4, 0.5]
    terminated = col([0, 1, 0, 0, 0], bool)
    truncated = col([0, 0, 0, 1, 0], bool)
    final = col([0, 0, 0, 7.0, 0])  # V(final obs of the truncated episode) = 7
    last = np.array([9.0])
    d4 = 1 + g * 9.0 - 0.5
    d3 = 1 + g * 7.0 - 0.4  # truncated: V(final obs), not V(next reset obs) = 0.5, not 0
    d2 = 1 + g * 0.4 - 0.3
    d1 = 1 + 0.0 - 0.2  # terminated: no bootstrap
    d0 = 1 + g * 0.2 - 0.1
    expected = [d0 + g * lam * d1, d1, d2 + g * lam * d3, d3, d4]
    adv, ret = compute_gae(col(r), col(v), last, terminated, truncated, final, g, lam)
    np.testing.assert_allclose(adv[:, 0], expected, rtol=1e-12)
    np.testing.assert_allclose(ret[:, 0], np.array(expected) + v, rtol=1e-12)


def test_truncation_at_the_last_step_ignores_last_value():
    adv, _ = compute_gae(
        col([1.0]),
        col([0.0]),
        np.array([100.0]),
        col([0], bool),
        col([1], bool),
        col([2.0]),
        0.5,
        0.95,
    )
    assert adv[0, 0] == pytest.approx(1 + 0.5 * 2.0)


def test_terminated_wins_over_truncated():
    adv, _ = compute_gae(
        col([1.0]),
        col([0.0]),
        np.array([100.0]),
        col([1], bool),
        col([1], bool),
        col([2.0]),
        0.5,
        0.95,
    )
    assert adv[0, 0] == pytest.approx(1.0)


def test_per_step_gammas_semi_markov():
    """gamma ** dt per step: a step that lasts dt seconds discounts what follows by gamma**dt."""
    g, lam = 0.9, 0.7
    dt = np.array([2.0, 0.5, 1.5])
    gs = g**dt
    r, v, last = [0.0, 1.0, 2.0], [0.3, 0.6, 0.9], 1.2
    d2 = 2 + g**1.5 * last - 0.9
    d1 = 1 + g**0.5 * 0.9 - 0.6
    d0 = 0 + g**2.0 * 0.6 - 0.3
    a2 = d2
    a1 = d1 + g**0.5 * lam * a2
    a0 = d0 + g**2.0 * lam * a1
    no = col([0, 0, 0], bool)
    adv, _ = compute_gae(col(r), col(v), np.array([last]), no, no, col([0] * 3), col(gs), lam)
    np.testing.assert_allclose(adv[:, 0], [a0, a1, a2], rtol=1e-12)


def test_envs_are_independent_columns():
    rng = np.random.default_rng(0)
    T, N = 16, 3
    r, v = rng.normal(size=(T, N)), rng.normal(size=(T, N))
    term, trunc = rng.random((T, N)) < 0.15, rng.random((T, N)) < 0.15
    final, last, gs = rng.normal(size=(T, N)), rng.normal(size=N), rng.uniform(0.8, 1.0, (T, N))
    adv, _ = compute_gae(r, v, last, term, trunc, final, gs, 0.9)
    for j in range(N):
        a_j, _ = compute_gae(
            r[:, j : j + 1],
            v[:, j : j + 1],
            last[j : j + 1],
            term[:, j : j + 1],
            trunc[:, j : j + 1],
            final[:, j : j + 1],
            gs[:, j : j + 1],
            0.9,
        )
        np.testing.assert_allclose(adv[:, j], a_j[:, 0], rtol=1e-12)


def test_lambda_one_gives_discounted_return_and_lambda_zero_gives_td_error():
    rng = np.random.default_rng(1)
    T, g = 10, 0.95
    r, v = rng.normal(size=(T, 1)), rng.normal(size=(T, 1))
    term = np.zeros((T, 1), bool)
    term[-1] = True
    no = np.zeros((T, 1), bool)
    _, ret = compute_gae(r, v, np.zeros(1), term, no, np.zeros((T, 1)), g, 1.0)
    mc = [sum(g ** (k - t) * r[k, 0] for k in range(t, T)) for t in range(T)]
    np.testing.assert_allclose(ret[:, 0], mc, rtol=1e-10)
    adv0, _ = compute_gae(r, v, np.zeros(1), term, no, np.zeros((T, 1)), g, 0.0)
    next_v = np.append(v[1:, 0], 0.0)
    np.testing.assert_allclose(adv0[:, 0], r[:, 0] + g * next_v - v[:, 0], rtol=1e-10)
