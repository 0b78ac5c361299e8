"""The endpoint as a queue: Poisson arrivals + exponential service must give M/M/c theory.

Three checks:
- the Erlang-C formula used here agrees with the M/M/1 closed form and the factorial form;
- on one sample path, the endpoint's waits equal the Kiefer-Wolfowitz recursion for a FIFO
  c-server queue fed the same arrivals and service times (exact, to rounding);
- mean waits over long runs are within 3% of Erlang C at utilization 0.5 and 0.8 for
  c = 1, 2, 4. The estimator is the sample mean corrected by two control variates with known
  means (the sample means of service and interarrival times, coefficients fitted on 40 batch
  means). Run lengths were sized from 40 independent replications so that the estimator's
  standard deviation is about 1.2% in every case: 3% is about 2.5 sigma.
"""

from __future__ import annotations

import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
import simpy

from rarrl_des.sim.endpoint import LLMEndpoint
from rarrl_des.sim.latency import ExponentialLatency
from rarrl_des.sim.rng import EpisodeStreams
from rarrl_des.sim.tokens import TokenModel

WARMUP = 2_000  # customers discarded; the relaxation time at rho 0.8 is ~100 services
#: (servers, utilization) -> customers measured, sized for a ~1.2% standard deviation.
CASES = {
    (1, 0.5): 120_000,
    (1, 0.8): 400_000,
    (2, 0.5): 200_000,
    (2, 0.8): 450_000,
    (4, 0.5): 550_000,
    (4, 0.8): 750_000,
}


def erlang_c(c: int, a: float) -> float:
    """Probability of waiting in M/M/c with offered load ``a = lam/mu`` (via Erlang B)."""
    b = 1.0
    for k in range(1, c + 1):
        b = a * b / (k + a * b)
    rho = a / c
    return b / (1.0 - rho * (1.0 - b))


def mmc_mean_wait(c: int, lam: float, mu: float) -> float:
    return erlang_c(c, lam / mu) / (c * mu - lam)


def test_erlang_c_formula():
    for rho in (0.1, 0.5, 0.8, 0.95):
        assert erlang_c(1, rho) == pytest.approx(rho)
        assert mmc_mean_wait(1, rho, 1.0) == pytest.approx(rho / (1.0 - rho))
    for c in (2, 3, 4, 8):
        for rho in (0.3, 0.5, 0.8):
            a = rho * c
            head = sum(a**k / math.factorial(k) for k in range(c))
            tail = a**c / math.factorial(c) / (1.0 - rho)
            assert erlang_c(c, a) == pytest.approx(tail / (head + tail), rel=1e-12)
    assert erlang_c(2, 1.0) == pytest.approx(1.0 / 3.0)  # textbook value


def simulate(c: int, rho: float, n: int, warmup: int, seed: int):
    """Poisson(lam = rho*c) arrivals, Exp(1) service, stats reset after ``warmup`` arrivals.

    Returns per-customer arrays in arrival order (= service order under FIFO) and the
    endpoint. Only floats are kept per customer: holding 10^6 result objects would make the
    garbage collector, not the simulation, dominate the run time.
    """
    env = simpy.Environment()
    streams = EpisodeStreams.from_seed(seed)
    ep = LLMEndpoint(
        env, ExponentialLatency(1.0), TokenModel(), streams.llm_latency, streams.llm_tokens,
        concurrency=c,
    )  # fmt: skip
    lam = rho * c
    arrivals = streams.durations
    total = warmup + n
    gaps = [0.0] * total
    t_request = [0.0] * total
    wait = [0.0] * total
    service = [0.0] * total
    t_end = [0.0] * total

    def client(i):
        r = yield from ep.call("planner", 512)
        t_request[i], wait[i], service[i], t_end[i] = r.t_request, r.wait_s, r.service_s, env.now

    def source():
        for i in range(total):
            gap = arrivals.exponential() / lam
            gaps[i] = gap
            yield env.timeout(gap)
            if i == warmup:
                ep.reset_stats()
            env.process(client(i))

    env.process(source())
    env.run()
    arrays = {k: np.array(v) for k, v in
              (("gap", gaps), ("t_request", t_request), ("wait", wait), ("service", service),
               ("t_end", t_end))}  # fmt: skip
    return arrays, ep


