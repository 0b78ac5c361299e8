"""The headline comparisons pair by training seed and by episode, on a table built so that
every answer is known."""

import math
import warnings

import numpy as np
import pandas as pd
import pytest

from rarrl_des.studies.headline import (
    condition_change,
    difference_of_changes,
    holm_family,
    policy_difference,
)


def _rows(policy, condition, train_seed, success, ri):
    return [dict(policy=policy, condition=condition, train_seed=train_seed, seed=0, episode=i,
                 robot=0, success=s, ri=r, tokens=100 * r) for i, (s, r) in enumerate(zip(success, ri, strict=True))]


@pytest.fixture
def episodes():
    rows = []
    # baseline: 4 episodes, 2 successes in both conditions (one lost, one won at "slow")
    rows += _rows("rule", "nominal", -1, [1, 1, 0, 0], [2, 2, 2, 2])
    rows += _rows("rule", "slow", -1, [0, 1, 1, 0], [2, 2, 2, 2])
    # learned, 3 training seeds: TSR 3/4, 4/4, 2/4 at nominal; 3/4 each at slow
    for ts, nom in enumerate([[1, 1, 1, 0], [1, 1, 1, 1], [1, 0, 1, 0]]):
        rows += _rows("ppo", "nominal", ts, nom, [3, 3, 3, 3])
        rows += _rows("ppo", "slow", ts, [1, 1, 0, 1], [1, 2, 1, 2])
        rows += _rows("ppo_sampled", "nominal", ts, [1, 1, 0, 0], [3, 3, 3, 3])
    return pd.DataFrame(rows)


def test_learned_minus_baseline_is_per_training_seed(episodes):
    c = policy_difference(episodes, "ppo", "rule", "nominal")
    assert c.diffs == pytest.approx([0.25, 0.5, 0.0])
    assert c.mean == pytest.approx(0.25)
    # one-sample t-test of (0.25, 0.5, 0): mean 0.25, sd 0.25, t = sqrt(3)
    from scipy import stats
    assert c.p == pytest.approx(2 * stats.t.sf(math.sqrt(3), 2))


def test_two_learned_policies_pair_seed_with_seed(episodes):
    c = policy_difference(episodes, "ppo_sampled", "ppo", "nominal")
    assert c.diffs == pytest.approx([-0.25, -0.5, 0.0])


def test_condition_change_of_one_policy(episodes):
    c = condition_change(episodes, "ppo", "nominal", "slow", "ri")
    assert c.diffs == pytest.approx([-1.5, -1.5, -1.5])
    assert math.isnan(c.p)  # no spread: no t-test


def test_difference_of_changes_subtracts_the_baseline_change(episodes):
    c = difference_of_changes(episodes, "ppo", "rule", "nominal", "slow")
    # ppo's change: 0, -0.25, +0.25; the rule's: 0
    assert c.diffs == pytest.approx([0.0, -0.25, 0.25])
    assert c.extra["baseline_change"] == 0.0


def test_holm_adjusts_the_family_and_keeps_nan(episodes):
    fam = [policy_difference(episodes, "ppo", "rule", "nominal"),
           policy_difference(episodes, "ppo_sampled", "ppo", "nominal"),
           condition_change(episodes, "ppo", "nominal", "slow", "ri")]
    df = holm_family(fam)
    p = np.array([c.p for c in fam[:2]])
    order = np.argsort(p)
    expected = np.maximum.accumulate(np.minimum(1, p[order] * np.array([2, 1])))
    assert df["p_holm"].iloc[order[0]] == pytest.approx(expected[0])
    assert df["p_holm"].iloc[order[1]] == pytest.approx(expected[1])
    assert math.isnan(df["p_holm"].iloc[2])


def test_a_missing_cell_is_named(episodes):
    with pytest.raises(KeyError, match="ppo.*shock"):
        policy_difference(episodes, "ppo", "rule", "shock")


def test_independent_trainings_use_welch(episodes):
    from scipy import stats

    from rarrl_des.studies.headline import independent_difference
    c = independent_difference(episodes, "ppo_sampled", "ppo", "nominal")
    xa, xb = [0.5, 0.5, 0.5], [0.75, 1.0, 0.5]
    assert c.diffs == pytest.approx([x - 0.75 for x in xa])
    with warnings.catch_warnings():  # xa is constant: scipy warns, the test is still valid
        warnings.simplefilter("ignore", RuntimeWarning)
        expected = stats.ttest_ind(xa, xb, equal_var=False).pvalue
    assert c.p == pytest.approx(expected)


