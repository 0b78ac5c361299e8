"""Token models: the 380-tokens-at-512 calibration, the cap, the abstract unit costs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from rarrl_des.sim.rng import BlockStream
from rarrl_des.sim.tokens import (
    DEFAULT_UNIT_RANGES,
    TokenModel,
    UnitCostModel,
    lognormal_capped_mean,
)

N = 200_000


def stream(seed: int) -> BlockStream:
    return BlockStream(np.random.default_rng(seed))


def draws(model, role: str, max_tokens: int, n: int = N, seed: int = 0) -> np.ndarray:
    s = stream(seed)
    return np.array([model.draw(role, max_tokens, s) for _ in range(n)])


def test_capped_mean_closed_form_against_numeric_integral():
    mu, sigma, cap = 5.4, 0.55, 512.0
    law = stats.lognorm(sigma, scale=math.exp(mu))
    numeric = law.expect(lambda x: x, lb=0.0, ub=cap) + cap * law.sf(cap)
    assert lognormal_capped_mean(mu, sigma, cap) == pytest.approx(numeric, rel=1e-7)


def test_512_token_calls_average_380_tokens():
    model = TokenModel()
    assert model.mean_total("planner", 512) == pytest.approx(380.0, rel=1e-9)
    assert model.mean_total("verifier", 512) == pytest.approx(380.0, rel=1e-9)
    x = draws(model, "planner", 512)
    assert (x[:, 0] == 120).all()
    total = x.sum(axis=1)
    assert total.mean() == pytest.approx(380.0, rel=0.02)
    assert total.mean() == pytest.approx(380.0, rel=0.005)  # the honest error is ~0.1%


@pytest.mark.parametrize("max_tokens", [64, 256, 512])
def test_completion_never_exceeds_cap_and_is_integer(max_tokens):
    x = draws(TokenModel(), "verifier", max_tokens, n=50_000, seed=1)
    completion = x[:, 1]
    assert completion.max() <= max_tokens
    assert completion.min() >= 1
    assert x.dtype.kind == "i"


def test_smaller_cap_averages_less_and_matches_analytic_mean():
    model = TokenModel()
    m256 = model.mean_total("planner", 256)
    assert m256 < model.mean_total("planner", 512)
    total = draws(model, "planner", 256, seed=2).sum(axis=1)
    assert total.mean() == pytest.approx(m256, rel=0.01)
    assert (total < 380).mean() > 0.5


def test_roles_with_different_prompts_are_each_calibrated():
    model = TokenModel({"planner": 200, "verifier": 60})
    for role, prompt in (("planner", 200), ("verifier", 60)):
        x = draws(model, role, 512, n=50_000, seed=3)
        assert (x[:, 0] == prompt).all()
        assert x.sum(axis=1).mean() == pytest.approx(380.0, rel=0.02)


def test_worst_case_is_prompt_plus_cap():
    model = TokenModel({"planner": 150, "verifier": 90})
    assert model.worst_case("planner", 512) == 662
    assert model.worst_case("verifier", 256) == 346
    assert (model.prompt("planner"), model.prompt("verifier")) == (150, 90)
    assert UnitCostModel().prompt("planner") == 0


def test_completion_cv_controls_spread():
    narrow = draws(TokenModel(completion_cv=0.2), "planner", 4096, n=50_000, seed=4)[:, 1]
    wide = draws(TokenModel(completion_cv=1.0), "planner", 4096, n=50_000, seed=4)[:, 1]
    assert narrow.std() / narrow.mean() == pytest.approx(0.2, rel=0.05)
    assert wide.std() / wide.mean() == pytest.approx(1.0, rel=0.05)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"mean_total_at_512": 100.0},  # below the prompt
        {"mean_total_at_512": 700.0},  # more than the cap allows
        {"completion_cv": 0.0},
        {"prompt_tokens": {}},
        {"prompt_tokens": {"planner": -3}},
    ],
)
def test_token_model_rejects_bad_parameters(kwargs):
    with pytest.raises(ValueError):
        TokenModel(**kwargs)


def test_unknown_role_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown role"):
        TokenModel().draw("critic", 512, stream(0))
    with pytest.raises(ValueError, match="unknown role"):
        TokenModel().worst_case("critic", 512)


def test_unit_costs_stay_in_their_ranges():
    model = UnitCostModel()
    for max_tokens, by_role in DEFAULT_UNIT_RANGES.items():
        for role, (lo, hi) in by_role.items():
            x = draws(model, role, max_tokens, n=20_000, seed=5)
            assert (x[:, 0] == 0).all()
            tok = x[:, 1]
            assert tok.min() >= round(lo * 40) and tok.max() <= round(hi * 40)
            assert tok.max() <= model.worst_case(role, max_tokens)
            assert tok.mean() == pytest.approx(model.mean_total(role, max_tokens), rel=0.01)
            assert tok.mean() == pytest.approx((lo + hi) / 2 * 40, rel=0.01)
            # Uniform over the range, not clumped.
            assert stats.kstest((tok / 40 - lo) / (hi - lo), "uniform").pvalue > 1e-3
    s = stream(6)
    units = [model.draw_units("planner", 512, s) for _ in range(1000)]
    assert 10.0 <= min(units) and max(units) <= 20.0


def test_unit_cost_level_must_exist():
    with pytest.raises(ValueError, match="no unit cost"):
        UnitCostModel().draw("planner", 1024, stream(0))
    with pytest.raises(ValueError):
        UnitCostModel({256: {"planner": (9.0, 5.0)}})
    with pytest.raises(ValueError):
        UnitCostModel(tokens_per_unit=0.0)
