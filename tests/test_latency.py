"""Latency models: calibration to (mean, p95), the inflation and cv_scale knobs, the factory."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from rarrl_des.sim.latency import (
    EmpiricalLatency,
    ExponentialLatency,
    GammaLatency,
    HeavyTailMixture,
    LognormalLatency,
    TokenLinearLatency,
    WeibullLatency,
    lognormal_params_from_mean_p95,
    weibull_shape_from_cv,
)
from rarrl_des.sim.latency_build import make_latency_model
from rarrl_des.sim.rng import BlockStream

N = 200_000


def stream(seed: int) -> BlockStream:
    return BlockStream(np.random.default_rng(seed))


def draw(model, n: int = N, seed: int = 0, tokens: int = 0) -> np.ndarray:
    s = stream(seed)
    return np.fromiter((model.sample(s, tokens) for _ in range(n)), float, n)


def test_lognormal_closed_form_matches_design_numbers():
    mu, sigma = lognormal_params_from_mean_p95(0.82, 1.34)
    assert sigma == pytest.approx(0.3321, abs=1e-4)
    assert mu == pytest.approx(-0.2536, abs=1e-4)
    # The two defining equations hold exactly.
    assert math.exp(mu + sigma**2 / 2) == pytest.approx(0.82, rel=1e-12)
    assert stats.lognorm.ppf(0.95, sigma, scale=math.exp(mu)) == pytest.approx(1.34, rel=1e-9)
    assert LognormalLatency().std_s == pytest.approx(0.280, abs=5e-4)


@pytest.mark.parametrize(("mean", "p95"), [(0.82, 0.82), (0.82, 0.5), (1.0, 4.0), (-1.0, 2.0)])
def test_lognormal_fit_rejects_impossible_targets(mean, p95):
    with pytest.raises(ValueError):
        lognormal_params_from_mean_p95(mean, p95)


def test_default_lognormal_reproduces_paper_mean_and_p95():
    x = draw(LognormalLatency())
    assert x.mean() == pytest.approx(0.82, rel=0.01)
    assert np.quantile(x, 0.95) == pytest.approx(1.34, rel=0.02)
    # Shape check, not only two moments: the sample follows the fitted law.
    mu, sigma = lognormal_params_from_mean_p95(0.82, 1.34)
    assert stats.kstest(x[:20_000], "lognorm", args=(sigma, 0, math.exp(mu))).pvalue > 0.01


MODELS = {
    "lognormal": lambda **kw: LognormalLatency(0.82, 1.34, **kw),
    "gamma": lambda **kw: GammaLatency(0.82, 0.27, **kw),
    "weibull": lambda **kw: WeibullLatency(0.82, 0.27, **kw),
}


@pytest.mark.parametrize("name", sorted(MODELS))
def test_inflation_multiplies_mean_and_std(name):
    base, inflated = MODELS[name](), MODELS[name](inflation=1.5)
    assert inflated.mean_s == pytest.approx(1.5 * base.mean_s, rel=1e-12)
    x = draw(inflated, seed=1)
    assert x.mean() == pytest.approx(1.5 * 0.82, rel=0.01)
    assert x.std() == pytest.approx(1.5 * base.std_s, rel=0.02)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_cv_scale_doubles_std_at_constant_mean(name):
    base, wide = MODELS[name](), MODELS[name](cv_scale=2.0)
    assert wide.mean_s == pytest.approx(base.mean_s, rel=1e-12)
    assert wide.std_s == pytest.approx(2.0 * base.std_s, rel=1e-9)
    x = draw(wide, seed=2)
    assert x.mean() == pytest.approx(0.82, rel=0.01)
    assert x.std() == pytest.approx(2.0 * base.std_s, rel=0.02)


@pytest.mark.parametrize(("mean", "std"), [(0.82, 0.27), (2.0, 0.5), (0.82, 1.6)])
def test_gamma_and_weibull_mean_and_std(mean, std):
    for model in (GammaLatency(mean, std), WeibullLatency(mean, std)):
        assert model.mean_s == pytest.approx(mean, rel=1e-12)
        assert model.std_s == pytest.approx(std, rel=1e-9)
        x = draw(model, seed=3)
        assert x.mean() == pytest.approx(mean, rel=0.01)
        assert x.std() == pytest.approx(std, rel=0.02)


@pytest.mark.parametrize("shape", [0.4, 1.0, 9.2, 40.0])
def test_gamma_sampler_follows_gamma_law(shape):
    """Marsaglia-Tsang (and the shape < 1 boost) against scipy's CDF."""
    cv = 1.0 / math.sqrt(shape)
    model = GammaLatency(1.0, cv)
    x = draw(model, n=20_000, seed=4)
    assert stats.kstest(x, "gamma", args=(shape, 0, 1.0 / shape)).pvalue > 0.01


