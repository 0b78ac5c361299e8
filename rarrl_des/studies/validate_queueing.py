"""The endpoint against queueing theory (a section of docs/validation.md): M/M/1 and M/M/c
(Erlang C), M/G/1 (Pollaczek-Khinchine), and an exact check of the waits on one sample path
(the Kiefer-Wolfowitz recursion). Replications run two at a time in the process pool."""

from __future__ import annotations

import math

import numpy as np
import simpy

from .._pool import imap_unordered
from ..report.tables import format_change, pipe_table
from ..sim.endpoint import LLMEndpoint
from ..sim.latency import ExponentialLatency, LognormalLatency
from ..sim.rng import EpisodeStreams
from ..sim.tokens import TokenModel

#: Worker processes of the replications (the results do not depend on it).
WORKERS = 2


def erlang_c(c: int, a: float) -> float:
    """Probability of waiting in M/M/c, offered load ``a`` (Erlang-B recursion)."""
    b = 1.0
    for k in range(1, c + 1):
        b = a * b / (k + a * b)
    return b / (1.0 - a / c * (1.0 - b))


def queue_run(args: tuple) -> dict:
    """One replication: Poisson arrivals at rate ``rho*c/mean_s`` into a c-slot endpoint."""
    dist, c, rho, n, warmup, seed = args
    env = simpy.Environment()
    st = EpisodeStreams.from_seed(seed)
    model = ExponentialLatency(1.0) if dist == "exponential" else LognormalLatency()
    ep = LLMEndpoint(env, model, TokenModel(), st.llm_latency, st.llm_tokens, concurrency=c)
    lam = rho * c / model.mean_s
    total = warmup + n
    wait = [0.0] * total
    service = [0.0] * total

    def client(i):
        r = yield from ep.call("planner", 512)
        wait[i], service[i] = r.wait_s, r.service_s

    def source():
        for i in range(total):
            yield env.timeout(st.durations.exponential() / lam)
            if i == warmup:
                ep.reset_stats()
            env.process(client(i))

    env.process(source())
    env.run()
    w = np.array(wait[warmup:])
    s = np.array(service[warmup:])
    return {
        "wait": float(w.mean()), "p_wait": float((w > 0).mean()), "util": ep.utilization(),
        "p95": float(np.quantile(w, 0.95)), "hist_p95": ep.stats.wait_quantile(0.95),
        "es": float(s.mean()), "es2": float((s * s).mean()),
    }


def kiefer_wolfowitz_waits(t_arrival: list[float], service: list[float], c: int) -> np.ndarray:
    """FIFO c-server waits computed directly: each customer takes the server that frees first."""
    free_at = [0.0] * c
    out = np.empty(len(t_arrival))
    for i, (t, s) in enumerate(zip(t_arrival, service, strict=True)):
        j = min(range(c), key=free_at.__getitem__)
        start = t if t > free_at[j] else free_at[j]
        out[i] = start - t
        free_at[j] = start + s
    return out


def exact_path_check(args: tuple) -> tuple[int, int, float, float]:
    """Endpoint waits vs the recursion on one path: (c, customers, max |diff|, P(wait))."""
    c, n, seed = args
    env = simpy.Environment()
    st = EpisodeStreams.from_seed(seed)
    ep = LLMEndpoint(env, ExponentialLatency(1.0), TokenModel(), st.llm_latency, st.llm_tokens,
                     concurrency=c)
    t_req = [0.0] * n
    wait = [0.0] * n
    service = [0.0] * n

    def client(i):
        r = yield from ep.call("planner", 512)
        t_req[i], wait[i], service[i] = r.t_request, r.wait_s, r.service_s

    def source():
        for i in range(n):
            yield env.timeout(st.durations.exponential() / (0.9 * c))
            env.process(client(i))

    env.process(source())
    env.run()
    kw = kiefer_wolfowitz_waits(t_req, service, c)
    w = np.array(wait)
    return c, n, float(np.abs(kw - w).max()), float((w > 0).mean())


def theory(dist: str, c: int, rho: float) -> tuple[float, float | None]:
    """(mean wait, probability of waiting) from Erlang C, or Pollaczek-Khinchine for M/G/1."""
    if dist == "exponential":
        a = rho * c
        pw = erlang_c(c, a)
        return pw / (c - a), pw  # mean service 1
    m = LognormalLatency()
    lam = rho / m.mean_s
    es2 = m.std_s**2 + m.mean_s**2
    return lam * es2 / (2.0 * (1.0 - rho)), rho


def _in_order(fn, jobs: list[tuple]) -> list:
    """``[fn(job) for job in jobs]``, ``WORKERS`` at a time."""
    out: list = [None] * len(jobs)
    for i, r in imap_unordered(fn, [(j,) for j in jobs], WORKERS):
        out[i] = r
    return out


