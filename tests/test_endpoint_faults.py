"""Endpoint faults: rate limits over sliding windows, backoff, timeouts, outages, transients."""

from __future__ import annotations

import math

import numpy as np
import pytest
import simpy
from scipy import stats

from rarrl_des.sim.endpoint import LLMEndpoint
from rarrl_des.sim.faults import EndpointFaults, SlidingWindowLimiter
from rarrl_des.sim.latency import LognormalLatency, lognormal_params_from_mean_p95
from rarrl_des.sim.rng import EpisodeStreams
from rarrl_des.sim.tokens import TokenModel


class ConstLatency:
    """Test model: every service takes ``t`` seconds."""

    def __init__(self, t: float) -> None:
        self.mean_s = t
        self.std_s = 0.0

    def sample(self, stream, completion_tokens=0):
        return self.mean_s


class FixedTokens:
    """Test model: 100 prompt + 50 completion tokens per call."""

    def draw(self, role, max_tokens, stream):
        return 100, 50

    def prompt(self, role):
        return 100

    def worst_case(self, role, max_tokens):
        return 100 + max_tokens

    def mean_total(self, role, max_tokens):
        return 150.0


def endpoint(env, faults, latency=None, tokens=None, seed=0, **kw):
    s = EpisodeStreams.from_seed(seed)
    return LLMEndpoint(
        env, latency or ConstLatency(1.0), tokens or FixedTokens(), s.llm_latency, s.llm_tokens,
        faults=faults, fault_stream=s.faults, **kw,
    )  # fmt: skip


def call_at(env, ep, at, out, role="planner", max_tokens=512):
    def proc():
        yield env.timeout(at)
        out.append((yield from ep.call(role, max_tokens)))

    return env.process(proc())


def calls_every(env, ep, n, dt, out):
    """One call every ``dt`` seconds, ``n`` in all (a source process, not n processes)."""

    def client():
        out.append((yield from ep.call("planner", 512)))

    def source():
        for _ in range(n):
            env.process(client())
            yield env.timeout(dt)

    env.process(source())


# -- rate limits ------------------------------------------------------------------------


def max_in_window(times, amounts, window=60.0):
    """Largest total of ``amounts`` admitted in any half-open window [t, t + window)."""
    times = np.asarray(times)
    amounts = np.asarray(amounts, float)
    csum = np.concatenate([[0.0], np.cumsum(amounts)])
    # Every window's worst case starts at an admission.
    ends = np.searchsorted(times, times + window, side="left")
    starts = np.arange(len(times))
    return float((csum[ends] - csum[starts]).max())


@pytest.mark.parametrize(("rpm", "tpm"), [(40, 1e9), (1e9, 12_000), (30, 15_000)])
def test_rate_limits_hold_in_every_sliding_window(rpm, tpm):
    """Many greedy clients for two simulated hours: no 60 s window exceeds either limit."""
    env = simpy.Environment()
    faults = EndpointFaults(rpm=rpm, tpm=tpm, max_retries=3, base_s=0.5, jitter="full")
    ep = endpoint(env, faults, LognormalLatency(), TokenModel(), concurrency=8)
    ep.admission_log = []
    results = []
    s = EpisodeStreams.from_seed(1)

    def client(i):
        while env.now < 7200.0:
            results.append((yield from ep.call("planner" if i % 2 else "verifier", 512)))
            yield env.timeout(2.0 * s.durations.random())

    for i in range(25):
        env.process(client(i))
    env.run()
    times = [t for t, _, _ in ep.admission_log]
    amounts = [a for _, _, a in ep.admission_log]
    assert times == sorted(times)
    assert max_in_window(times, np.ones(len(times))) <= rpm
    assert max_in_window(times, amounts) <= tpm
    # Not vacuous: clients were turned away, and the binding limit is nearly used up.
    assert ep.stats.n_rejected > 100
    per_min = min(rpm, tpm / 632.0)  # every call counts 120 + 512 tokens
    assert len(times) >= 0.9 * per_min * 120
    assert any(r.attempts > 1 for r in results)
    for r in results:
        assert r.latency_s == pytest.approx(r.wait_s + r.service_s + r.backoff_s)
        if r.error == "rate_limited" and r.attempts == 1:
            assert r.tokens == 0


def test_retry_after_is_time_until_capacity():
    """rpm 2: the third call at t=0 is told to come back when the first admission expires."""
    env = simpy.Environment()
    ep = endpoint(env, EndpointFaults(rpm=2, max_retries=1, base_s=0.0, jitter="none"))
    out: list = []
    for _ in range(3):
        call_at(env, ep, 0.0, out)
    env.run()
    third = out[-1]
    assert third.ok and third.attempts == 2
    assert third.backoff_s == pytest.approx(60.0, abs=1e-6)
    assert third.latency_s == pytest.approx(61.0, abs=1e-6)
    assert third.wait_s == 0.0  # the slot was free by then
    assert ep.stats.n_rejected == 1