def test_weibull_shape_and_sampler():
    k = weibull_shape_from_cv(0.27 / 0.82)
    model = WeibullLatency(0.82, 0.27)
    assert model.shape == pytest.approx(k)
    assert stats.weibull_min.std(k, scale=model.scale) == pytest.approx(0.27, rel=1e-9)
    x = draw(model, n=20_000, seed=5)
    assert stats.kstest(x, "weibull_min", args=(k, 0, model.scale)).pvalue > 0.01


def test_exponential_model():
    x = draw(ExponentialLatency(2.0, inflation=1.5), seed=6)
    assert x.mean() == pytest.approx(3.0, rel=0.01)
    assert x.std() == pytest.approx(3.0, rel=0.02)


def test_empirical_replays_samples():
    trace = stats.lognorm.rvs(0.4, scale=0.7, size=300, random_state=7)
    model = EmpiricalLatency(trace)
    x = draw(model, seed=8)
    assert model.mean_s == pytest.approx(trace.mean(), rel=1e-12)
    assert x.mean() == pytest.approx(trace.mean(), rel=0.01)
    assert set(np.unique(x)) <= set(trace)  # only replays values it was given
    assert len(np.unique(x)) == len(np.unique(trace))  # and all of them


def test_empirical_knobs():
    trace = stats.lognorm.rvs(0.15, scale=0.8, size=300, random_state=9)
    m, sd = trace.mean(), trace.std()
    wide = EmpiricalLatency(trace, cv_scale=2.0)  # no value hits the floor at this spread
    assert min(wide.values) > 0.01 * m
    assert wide.mean_s == pytest.approx(m, rel=1e-12)
    assert wide.std_s == pytest.approx(2.0 * sd, rel=1e-9)
    x = draw(wide, seed=10)
    assert x.mean() == pytest.approx(m, rel=0.01)
    assert x.std() == pytest.approx(2.0 * sd, rel=0.02)
    # A spread so wide that the floor binds: the mean is still exact, the std falls short.
    very = EmpiricalLatency(trace, cv_scale=16.0)
    assert very.mean_s == pytest.approx(m, rel=1e-12)
    assert min(very.values) > 0.0
    assert very.std_s < 16.0 * sd
    assert EmpiricalLatency(trace, inflation=1.5).mean_s == pytest.approx(1.5 * m, rel=1e-12)


def test_heavy_tail_mixture_mean_matches_analytic():
    base = LognormalLatency()
    mix = HeavyTailMixture(base, p=0.05, scale=5.0)
    assert mix.mean_s == pytest.approx(0.82 * (0.95 + 0.05 * 5.0), rel=1e-12)
    x = draw(mix, seed=11)
    assert x.mean() == pytest.approx(mix.mean_s, rel=0.01)
    assert x.std() == pytest.approx(mix.std_s, rel=0.03)
    mu, sigma = lognormal_params_from_mean_p95(0.82, 1.34)
    tail = 0.95 * stats.lognorm.sf(2.0, sigma, scale=math.exp(mu))
    tail += 0.05 * stats.lognorm.sf(2.0 / 5.0, sigma, scale=math.exp(mu))
    assert np.mean(x > 2.0) == pytest.approx(tail, rel=0.03)  # the slow calls