def test_merged_runs_rename_the_retuned_rule_and_refuse_a_different_checkpoint(episodes):
    from rarrl_des.studies.headline import merged_episodes
    retuned = episodes[episodes["policy"] == "rule"]
    again = episodes[episodes["policy"] == "ppo"]
    w = merged_episodes({"delivery": episodes, "delivery_retuned": retuned.replace("rule", "stage_rule"),
                         "delivery_sampled": again})
    pols = w["delivery"]["policy"]
    assert (pols == "stage_rule_retuned").sum() == len(retuned)
    assert (pols == "ppo").sum() == (episodes["policy"] == "ppo").sum()  # not added twice
    changed = again.assign(success=1 - again["success"])
    with pytest.raises(ValueError, match="ppo.*differs"):
        merged_episodes({"delivery": episodes, "delivery_sampled": changed})


def test_inflation_curve_means_and_standard_errors():
    from rarrl_des.studies.headline import inflation_curve
    ep = pd.DataFrame(dict(policy=["a"] * 4, inflation=[1.0, 1.0, 3.0, 3.0],
                           success=[1, 0, 1, 1], ri=[2, 4, 1, 1],
                           deadline_hit=[False, True, False, False]))
    df = inflation_curve(ep).set_index("inflation")
    assert df.loc[1.0, "tsr"] == 0.5 and df.loc[1.0, "tsr_se"] == pytest.approx(0.5)
    assert df.loc[1.0, "ri"] == 3 and df.loc[3.0, "ri_se"] == 0.0
    assert df.loc[1.0, "deadline"] == 0.5 and df.loc[3.0, "deadline"] == 0.0


def test_identical_seeds_fall_back_to_the_largest_mcnemar_p():
    from rarrl_des.metrics import mcnemar_exact
    rows = _rows("rule", "n", -1, [1] * 10, [1] * 10)
    for ts in range(3):  # every seed the same policy: 2 of 10 successes
        rows += _rows("ppo", "n", ts, [1, 1] + [0] * 8, [0] * 10)
    c = policy_difference(pd.DataFrame(rows), "ppo", "rule", "n")
    assert c.diffs == pytest.approx([-0.8] * 3)
    assert c.extra["test"].startswith("McNemar")
    assert c.p == pytest.approx(mcnemar_exact([True, True] + [False] * 8, [True] * 10))


def test_selection_family_pairs_best_with_last_of_the_same_seed(episodes):
    from rarrl_des.studies.headline import selection_family

    ep = episodes[episodes["condition"] == "nominal"]  # (ppo_sampled plays only nominal)
    ep = ep.assign(return_=ep["success"] - 0.1 * ep["ri"])
    df = selection_family(ep, "ppo_sampled", "ppo", "rule")
    assert len(df) == 5  # TSR, tokens, return of best - last; last and best - the rule
    row = df[df["question"] == "nominal: ppo_sampled - ppo, TSR"].iloc[0]
    assert row["per_seed"] == "-0.25, -0.5, +0"
    row = df[df["question"] == "nominal: ppo - rule, TSR"].iloc[0]
    assert row["mean_diff"] == pytest.approx(0.25)
    row = df[df["question"] == "nominal: ppo_sampled - ppo, tokens"].iloc[0]
    assert row["per_seed"] == "+0, +0, +0"  # the same THINKs: 300 tokens in every episode


def test_selected_points_reads_the_selected_row_against_the_last():
    from rarrl_des.studies.headline import selected_points

    log = pd.DataFrame({"global_step": [10, 20, 30], "val_return": [0.1, 0.3, 0.2],
                        "val_tsr": [0.5, 0.9, 0.8], "val_tokens": [5.0, 9.0, 8.0],
                        "tsr": [0.4, 0.6, 0.7], "tokens_mean": [1.0, 2.0, 3.0],
                        "selected": ["False", "True", "False"]})
    r = selected_points({3: log}).iloc[0]
    assert (r.train_seed, r.best_step, r.last_step) == (3, 20, 30)
    assert (r.best_return, r.last_return, r.best_tsr, r.last_tokens) == (0.3, 0.2, 0.9, 8.0)
    assert (r.last_train_tsr, r.last_train_tokens) == (0.7, 3.0)