def kiefer_wolfowitz_waits(t_arrival: np.ndarray, service: np.ndarray, c: int) -> np.ndarray:
    """FIFO c-server waits: each customer takes the server that frees first."""
    free_at = [0.0] * c
    out = np.empty(len(t_arrival))
    for i, (t, s) in enumerate(zip(t_arrival, service, strict=True)):
        j = min(range(c), key=free_at.__getitem__)
        start = max(t, free_at[j])
        out[i] = start - t
        free_at[j] = start + s
    return out


@pytest.mark.parametrize("c", [1, 2, 4])
def test_waits_follow_the_fifo_multiserver_recursion_exactly(c):
    run, _ = simulate(c, 0.9, 3_000, 0, seed=100 + c)
    assert (run["wait"] > 0).mean() > 0.3  # a busy queue, so the check has teeth
    np.testing.assert_allclose(np.cumsum(run["gap"]), run["t_request"], rtol=1e-12)
    expected = kiefer_wolfowitz_waits(run["t_request"], run["service"], c)
    np.testing.assert_allclose(run["wait"], expected, rtol=0, atol=1e-9)


def controlled_mean(wait, service, gaps, mean_s, mean_gap, batches=40):
    """Mean wait with control variates: subtract beta . (sample means - their expectations)."""
    m = len(wait) // batches * batches
    wb, sb, gb = (x[:m].reshape(batches, -1).mean(axis=1) for x in (wait, service, gaps))
    x = np.column_stack([sb - sb.mean(), gb - gb.mean()])
    beta = np.linalg.lstsq(x, wb - wb.mean(), rcond=None)[0]
    return wait.mean() - beta @ np.array([service.mean() - mean_s, gaps.mean() - mean_gap])


def _run_case(case):
    (c, rho), n = case
    run, ep = simulate(c, rho, n, WARMUP, seed=1000 * c + int(rho * 10))
    wait, service, gaps = (run[k][WARMUP:] for k in ("wait", "service", "gap"))
    est = controlled_mean(wait, service, gaps, 1.0, 1.0 / (rho * c))
    # The endpoint's statistics cover the calls that ended after the reset.
    t_reset = run["t_request"][WARMUP]
    counted = run["wait"][run["t_end"] >= t_reset]
    return (c, rho), {
        "raw": float(wait.mean()),
        "controlled": float(est),
        "p_wait": float((wait > 0).mean()),
        "utilization": ep.utilization(),
        "stats": (ep.stats.n_calls, ep.stats.mean_wait_s),
        "counted": (len(counted), float(counted.mean())),
    }


@pytest.fixture(scope="module")
def queue_runs():
    """All cases, on two worker processes where fork is available (the runs dominate)."""
    if "fork" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("fork")
        with ProcessPoolExecutor(max_workers=2, mp_context=ctx) as pool:
            # Largest first, so the two workers finish together.
            order = sorted(CASES.items(), key=lambda kv: -kv[1])
            return dict(pool.map(_run_case, order))
    return dict(map(_run_case, CASES.items()))


@pytest.mark.slow  # its fixture simulates every queue case (minutes)
@pytest.mark.parametrize(("c", "rho"), sorted(CASES))
def test_mean_wait_matches_erlang_c(queue_runs, c, rho):
    run = queue_runs[(c, rho)]
    theory = mmc_mean_wait(c, rho * c, 1.0)
    assert run["controlled"] == pytest.approx(theory, rel=0.03)
    # The raw mean has about 1.4x the spread: a looser, independent sanity bound.
    assert run["raw"] == pytest.approx(theory, rel=0.06)
    # The endpoint's own running statistics agree with the per-call records.
    assert run["stats"][0] == run["counted"][0]
    assert run["stats"][1] == pytest.approx(run["counted"][1], rel=1e-9)
    assert run["utilization"] == pytest.approx(rho, rel=0.02)
    assert run["p_wait"] == pytest.approx(erlang_c(c, rho * c), rel=0.05)
