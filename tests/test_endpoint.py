"""LLMEndpoint without faults: exact SimPy traces, disciplines, statistics, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest
import simpy

from rarrl_des.sim.endpoint import CallResult, LLMEndpoint
from rarrl_des.sim.endpoint_stats import WaitHistogram
from rarrl_des.sim.latency import LognormalLatency, TokenLinearLatency
from rarrl_des.sim.rng import BlockStream, EpisodeStreams
from rarrl_des.sim.tokens import TokenModel, UnitCostModel


class SequenceLatency:
    """Test model: hands out fixed service times in order (and records the tokens it saw)."""

    def __init__(self, times):
        self.times = list(times)
        self.i = 0
        self.seen_tokens: list[int] = []
        self.mean_s = float(np.mean(self.times))
        self.std_s = float(np.std(self.times))

    def sample(self, stream, completion_tokens=0):
        self.seen_tokens.append(completion_tokens)
        t = self.times[self.i % len(self.times)]
        self.i += 1
        return t


class FixedTokens:
    """Test model: every call uses 100 prompt + 50 completion tokens."""

    def draw(self, role, max_tokens, stream):
        return 100, 50

    def prompt(self, role):
        return 100

    def worst_case(self, role, max_tokens):
        return 100 + max_tokens

    def mean_total(self, role, max_tokens):
        return 150.0


def make(env, times, **kw):
    s = EpisodeStreams.from_seed(0)
    return LLMEndpoint(
        env, SequenceLatency(times), FixedTokens(), s.llm_latency, s.llm_tokens, **kw
    )


def test_three_requests_one_slot_exact_trace():
    """Requests at t=0, 1, 1.5 with services 2, 3, 1 on one slot: FIFO, exact times."""
    env = simpy.Environment()
    ep = make(env, [2.0, 3.0, 1.0])
    log: list[tuple] = []

    def client(name, at):
        yield env.timeout(at)
        log.append((env.now, name, "request"))
        r = yield from ep.call("planner", 512)
        log.append((env.now, name, "answer", r.wait_s, r.service_s, r.latency_s))

    for name, at in (("a", 0.0), ("b", 1.0), ("c", 1.5)):
        env.process(client(name, at))
    env.run()
    assert log == [
        (0.0, "a", "request"),
        (1.0, "b", "request"),
        (1.5, "c", "request"),
        (2.0, "a", "answer", 0.0, 2.0, 2.0),
        (5.0, "b", "answer", 1.0, 3.0, 4.0),
        (6.0, "c", "answer", 3.5, 1.0, 4.5),
    ]
    s = ep.stats
    assert (s.n_calls, s.n_ok, s.n_attempts) == (3, 3, 3)
    assert s.wait_sum == pytest.approx(4.5)
    assert s.wait_max == 3.5
    assert s.service_sum == pytest.approx(6.0)
    assert (s.prompt_tokens, s.completion_tokens) == (300, 150)
    assert ep.utilization() == pytest.approx(1.0)  # busy from 0 to 6 without a gap


def test_two_slots_trace_and_utilization():
    """Four requests at t=0 on two slots, services 2, 3, 1, 1: waits 0, 0, 2, 3."""
    env = simpy.Environment()
    ep = make(env, [2.0, 3.0, 1.0, 1.0], concurrency=2)
    procs = [env.process(ep.call("planner", 256)) for _ in range(4)]
    env.run()
    results = [p.value for p in procs]
    assert [r.wait_s for r in results] == [0.0, 0.0, 2.0, 3.0]
    assert [r.latency_s for r in results] == [2.0, 3.0, 3.0, 4.0]
    assert env.now == 4.0
    # Busy slot-seconds 2 + 3 + 1 + 1 = 7 over 2 slots x 4 s.
    assert ep.utilization() == pytest.approx(7.0 / 8.0)
    assert ep.utilization(8.0) == pytest.approx(7.0 / 16.0)


def test_result_fields():
    env = simpy.Environment()
    ep = make(env, [1.25])
    env.run(env.process(_delayed(env, ep, 0.5)))
    r = ep.last
    assert isinstance(r, CallResult)
    assert r == CallResult(
        role="verifier", max_tokens=256, ok=True, t_request=0.5, wait_s=0.0, service_s=1.25,
        latency_s=1.25, prompt_tokens=100, completion_tokens=50, tokens=150, attempts=1,
        error=None, backoff_s=0.0,
    )  # fmt: skip
    assert ep.worst_case_tokens("verifier", 256) == 356


def _delayed(env, ep, at):
    yield env.timeout(at)
    ep.last = yield from ep.call("verifier", 256)


def test_priority_discipline_serves_lowest_value_first_fifo_among_equals():
    env = simpy.Environment()
    ep = make(env, [1.0], discipline="priority")
    order: list[str] = []

    def client(name, prio, at):
        yield env.timeout(at)
        yield from ep.call("planner", 512, priority=prio)
        order.append(name)

    # "first" holds the slot; the others queue while it is served.
    specs = [("first", 5, 0.0), ("low1", 2, 0.1), ("high1", 0, 0.2), ("low2", 2, 0.3),
             ("high2", 0, 0.4), ("mid", 1, 0.5)]  # fmt: skip
    for spec in specs:
        env.process(client(*spec))
    env.run()
    assert order == ["first", "high1", "high2", "mid", "low1", "low2"]


def test_fifo_discipline_ignores_priority():
    env = simpy.Environment()
    ep = make(env, [1.0])
    order: list[str] = []

    def client(name, prio, at):
        yield env.timeout(at)
        yield from ep.call("planner", 512, priority=prio)
        order.append(name)

    for spec in [("a", 5, 0.0), ("b", 3, 0.1), ("c", 0, 0.2)]:
        env.process(client(*spec))
    env.run()
    assert order == ["a", "b", "c"]


def test_tokens_are_drawn_before_service_and_passed_to_latency():
    env = simpy.Environment()
    s = EpisodeStreams.from_seed(3)
    lat = TokenLinearLatency(SequenceLatency([0.5]), tpot_s=0.01)
    ep = LLMEndpoint(env, lat, TokenModel(), s.llm_latency, s.llm_tokens)
    p = env.process(ep.call("planner", 512))
    env.run()
    r = p.value
    assert r.service_s == pytest.approx(0.5 + 0.01 * r.completion_tokens)
    assert r.tokens == r.prompt_tokens + r.completion_tokens == 120 + r.completion_tokens


def test_unit_cost_model_plugs_in():
    env = simpy.Environment()
    s = EpisodeStreams.from_seed(4)
    ep = LLMEndpoint(env, LognormalLatency(), UnitCostModel(), s.llm_latency, s.llm_tokens)
    p = env.process(ep.call("planner", 512))
    env.run()
    assert p.value.prompt_tokens == 0
    assert 400 <= p.value.tokens <= 800
    assert ep.worst_case_tokens("planner", 512) == 800


def _fleet(seed: int, n_robots: int = 6, calls: int = 40, concurrency: int = 2):
    """Robots alternating think (planner, verifier) and act, sharing one endpoint."""
    env = simpy.Environment()
    s = EpisodeStreams.from_seed(seed)
    ep = LLMEndpoint(
        env, LognormalLatency(), TokenModel(), s.llm_latency, s.llm_tokens,
        concurrency=concurrency, discipline="priority",
    )  # fmt: skip
    results: list[CallResult] = []

    def robot(i):
        for k in range(calls):
            role = "planner" if k % 2 == 0 else "verifier"
            results.append((yield from ep.call(role, 512 if k % 3 else 256, priority=i % 2)))
            yield env.timeout(0.3 + 0.7 * s.durations.random())

    for i in range(n_robots):
        env.process(robot(i))
    env.run()
    return results, ep


def test_same_seeds_give_identical_call_sequences():
    a, ep_a = _fleet(11)
    b, ep_b = _fleet(11)
    assert a == b
    assert ep_a.stats == ep_b.stats
    c, _ = _fleet(12)
    assert a != c


def test_latency_decomposes_into_wait_and_service():
    results, ep = _fleet(5)
    for r in results:
        assert r.ok and r.error is None and r.attempts == 1
        assert r.latency_s == pytest.approx(r.wait_s + r.service_s, abs=1e-9)
        assert r.wait_s >= 0.0 and r.service_s > 0.0
    waits = np.array([r.wait_s for r in results])
    assert ep.stats.n_calls == len(results)
    assert ep.stats.mean_wait_s == pytest.approx(waits.mean())
    assert ep.stats.wait_max == waits.max()
    assert (waits > 0).any()  # the fleet does queue
    assert 0.0 < ep.utilization() <= 1.0


def test_wait_histogram_quantiles():
    h = WaitHistogram()
    rng = np.random.default_rng(0)
    x = np.concatenate([np.zeros(3000), rng.exponential(2.0, 7000)])
    for w in x:
        h.add(float(w))
    assert h.quantile(0.2) == 0.0
    for q in (0.5, 0.9, 0.95, 0.99):
        # Within one bin width (4.7%) of the exact sample quantile.
        assert h.quantile(q) == pytest.approx(np.quantile(x, q), rel=0.05)
    assert math.isnan(WaitHistogram().quantile(0.5))
    # Out-of-range values land in the end bins.
    h2 = WaitHistogram(lo_s=1e-3, hi_s=10.0)
    for w in (1e-6, 1e3):
        h2.add(w)
    assert h2.n == 2 and h2.counts[0] == 1 and h2.counts[-1] == 1


def test_reset_stats_for_warm_up():
    env = simpy.Environment()
    ep = make(env, [1.0])
    for _ in range(3):
        env.process(ep.call("planner", 512))
    env.run(until=1.5)  # first call done, second in service
    ep.reset_stats()
    env.run()
    assert ep.stats.n_calls == 2
    # Busy during the whole [1.5, 3] window, including the half-served call.
    assert ep.utilization() == pytest.approx(1.0)


def test_interrupted_caller_frees_its_slot():
    env = simpy.Environment()
    ep = make(env, [5.0, 1.0])
    p = env.process(ep.call("planner", 512))
    q = env.process(ep.call("planner", 512))

    def interrupter():
        yield env.timeout(2.0)
        p.interrupt("deadline")

    env.process(interrupter())
    p.defused = True
    with pytest.raises(simpy.Interrupt):
        env.run(until=p)
    env.run()
    assert q.value.wait_s == pytest.approx(2.0)  # got the slot when p was cut off
    assert ep.in_service == 0 and ep.queue_length == 0
    # Busy 2 s (p, cut off) + 1 s (q) over [0, 3]; p's abandoned timer ran the clock to 5.
    assert ep.utilization(3.0) == pytest.approx(1.0)
    assert env.now == 5.0 and ep.utilization() == pytest.approx(0.6)


@pytest.mark.parametrize(
    "kwargs",
    [{"concurrency": 0}, {"concurrency": 1.5}, {"discipline": "lifo"}],
)
def test_bad_configuration_is_rejected(kwargs):
    with pytest.raises(ValueError):
        make(simpy.Environment(), [1.0], **kwargs)


def test_block_stream_type_is_what_the_endpoint_uses():
    env = simpy.Environment()
    s = BlockStream(np.random.default_rng(0))
    ep = LLMEndpoint(env, LognormalLatency(), TokenModel(), s, s)
    p = env.process(ep.call("planner", 512))
    env.run()
    assert p.value.ok