def test_retry_after_is_max_with_own_backoff():
    env = simpy.Environment()
    faults = EndpointFaults(rpm=1, max_retries=1, base_s=100.0, max_backoff_s=200.0, jitter="none")
    ep = endpoint(env, faults)
    out: list = []
    call_at(env, ep, 0.0, out)
    call_at(env, ep, 30.0, out)
    env.run()
    assert out[1].backoff_s == pytest.approx(100.0)  # 100 s backoff > 30 s retry-after


def test_failed_attempts_count_against_the_limit():
    env = simpy.Environment()
    faults = EndpointFaults(rpm=3, p_transient=1.0, max_retries=6, base_s=0.15, factor=1.0,
                            jitter="none")  # fmt: skip
    ep = endpoint(env, faults)
    ep.admission_log = []
    out: list = []
    call_at(env, ep, 0.0, out)
    env.run()
    r = out[0]
    admitted = [t for t, _, _ in ep.admission_log]
    # Attempts at 0, 0.25, 0.5 fail and fill the minute; the one at 0.75 gets a 429 and comes
    # back when the first admission expires, at 60; then 60.25 and 60.5.
    assert admitted == pytest.approx([0.0, 0.25, 0.5, 60.0, 60.25, 60.5], abs=1e-6)
    assert not r.ok and r.error == "transient" and r.attempts == 7
    assert r.prompt_tokens == 6 * 100  # the rejected attempt spent nothing
    assert ep.stats.n_rejected == 1


def test_request_larger_than_token_limit_fails_at_once():
    env = simpy.Environment()
    ep = endpoint(env, EndpointFaults(tpm=500, max_retries=5))
    out: list = []
    call_at(env, ep, 0.0, out, max_tokens=512)  # counts 612 tokens > 500
    env.run()
    r = out[0]
    assert (r.ok, r.error, r.attempts, r.latency_s, r.tokens) == (False, "rate_limited", 1, 0, 0)


def test_limiter_unit():
    lim = SlidingWindowLimiter(10, 60.0)
    assert lim.retry_after(0.0, 6) == 0.0
    lim.admit(0.0, 6)
    assert lim.retry_after(5.0, 4) == 0.0
    lim.admit(5.0, 4)
    assert lim.retry_after(10.0, 3) == pytest.approx(50.0, abs=1e-6)  # after the 6 expire
    assert lim.retry_after(10.0, 7) == pytest.approx(55.0, abs=1e-6)  # needs both gone
    assert lim.retry_after(60.0 + 1e-9, 6) == 0.0
    assert lim.retry_after(0.0, 11) == math.inf


# -- backoff ----------------------------------------------------------------------------


def test_backoff_exact_without_jitter():
    """Every attempt fails after 10% of a 1 s service; delays 0.5, 1, 2 then the 3 s cap."""
    env = simpy.Environment()
    faults = EndpointFaults(p_transient=1.0, max_retries=4, base_s=0.5, factor=2.0,
                            max_backoff_s=3.0, jitter="none")  # fmt: skip
    ep = endpoint(env, faults)
    out: list = []
    call_at(env, ep, 0.0, out)
    env.run()
    r = out[0]
    assert [faults.backoff_s(n, None) for n in range(5)] == [0.5, 1.0, 2.0, 3.0, 3.0]
    assert (r.ok, r.error, r.attempts) == (False, "transient", 5)
    assert r.backoff_s == pytest.approx(0.5 + 1.0 + 2.0 + 3.0)
    assert r.service_s == pytest.approx(5 * 0.1)
    assert r.latency_s == pytest.approx(7.0)
    assert env.now == pytest.approx(7.0)
    # Prompts of the five attempts that reached the model are spent; no completion.
    assert (r.prompt_tokens, r.completion_tokens, r.tokens) == (500, 0, 500)


def test_backoff_large_attempt_numbers_hit_the_cap_without_overflow():
    f = EndpointFaults(base_s=0.5, factor=10.0, max_backoff_s=8.0, jitter="none")
    assert f.backoff_s(10_000, None) == 8.0