def _queueing_rows(cases: list[tuple], out: list[dict], reps: int) -> list[list]:
    rows = []
    for k, (dist, c, rho) in enumerate(cases):
        res = out[k * reps : (k + 1) * reps]
        w = np.array([r["wait"] for r in res])
        wq, pw = theory(dist, c, rho)
        half = 1.96 * w.std(ddof=1) / math.sqrt(reps)  # 95% CI over replications
        pws = np.mean([r["p_wait"] for r in res])
        util = np.mean([r["util"] for r in res])
        p95 = np.mean([r["p95"] for r in res])
        hp95 = np.mean([r["hist_p95"] for r in res])
        label = f"M/M/{c}" if dist == "exponential" else "M/G/1 lognormal (P-K)"
        rows.append([
            label, c, rho, wq, float(w.mean()), f"+/- {half:.3g}", format_change(w.mean() / wq - 1),
            format_change(half / wq), "" if pw is None else round(pw, 4), round(float(pws), 4),
            round(float(util), 4), f"{p95:.4g} / {hp95:.4g}",
        ])
    return rows


def queueing_section(script: str, reps: int = 8, n: int = 200_000, warmup: int = 2_000) -> str:
    # long: one table and its prose, which explains every column and the measured spread
    cases = [("exponential", c, rho) for c in (1, 2, 4) for rho in (0.5, 0.8, 0.9)]
    cases += [("lognormal", 1, rho) for rho in (0.5, 0.8)]
    jobs = [(d, c, rho, n, warmup, (c, int(rho * 100), r, 0 if d == "exponential" else 1))
            for d, c, rho in cases for r in range(reps)]
    out = _in_order(queue_run, jobs)
    exact = _in_order(exact_path_check, [(c, n, 7 + c) for c in (1, 2, 4)])
    rows = _queueing_rows(cases, out, reps)
    head = [
        "queue", "c", "rho", "Wq theory (s)", "Wq sim (s)", "95% CI", "err", "CI / theory",
        "P(wait) theory", "P(wait) sim", "utilization", "wait p95 exact / histogram",
    ]
    return "\n".join(
        [
            "## Endpoint vs queueing theory",
            "",
            f"Command: `{script} --section queueing` (reps {reps}, customers {n:,}, warm-up "
            f"{warmup:,}; two worker processes)",
            "",
            "Poisson arrivals into `LLMEndpoint(concurrency=c)`, FIFO. M/M/c rows: exponential "
            "service with mean 1 s (`ExponentialLatency`, also `dist: exponential` in the "
            "factory); the theory is Erlang C, `Wq = C(c, a) / (c*mu - lam)` with `C` from the "
            "Erlang-B recursion (for c = 1 it is the M/M/1 closed form `rho / (mu - lam)`). "
            "M/G/1 rows: the default lognormal latency (mean 0.82 s, p95 1.34 s) on one slot; "
            "the theory is Pollaczek-Khinchine, `Wq = lam * E[S^2] / (2 (1 - rho))`. "
            f"Each row: {reps} independent replications of {n:,} customers after a "
            f"{warmup:,}-customer warm-up; `Wq sim` is their mean and the CI is "
            "`1.96 * sd / sqrt(reps)`. Utilization is the endpoint's own busy-time integral "
            "(`utilization()` after `reset_stats()`); the wait p95 column compares the exact "
            "sample quantile with the endpoint's fixed-bin histogram (50 bins per decade).",
            "",
            pipe_table(head, rows),
            "",
            "Exact check: on one sample path at utilization 0.9 the endpoint's waits are "
            "compared with the Kiefer-Wolfowitz recursion for a FIFO c-server queue (each "
            "customer takes the server that frees first), fed the same arrival and service times:",
            "",
            pipe_table(
                ["c", "customers", "max abs difference (s)", "fraction that waited"],
                [[c, f"{m:,}", f"{d:.3g}", round(pw, 4)] for c, m, d, pw in exact],
            ),
            "",
            "`tests/test_endpoint_queueing.py` asserts the same exact equality (3,000 customers) "
            "and the 3% agreement with Erlang C at utilization 0.5 and 0.8 for c = 1, 2, 4, "
            "using single long runs and control variates (the sample means of service and "
            "interarrival times, whose expectations are known), sized for a standard deviation "
            "of about 1.2%. The spread of one 200,000-customer mean wait is large at these loads "
            "(2.4% for M/M/2 at 0.8, measured over 30 replications of the bare recursion), so "
            "a row can sit 2-3% off with 8 replications: the M/M/2 row at 0.8 is +2.35% here, "
            "and 40 further replications of it with other seeds gave +0.88% +/- 0.70% and "
            "+0.21% +/- 0.50% (two sets of 20, standard errors).",
            "",
        ]
    )
