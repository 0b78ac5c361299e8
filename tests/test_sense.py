"""Does the model say what the paper says? Full Reasoning vs No Reasoning, and the shock.

Paired comparisons on common random numbers; the standard errors quoted are those of the
paired differences at the sample sizes used here (measured when the tests were written).
"""

from __future__ import annotations

import numpy as np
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
    """runtime_delivery: TSR(always) - TSR(never) >= 20 points, at more LLM time.

    Measured: +32.8 points (97.0% vs 64.3%), SE of the paired difference 2.4 points at 400
    episodes: the lower 99% bound (26.6 points) is well above 20.
    """
    scn = load_scenario(SCENARIOS / "runtime_delivery.yaml", TWO)
    res = run_scenario(scn, seeds=4, episodes=100)
    e = res.episodes
    always, never = outcomes(e, "always", "default"), outcomes(e, "never", "default")
    gain, se = paired(always.success, never.success)
    assert gain >= 0.20, (gain, se)
    assert gain - 2.58 * se >= 0.20, (gain, se)
    # ... and it pays for it in LLM time and tokens.
    assert never.llm_time_s.sum() == 0 and never.tokens.sum() == 0
    assert always.llm_time_s.mean() > 3.0 and always.tokens.mean() > 1000
    s = res.summary.set_index("policy")
    assert s.loc["always", "tsr"] - s.loc["never", "tsr"] == gain
    assert s.loc["always", "llm_time_s"] > s.loc["never", "llm_time_s"]
    assert s.loc["always", "p_tsr"] < 1e-6


def test_budget_shock_hurts_full_reasoning_and_not_no_reasoning():
    """budget_shock: always loses TSR from no_shock to shock; never (no tokens) loses none.

    Measured: always 94.3% -> 89.9% (-4.4 points), SE of the paired loss 0.66 points at 1000
    episodes (6.6 SE); never is identical episode by episode. Reasoning rate of always in
    shocked episodes: 100% of steps before the shock, 27% after.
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
    assert shocked.shock_time_s.between(2.0, 6.0).all()
    rate_before = shocked.ri_before_shock.sum() / shocked.steps_before_shock.sum()
    rate_after = shocked.ri_after_shock.sum() / shocked.steps_after_shock.sum()
    assert rate_before > 0.99 and rate_after < rate_before - 0.2