@pytest.mark.parametrize(("jitter", "lo", "hi"), [("full", 0.0, 1.0), ("equal", 0.5, 1.0)])
def test_backoff_jitter_within_bounds(jitter, lo, hi):
    f = EndpointFaults(base_s=0.5, factor=2.0, max_backoff_s=4.0, jitter=jitter)
    s = EpisodeStreams.from_seed(2).faults
    for n in range(6):
        d = f.backoff_cap_s(n)
        x = np.array([f.backoff_s(n, s) for _ in range(4000)])
        assert (x >= lo * d).all() and (x <= hi * d).all()
        assert stats.kstest((x / d - lo) / (hi - lo), "uniform").pvalue > 1e-3
    # Through the endpoint: a call's total backoff stays within the summed bounds.
    env = simpy.Environment()
    faults = EndpointFaults(p_transient=1.0, max_retries=3, base_s=0.5, factor=2.0,
                            max_backoff_s=4.0, jitter=jitter)  # fmt: skip
    ep = endpoint(env, faults)
    out: list = []
    for k in range(50):
        call_at(env, ep, 100.0 * k, out)
    env.run()
    caps = sum(faults.backoff_cap_s(n) for n in range(3))
    for r in out:
        assert lo * caps - 1e-12 <= r.backoff_s <= hi * caps + 1e-12
        assert r.latency_s == pytest.approx(r.wait_s + r.service_s + r.backoff_s)
    assert len({round(r.backoff_s, 9) for r in out}) > 40  # jitter does vary


# -- timeouts, transients, outages ------------------------------------------------------


def test_timeouts_cut_latency_at_timeout():
    env = simpy.Environment()
    faults = EndpointFaults(timeout_s=1.0, max_retries=0)
    ep = endpoint(env, faults, LognormalLatency(), TokenModel(), concurrency=100_000)
    out: list = []
    calls_every(env, ep, 10_000, 0.01, out)
    env.run()
    lat = np.array([r.latency_s for r in out])
    timed_out = np.array([r.error == "timeout" for r in out])
    assert lat.max() <= 1.0 + 1e-12
    assert lat[timed_out] == pytest.approx(np.ones(timed_out.sum()), abs=1e-9)
    mu, sigma = lognormal_params_from_mean_p95(0.82, 1.34)
    p_over = stats.lognorm.sf(1.0, sigma, scale=math.exp(mu))
    assert timed_out.mean() == pytest.approx(p_over, abs=4 * math.sqrt(p_over / len(out)))
    for r in out:
        if r.error == "timeout":
            assert not r.ok and r.tokens == r.prompt_tokens == 120 and r.completion_tokens == 0
        else:
            assert r.ok and r.tokens == 120 + r.completion_tokens


def test_timeout_then_retry_succeeds():
    class TwoStep(ConstLatency):
        def __init__(self):
            super().__init__(0.0)
            self.times = iter([5.0, 0.5])

        def sample(self, stream, completion_tokens=0):
            return next(self.times)

    env = simpy.Environment()
    ep = endpoint(env, EndpointFaults(timeout_s=2.0, max_retries=1, base_s=1.0, jitter="none"),
                  TwoStep())  # fmt: skip
    out: list = []
    call_at(env, ep, 0.0, out)
    env.run()
    r = out[0]
    assert (r.ok, r.error, r.attempts) == (True, None, 2)
    assert (r.service_s, r.backoff_s, r.latency_s) == (2.5, 1.0, 3.5)
    assert (r.prompt_tokens, r.completion_tokens, r.tokens) == (200, 50, 250)


def test_transient_error_rate():
    env = simpy.Environment()
    ep = endpoint(env, EndpointFaults(p_transient=0.2, max_retries=0), concurrency=10_000)
    out: list = []
    calls_every(env, ep, 5_000, 0.01, out)
    env.run()
    failed = np.array([r.error == "transient" for r in out])
    assert failed.mean() == pytest.approx(0.2, abs=4 * math.sqrt(0.2 * 0.8 / len(out)))
    assert all(r.service_s == pytest.approx(0.1) for r in np.array(out)[failed])


def test_outage_rejects_calls_inside_the_window():
    env = simpy.Environment()
    ep = endpoint(env, EndpointFaults(outages=[(10.0, 20.0)], max_retries=0), concurrency=50)
    out: list = []
    for t in np.arange(0.0, 30.0, 0.5):
        call_at(env, ep, float(t), out)
    env.run()
    for r in out:
        inside = 10.0 <= r.t_request < 20.0
        assert r.ok != inside
        if inside:
            assert (r.error, r.latency_s, r.tokens, r.attempts) == ("outage", 0.0, 0, 1)
        else:
            assert r.latency_s == 1.0
    assert ep.stats.errors["outage"] == 20


