"""Does the model say what the paper says, and do the worlds make the trade-off real?

Full Reasoning vs No Reasoning and the shock (the paper's claims), then the sense checks of
the shipped worlds (issue 12, docs/model.md "Sense checks"), baselines only. Paired
comparisons on common random numbers; the standard errors quoted are those of the paired
differences at the sample sizes used here (measured when the tests were written).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import SCENARIOS

from rarrl_des.experiment import run_scenario
from rarrl_des.scenario import load_scenario

TWO = ["policies=[{kind: never}, {kind: always}]", "evaluation.reference=never"]


def outcomes(episodes, policy, condition):
    g = episodes[(episodes.policy == policy) & (episodes.condition == condition)]
    return g.set_index(["seed", "episode", "robot"]).sort_index()


def paired(a, b) -> tuple[float, float]:
    assert a.index.equals(b.index)
    d = a.to_numpy(dtype=float) - b.to_numpy(dtype=float)
    return float(d.mean()), float(d.std(ddof=1) / np.sqrt(len(d)))


def test_full_reasoning_beats_no_reasoning_on_delivery():
    """runtime_delivery (nominal): TSR(always) - TSR(never) >= 10 points, at more LLM time.

    Measured: +17.5 points, SE of the paired difference 2.5 points at 400 episodes: the lower
    99% bound (11.1 points) is above 10. (On the old world, 8000 tokens and no deadline, the
    gain was 32.8 points; now the budget, drawn in 0.35x-1x of Full Reasoning's spend, runs
    out and the 12 s deadline binds, so Full Reasoning ACTs or runs late in part of its
    episodes: the paper's "Full beats No clearly" holds with a smaller margin.)
    """
    scn = load_scenario(SCENARIOS / "runtime_delivery.yaml", TWO)
    res = run_scenario(scn, seeds=4, episodes=100)
    e = res.episodes
    always, never = outcomes(e, "always", "nominal"), outcomes(e, "never", "nominal")
    gain, se = paired(always.success, never.success)
    assert gain >= 0.10, (gain, se)
    assert gain - 2.58 * se >= 0.10, (gain, se)
    # ... and it pays for it in LLM time and tokens.
    assert never.llm_time_s.sum() == 0 and never.tokens.sum() == 0
    assert always.llm_time_s.mean() > 3.0 and always.tokens.mean() > 1000
    s = res.summary[res.summary.condition == "nominal"].set_index("policy")
    assert s.loc["always", "tsr"] - s.loc["never", "tsr"] == pytest.approx(gain, abs=1e-12)
    assert s.loc["always", "llm_time_s"] > s.loc["never", "llm_time_s"]
    assert s.loc["always", "p_tsr"] < 1e-6


@pytest.mark.slow
def test_budget_shock_hurts_full_reasoning_and_not_no_reasoning():
    """budget_shock: always loses TSR from no_shock to shock; never (no tokens) loses none.

    Measured: always 92.1% -> 79.0% (-13.1 points), SE of the paired loss 1.1 points at 1000
    episodes (12 SE); never is identical episode by episode. Always reasons at every step
    before the shock and at least 20 points less often after it.
    """
    scn = load_scenario(SCENARIOS / "budget_shock.yaml", TWO)
    res = run_scenario(scn, seeds=4, episodes=250)
    e = res.episodes
    never_loss, never_se = paired(outcomes(e, "never", "no_shock").success,
                                  outcomes(e, "never", "shock").success)
    assert never_loss == 0.0 and never_se == 0.0
    a_free, a_shock = outcomes(e, "always", "no_shock"), outcomes(e, "always", "shock")
    loss, se = paired(a_free.success, a_shock.success)
    assert loss > never_loss
    assert loss > 3 * se, (loss, se)
    # The mechanism: after the shock, always runs dry and reasons less.
    assert a_shock.tokens.mean() < a_free.tokens.mean()
    assert a_shock.downgraded.mean() > a_free.downgraded.mean()
    shocked = a_shock[a_shock.shock_time_s.notna()]
    assert len(shocked) > 0.9 * len(a_shock)
    assert shocked.shock_time_s.between(1.0, 3.0).all()
    rate_before = shocked.ri_before_shock.sum() / shocked.steps_before_shock.sum()
    rate_after = shocked.ri_after_shock.sum() / shocked.steps_after_shock.sum()
    assert rate_before > 0.99 and rate_after < rate_before - 0.2


# --- the sense checks of the worlds (issue 12; docs/model.md, "Sense checks") -------------
# Baselines only, so they hold before any learning. "If a world fails a check, change the
# world, not the check."


def tuned_and_tsr(scn, seeds, episodes):
    """``run_scenario`` of ``scn``: its tuned parameters and TSR by (condition, policy)."""
    res = run_scenario(scn, seeds=seeds, episodes=episodes)
    return res.tuned, res.summary.set_index(["condition", "policy"])["tsr"], res.summary


def only_condition(path, cond, extra):
    """The scenario at ``path`` with ``cond`` as its only (so nominal) condition."""
    return load_scenario(path, [*extra, f"conditions=[{json.dumps(cond.model_dump())}]"])


def stage_rule_retuned_gain(path, seeds, episodes):
    """Per non-nominal condition: TSR of the stage rule retuned there minus TSR of the one
    tuned at nominal, on the same test episodes; and the tables."""
    extra = ["policies=[{kind: stage_rule}]", "evaluation.reference=stage_rule"]
    scn = load_scenario(path, extra)
    tuned, tsr, _ = tuned_and_tsr(scn, seeds, episodes)
    gains, tables = {}, {"nominal": tuned["stage_rule"]}
    for cond in scn.conditions[1:]:
        t_c, tsr_c, _ = tuned_and_tsr(only_condition(path, cond, extra), seeds, episodes)
        tables[cond.name] = t_c["stage_rule"]
        gains[cond.name] = tsr_c[(cond.name, "stage_rule")] - tsr[(cond.name, "stage_rule")]
    return gains, tables


@pytest.mark.slow
def test_latency_inflation_tuned_fixed_k_thinks_less_at_3x():
    """latency_inflation: the return-maximising fixed k tuned at 3x thinks less than the one
    tuned at 1x (each tuned on that condition's validation seeds, measured on its test seeds).

    Measured (2 seeds x 200 test episodes, grid k in [1, 2, 3, 5, 8]): k = 5 at 1x (1.25
    THINKs per episode, 21.9% of steps), k = 8 at 3x (1.08 THINKs, 20.0% of steps: only the
    first step): the 12 s deadline binds at 3x.
    """
    path = SCENARIOS / "latency_inflation.yaml"
    base = load_scenario(path)
    extra = [f"policies=[{json.dumps(fixed_entry(base))}]", "evaluation.reference=fixed"]
    ks, ri = {}, {}
    for cond in (base.conditions[0], base.conditions[-1]):
        tuned, _, summary = tuned_and_tsr(only_condition(path, cond, extra), 2, 200)
        ks[cond.name] = tuned["fixed"]["k"]
        ri[cond.name] = float(summary.set_index("policy").loc["fixed", "ri"])
    one, three = base.conditions[0].name, base.conditions[-1].name
    assert three == "latency_3.0x"
    assert ks[three] > ks[one], ks
    assert ri[three] < ri[one], ri


def fixed_entry(scn):
    return next(p for p in scn.policies if p.kind == "fixed").model_dump(mode="json")


@pytest.mark.slow
def test_budget_shock_costs_full_reasoning_ten_points():
    """budget_shock: Full Reasoning loses at least 10 TSR points under the shock.

    Measured: 92.1% -> 79.0% (13.1 points), SE of the paired loss 1.1 points at 1000
    episodes: the lower 99% bound (10.3 points) is above 10.
    """
    scn = load_scenario(SCENARIOS / "budget_shock.yaml", TWO)
    e = run_scenario(scn, seeds=4, episodes=250).episodes
    loss, se = paired(outcomes(e, "always", "no_shock").success,
                      outcomes(e, "always", "shock").success)
    assert loss >= 0.10, (loss, se)
    assert loss - 2.58 * se >= 0.10, (loss, se)


RUNTIME = ["runtime_delivery", "runtime_navigation", "runtime_inspection"]


@pytest.mark.slow
@pytest.mark.parametrize("name", RUNTIME)
def test_stage_rule_retuned_per_condition_beats_the_nominal_one_somewhere(name):
    """Each runtime scenario: in some condition the stage rule retuned there beats the one
    tuned at nominal by at least 3 TSR points on the same test episodes.

    Measured (2 seeds x 200 test episodes, slow_3x): delivery +5.5 points (the retuned rule
    drops the pick verification), navigation +16.2 (drops the verifier at complex junctions
    and the plan at detours), inspection +8.3 (stops verifying: never thinks).
    """
    gains, tables = stage_rule_retuned_gain(SCENARIOS / f"{name}.yaml", 2, 200)
    assert max(gains.values()) >= 0.03, (gains, tables)
