"""The endpoint's faults (a section of docs/validation.md): rate limits as sliding windows,
timeouts, transient failures and retries, outages, backoff with jitter."""

from __future__ import annotations

import math

import numpy as np
import simpy
from scipy import stats as sst

from ..report.tables import pipe_table
from ..sim.endpoint import LLMEndpoint
from ..sim.faults import EndpointFaults
from ..sim.latency import LognormalLatency
from ..sim.rng import EpisodeStreams
from ..sim.tokens import TokenModel


def _max_in_window(times: np.ndarray, amounts: np.ndarray, window: float = 60.0) -> float:
    csum = np.concatenate([[0.0], np.cumsum(amounts)])
    ends = np.searchsorted(times, times + window, side="left")
    return float((csum[ends] - csum[np.arange(len(times))]).max())


def _greedy_fleet(faults: EndpointFaults, robots: int, horizon: float, seed: int = 1):
    env = simpy.Environment()
    st = EpisodeStreams.from_seed(seed)
    ep = LLMEndpoint(env, LognormalLatency(), TokenModel(), st.llm_latency, st.llm_tokens,
                     concurrency=8, faults=faults, fault_stream=st.faults)
    ep.admission_log = []
    results = []

    def robot(i):
        while env.now < horizon:
            results.append((yield from ep.call("planner" if i % 2 else "verifier", 512)))
            yield env.timeout(2.0 * st.durations.random())

    for i in range(robots):
        env.process(robot(i))
    env.run()
    return ep, results


def _stream_calls(faults: EndpointFaults, n: int, dt: float, latency=None, seed: int = 2):
    env = simpy.Environment()
    st = EpisodeStreams.from_seed(seed)
    ep = LLMEndpoint(env, latency or LognormalLatency(), TokenModel(), st.llm_latency,
                     st.llm_tokens, concurrency=10**6, faults=faults, fault_stream=st.faults)
    out = []

    def client():
        out.append((yield from ep.call("planner", 512)))

    def source():
        for _ in range(n):
            env.process(client())
            yield env.timeout(dt)

    env.process(source())
    env.run()
    return ep, out


def _rate_limit_rows() -> list[list]:
    """25 greedy robots for 2 h against each rate limit: the worst 60 s window."""
    rows = []
    horizon = 7200.0
    for rpm, tpm in ((40, None), (None, 12_000), (30, 15_000)):
        f = EndpointFaults(rpm=rpm, tpm=tpm, max_retries=3, base_s=0.5, jitter="full")
        ep, res = _greedy_fleet(f, 25, horizon)
        t = np.array([a[0] for a in ep.admission_log])
        tok = np.array([a[2] for a in ep.admission_log], float)
        worst_r = _max_in_window(t, np.ones(len(t)))
        worst_t = _max_in_window(t, tok)
        rows.append([
            f"rate limit rpm={rpm} tpm={tpm}, 25 greedy robots, 2 h",
            f"max requests in any 60 s window: {worst_r:.0f} (limit {rpm or 'none'}); "
            f"max tokens: {worst_t:,.0f} (limit {tpm or 'none'})",
            f"admitted {len(t) / (horizon / 60):.1f}/min; 429s {ep.stats.n_rejected}; "
            f"calls failed {sum(not r.ok for r in res)} of {len(res)}",
        ])
    return rows


def _call_fault_rows() -> list[list]:
    """Timeouts, transient failures (with and without retries) and an outage."""
    rows = []
    m = LognormalLatency()
    p_over = float(sst.lognorm.sf(1.0, m.sigma, scale=math.exp(m.mu)))
    ep, res = _stream_calls(EndpointFaults(timeout_s=1.0, max_retries=0), 20_000, 0.01)
    frac = np.mean([r.error == "timeout" for r in res])
    rows.append([
        "timeout_s 1.0 on the default lognormal, no retries, 20k calls",
        f"timed out {frac:.4f} (P(S > 1 s) = {p_over:.4f}); "
        f"max latency {max(r.latency_s for r in res):.6f} s",
        f"tokens of a timed-out call = prompt only: "
        f"{all(r.tokens == 120 for r in res if r.error == 'timeout')}",
    ])
    ep, res = _stream_calls(EndpointFaults(p_transient=0.2, max_retries=0), 20_000, 0.01)
    frac = np.mean([r.error == "transient" for r in res])
    rows.append(
        [
            "p_transient 0.2, no retries, 20k calls",
            f"failed {frac:.4f} (p = 0.2, binomial sd {math.sqrt(0.16 / 20_000):.4f})",
            "failure after 10% of the drawn service time",
        ]
    )
    ep, res = _stream_calls(
        EndpointFaults(p_transient=0.2, max_retries=2, base_s=0.5, jitter="full"), 20_000, 0.01
    )
    frac = np.mean([not r.ok for r in res])
    rows.append([
        "p_transient 0.2, 2 retries (full jitter), 20k calls",
        f"calls failed {frac:.4f} (0.2^3 = 0.008); mean attempts "
        f"{np.mean([r.attempts for r in res]):.4f} (1 + 0.2 + 0.04 = 1.24)",
        f"mean backoff of retried calls {np.mean([r.backoff_s for r in res if r.attempts > 1]):.3f} s",
    ])
    ep, res = _stream_calls(EndpointFaults(outages=[(10.0, 20.0)], max_retries=0), 300, 0.1)
    inside = [r for r in res if 10.0 <= r.t_request < 20.0]
    rows.append([
        "outage (10 s, 20 s), no retries, a call every 0.1 s for 30 s",
        f"inside: {sum(r.error == 'outage' for r in inside)} of {len(inside)} rejected "
        f"(latency {max(r.latency_s for r in inside):.1f} s); outside: "
        f"{sum(r.ok for r in res if r not in inside)} of {len(res) - len(inside)} ok",
        "",
    ])
    return rows


def _backoff_rows() -> list[list]:
    """The backoff sequence without jitter and its range with full and equal jitter."""
    rows = []
    f = EndpointFaults(base_s=0.5, factor=2.0, max_backoff_s=3.0, jitter="none")
    seq = [f.backoff_s(k, None) for k in range(6)]
    st = EpisodeStreams.from_seed(5).faults
    for jitter, lo in (("full", 0.0), ("equal", 0.5)):
        fj = EndpointFaults(base_s=0.5, factor=2.0, max_backoff_s=3.0, jitter=jitter)
        x = np.array([fj.backoff_s(3, st) for _ in range(100_000)])
        rows.append([
            f"backoff base 0.5, factor 2, cap 3, jitter {jitter} (attempt 3, cap 3 s)",
            f"min {x.min():.4f}, mean {x.mean():.4f}, max {x.max():.4f} "
            f"(bounds [{lo * 3:.1f}, 3], mean {(lo + 1) / 2 * 3:.2f})",
            f"no jitter: {', '.join(f'{v:g}' for v in seq)}",
        ])
    return rows


def faults_section(script: str) -> str:
    rows = _rate_limit_rows() + _call_fault_rows() + _backoff_rows()
    return "\n".join(
        [
            "## Faults",
            "",
            f"Command: `{script} --section faults`",
            "",
            "Rate limits are sliding-window token buckets (spent capacity returns 60 s after it "
            "was spent), so the bound holds in every 60 s window, checked here over all windows "
            "starting at an admission. A request counts prompt + max_tokens (632 tokens) against "
            "tpm at admission.",
            "",
            pipe_table(["scenario", "measured", "notes"], rows),
            "",
        ]
    )