def test_token_linear_adds_per_token_time():
    lin = TokenLinearLatency(LognormalLatency(0.3, 0.5), tpot_s=0.002)
    s1, s2 = stream(12), stream(12)
    a = [lin.sample(s1, 200) for _ in range(100)]
    b = [lin.ttft.sample(s2) + 200 * 0.002 for _ in range(100)]
    assert a == b
    assert lin.mean_for(200) == pytest.approx(0.3 + 0.4)
    assert lin.mean_s == pytest.approx(0.3)


def test_factory_builds_each_distribution():
    assert isinstance(make_latency_model("lognormal"), LognormalLatency)
    ln = make_latency_model("lognormal")
    assert (ln.mean_s, ln.p95_s) == (pytest.approx(0.82), pytest.approx(1.34))
    # With only a mean, the paper's relative spread is kept.
    assert make_latency_model("lognormal", mean_s=1.64).p95_s == pytest.approx(2.68)
    g = make_latency_model("gamma", inflation=1.5, cv_scale=2.0)
    assert (g.mean_s, g.std_s) == (pytest.approx(1.23), pytest.approx(1.5 * 2 * 0.27))
    assert make_latency_model("weibull", std_s=0.4).std_s == pytest.approx(0.4)
    assert make_latency_model("exponential", mean_s=2.0).std_s == 2.0
    e = make_latency_model("empirical", samples=[0.5, 1.0, 1.5])
    assert e.mean_s == pytest.approx(1.0)
    assert make_latency_model("empirical", samples=[0.5, 1.5], mean_s=2.0).mean_s == 2.0


@pytest.mark.parametrize("dist", ["gamma", "weibull"])
def test_factory_fits_gamma_and_weibull_to_p95(dist):
    model = make_latency_model(dist, mean_s=0.82, p95_s=1.34)
    if dist == "gamma":
        k = model.shape
        p95 = stats.gamma.ppf(0.95, k, scale=model.scale)
    else:
        p95 = stats.weibull_min.ppf(0.95, model.shape, scale=model.scale)
    assert model.mean_s == pytest.approx(0.82)
    assert p95 == pytest.approx(1.34, rel=1e-6)


def test_factory_wrappers():
    m = make_latency_model("lognormal", heavy_tail={"p": 0.1, "scale": 3.0})
    assert isinstance(m, HeavyTailMixture)
    assert m.mean_s == pytest.approx(0.82 * 1.2)
    t = make_latency_model("lognormal", inflation=2.0, token_linear={"tpot_s": 0.001})
    assert isinstance(t, TokenLinearLatency)
    assert t.tpot_s == pytest.approx(0.002)  # the provider is slower per token too
    assert t.mean_for(100) == pytest.approx(1.64 + 0.2)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"dist": "normal"},
        {"dist": "lognormal", "mean_s": -1.0},
        {"dist": "lognormal", "p95_s": 0.5},
        {"dist": "lognormal", "p95_s": 1.3, "std_s": 0.3},
        {"dist": "gamma", "std_s": 0.0},
        {"dist": "weibull", "inflation": 0.0},
        {"dist": "lognormal", "cv_scale": -2.0},
        {"dist": "empirical"},
        {"dist": "empirical", "samples": []},
        {"dist": "empirical", "samples": [0.5, -1.0]},
        {"dist": "empirical", "samples": [0.5], "std_s": 0.1},
        {"dist": "gamma", "samples": [0.5]},
        {"dist": "exponential", "cv_scale": 2.0},
        {"dist": "lognormal", "heavy_tail": {"p": 1.5, "scale": 2.0}},
        {"dist": "lognormal", "heavy_tail": {"p": 0.1}},
        {"dist": "lognormal", "token_linear": {"tpot": 0.1}},
        {"dist": "lognormal", "token_linear": {"tpot_s": -0.1}},
    ],
)
def test_factory_rejects_bad_parameters(kwargs):
    with pytest.raises(ValueError):
        make_latency_model(**kwargs)


def test_same_stream_seed_gives_same_samples():
    for model in (LognormalLatency(), GammaLatency(0.82, 1.5), WeibullLatency()):
        assert draw(model, 1000, seed=13).tolist() == draw(model, 1000, seed=13).tolist()