def test_outage_retries_per_policy():
    env = simpy.Environment()
    faults = EndpointFaults(outages=[(10.0, 20.0)], max_retries=3, base_s=4.0, jitter="none")
    ep = endpoint(env, faults)
    out: list = []
    call_at(env, ep, 15.0, out)
    env.run()
    r = out[0]
    # Fails at 15 and at 19 (after 4 s), succeeds at 27 (after 8 s more).
    assert (r.ok, r.attempts, r.backoff_s, r.latency_s) == (True, 3, 12.0, 13.0)


def test_queued_call_fails_when_its_slot_frees_inside_an_outage():
    env = simpy.Environment()
    ep = endpoint(env, EndpointFaults(outages=[(2.0, 3.0)], max_retries=0), ConstLatency(2.5))
    out: list = []
    call_at(env, ep, 0.0, out)
    call_at(env, ep, 1.0, out)
    env.run()
    first, second = out
    assert first.ok and first.latency_s == 2.5  # already in service: finishes
    assert (second.ok, second.error, second.wait_s, second.latency_s) == (
        False, "outage", 1.5, 1.5,
    )  # fmt: skip


def test_worst_case_tokens_cover_retried_prompts():
    """A call never spends more than ``worst_case_tokens``, so a reservation is safe."""
    env = simpy.Environment()
    plain = endpoint(env, None, LognormalLatency(), TokenModel())
    assert plain.worst_case_tokens("planner", 512) == 632
    rate_only = EndpointFaults(rpm=10, max_retries=3, jitter="none")
    assert endpoint(env, rate_only).worst_case_tokens("planner", 512) == 612  # 429s cost 0
    faults = EndpointFaults(timeout_s=0.9, p_transient=0.3, max_retries=3, jitter="none")
    ep = endpoint(env, faults, LognormalLatency(), TokenModel(), concurrency=1000)
    worst = ep.worst_case_tokens("planner", 512)
    assert worst == 632 + 3 * 120
    out: list = []
    calls_every(env, ep, 3000, 0.05, out)
    env.run()
    assert max(r.tokens for r in out) <= worst
    assert max(r.attempts for r in out) == 4
    assert any(r.ok and r.attempts == 4 for r in out)  # spent three prompts, then succeeded


# -- equivalence, determinism, configuration --------------------------------------------


def _mixed_run(faults, seed=7):
    env = simpy.Environment()
    ep = endpoint(env, faults, LognormalLatency(), TokenModel(), seed=seed, concurrency=2)
    out: list = []
    s = EpisodeStreams.from_seed(seed + 100)

    def robot(i):
        for k in range(60):
            out.append((yield from ep.call("planner" if k % 2 else "verifier", 512, i % 3)))
            yield env.timeout(s.durations.random())

    for i in range(5):
        env.process(robot(i))
    env.run()
    return out


def test_inactive_faults_match_the_plain_path():
    assert _mixed_run(None) == _mixed_run(EndpointFaults())


def test_same_seeds_same_results_with_every_fault_on():
    faults = EndpointFaults(timeout_s=1.2, p_transient=0.1, rpm=30, tpm=15_000, max_retries=2,
                            outages=[(50.0, 80.0)])  # fmt: skip
    a, b = _mixed_run(faults), _mixed_run(faults)
    assert a == b
    assert {r.error for r in a} >= {None, "timeout", "transient", "rate_limited", "outage"}
    for r in a:
        assert r.latency_s == pytest.approx(r.wait_s + r.service_s + r.backoff_s)
        assert r.ok == (r.error is None)
    assert _mixed_run(faults, seed=8) != a


@pytest.mark.parametrize(
    "kwargs",
    [
        {"timeout_s": 0.0},
        {"p_transient": 1.5},
        {"transient_fraction": -0.1},
        {"rpm": 0},
        {"tpm": -5},
        {"max_retries": -1},
        {"max_retries": 1.5},
        {"factor": 0.5},
        {"jitter": "decorrelated"},
        {"outages": [(5.0, 5.0)]},
    ],
)
def test_bad_fault_parameters(kwargs):
    with pytest.raises(ValueError):
        EndpointFaults(**kwargs)


def test_random_faults_need_a_stream():
    s = EpisodeStreams.from_seed(0)
    env = simpy.Environment()
    with pytest.raises(ValueError, match="fault_stream"):
        LLMEndpoint(env, ConstLatency(1.0), FixedTokens(), s.llm_latency, s.llm_tokens,
                    faults=EndpointFaults(p_transient=0.1))  # fmt: skip
    # Deterministic faults need none.
    LLMEndpoint(env, ConstLatency(1.0), FixedTokens(), s.llm_latency, s.llm_tokens,
                faults=EndpointFaults(timeout_s=1.0, jitter="none"))  # fmt: skip
