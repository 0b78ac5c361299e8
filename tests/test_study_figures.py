"""Issue 16: the shock and latency studies each draw a "who adapts?" figure (report.figures'
``plot_condition_change``, one colour per policy): TSR per condition and its change from the
first. Run by each study's quick path, made smaller still (baselines and a 2,048-step RARRL)."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from rarrl_des.report.figures.change import summary_changes
from rarrl_des.studies import budget_shock, latency_robustness, whatif_latency
from rarrl_des.studies import study as S

SMALL = ["policies=[{kind: never}, {kind: always}, {kind: heuristic, threshold: [0.2, 0.6]}, "
         "{kind: ppo, train_steps: 2048}]", "evaluation.validation_episodes=4"]


def _png(path) -> None:
    assert path.is_file() and path.stat().st_size > 10_000, path  # a drawn figure, not a stub
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", path


@pytest.fixture
def opts(tmp_path, monkeypatch):
    monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path / "cache"))
    return lambda name, **extra: S.StudyOpts(out=tmp_path / name, quick=True, seeds=2, episodes=6,
                                             overrides=list(SMALL), extra=extra)


@pytest.mark.slow
def test_budget_shock_draws_who_adapts(opts):
    o = opts("shock")
    report = budget_shock.run(o).read_text()
    _png(o.out / "budget_shock_change.png")
    assert "budget_shock_change.png" in report and "Who adapts?" in report


@pytest.mark.slow
def test_latency_robustness_draws_who_adapts_per_scenario(opts):
    o = opts("latency")
    report = latency_robustness.run(o).read_text()
    for name in ("latency_variance", "latency_variance_tight", "latency_inflation"):
        _png(o.out / f"{name}_change.png")
        assert f"{name}_change.png" in report


@pytest.mark.slow
def test_whatif_latency_draws_who_adapts_from_the_sweep_summaries(opts):
    o = opts("whatif", means=[0.4, 1.6], concurrency=[1], robots=[2], no_ppo=True)
    report = whatif_latency.run(o).read_text()
    _png(o.out / "change" / "tsr_change__r2__c1.png")
    assert "change/tsr_change__r2__c1.png" in report


def test_summary_changes_is_the_unpaired_t_interval_over_seeds():
    s = pd.DataFrame({"policy": ["a", "a"], "condition": ["x", "y"], "tsr": [0.9, 0.8],
                      "tsr_std": [0.1, 0.2], "n_seeds": [5, 5]})
    row = summary_changes(s, "x").iloc[0]
    half = 2.7764451051977987 * math.sqrt(0.01 / 5 + 0.04 / 5) * 100  # t(0.975, 4)
    assert row["change"] == pytest.approx(-10.0)
    assert row["ci_low"] == pytest.approx(-10.0 - half) and row["ci_high"] == pytest.approx(-10.0 + half)
    one = summary_changes(s.assign(n_seeds=1), "x").iloc[0]
    assert math.isnan(one["ci_low"]) and one["change"] == pytest.approx(-10.0)
    wide = summary_changes(s.assign(n_seeds=2, tsr_std=0.5), "x").iloc[0]
    assert (wide["ci_low"], wide["ci_high"]) == (-100.0, 100.0)  # a change lies in -100..+100


def test_sweep_axes_name_the_key_a_user_sets_and_its_unit():
    from rarrl_des.sweep.plots import axis_label

    assert axis_label("llm.latency.inflation") == "llm.latency.inflation (x nominal)"
    assert axis_label("llm.concurrency") == "llm.concurrency (slots)"
    assert axis_label("llm.latency.mean_s") == "llm.latency.mean_s (s)"
    assert axis_label("budget.shocks[0].fraction") == "budget.shocks[0].fraction (share cut)"
    assert axis_label("task.kind") == "task.kind"
