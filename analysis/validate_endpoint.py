"""Validation tables for the LLM endpoint, its latency and token models, as Markdown.

    python analysis/validate_endpoint.py                      # every section, to stdout
    python analysis/validate_endpoint.py --section queueing   # one section
    python analysis/validate_endpoint.py --out docs/validation.md

Sections: latency calibration, token calibration, endpoint vs M/M/1 and M/M/c (Erlang C)
and M/G/1 (Pollaczek-Khinchine), faults. Every number comes from fixed seeds, so a rerun
prints the same tables.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import simpy

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rarrl_des.sim.endpoint import LLMEndpoint  # noqa: E402
from rarrl_des.sim.faults import EndpointFaults  # noqa: E402
from rarrl_des.sim.latency import (  # noqa: E402
    EmpiricalLatency,
    ExponentialLatency,
    HeavyTailMixture,
    LognormalLatency,
    TokenLinearLatency,
)
from rarrl_des.sim.latency_build import make_latency_model  # noqa: E402
from rarrl_des.sim.rng import BlockStream, EpisodeStreams  # noqa: E402
from rarrl_des.sim.tokens import DEFAULT_UNIT_RANGES, TokenModel, UnitCostModel  # noqa: E402

TRACE = ROOT / "scenarios" / "data" / "gpt4o_mini_latencies.csv"
SCRIPT = "python analysis/validate_endpoint.py"


def table(header: list[str], rows: list[list]) -> str:
    def fmt(x) -> str:
        if isinstance(x, float):
            return f"{x:.4g}" if abs(x) < 1e4 else f"{x:,.0f}"
        return str(x)

    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(fmt(x) for x in row) + " |" for row in rows]
    return "\n".join(lines)


def pct(x: float) -> str:
    return f"{100 * x:+.2f}%"


# -- latency ----------------------------------------------------------------------------


def latency_section(n: int = 200_000) -> str:
    trace = np.loadtxt(TRACE, skiprows=1)
    models = [
        ("lognormal (mean 0.82, p95 1.34)", LognormalLatency(), 1.34),
        ("lognormal, inflation 1.5", LognormalLatency(inflation=1.5), 1.5 * 1.34),
        ("lognormal, cv_scale 2", LognormalLatency(cv_scale=2.0), None),
        ("gamma fitted to (0.82, p95 1.34)", make_latency_model("gamma", p95_s=1.34), 1.34),
        ("gamma (0.82, std 0.27), cv_scale 2", make_latency_model("gamma", cv_scale=2.0), None),
        ("weibull fitted to (0.82, p95 1.34)", make_latency_model("weibull", p95_s=1.34), 1.34),
        (
            "weibull (0.82, std 0.27), inflation 1.5",
            make_latency_model("weibull", inflation=1.5),
            None,
        ),  # fmt: skip
        ("empirical (300-call trace)", EmpiricalLatency(trace), float(np.quantile(trace, 0.95))),
        ("empirical, cv_scale 2", EmpiricalLatency(trace, cv_scale=2.0), None),
        ("heavy tail: lognormal, p 0.05 x4", HeavyTailMixture(LognormalLatency(), 0.05, 4.0), None),
        ("exponential (mean 0.82)", ExponentialLatency(0.82), 0.82 * math.log(20.0)),
    ]
    rows = []
    for name, model, p95 in models:
        s = BlockStream(np.random.default_rng(0))
        x = np.fromiter((model.sample(s) for _ in range(n)), float, n)
        q = float(np.quantile(x, 0.95))
        rows.append([
            name, model.mean_s, float(x.mean()), pct(x.mean() / model.mean_s - 1),
            model.std_s, float(x.std()), pct(x.std() / model.std_s - 1),
            "" if p95 is None else p95, q, "" if p95 is None else pct(q / p95 - 1),
        ])  # fmt: skip
    # Token-linear: TTFT lognormal + 2 ms per completion token, tokens from the token model.
    tok = TokenModel()
    lin = TokenLinearLatency(LognormalLatency(0.3, 0.5), tpot_s=0.002)
    s_tok, s_lat = BlockStream(np.random.default_rng(1)), BlockStream(np.random.default_rng(2))
    comp = np.array([tok.draw("planner", 512, s_tok)[1] for _ in range(n)])
    x = np.array([lin.sample(s_lat, int(c)) for c in comp])
    expect = lin.mean_for(tok.mean_total("planner", 512) - 120)
    rows.append([
        "token-linear: TTFT lognormal(0.3, p95 0.5) + 2 ms/token, 512-token calls",
        expect, float(x.mean()), pct(x.mean() / expect - 1), "", float(x.std()), "", "",
        float(np.quantile(x, 0.95)), "",
    ])  # fmt: skip
    mu_sigma = LognormalLatency()
    head = [
        "model", "mean (model)", "mean (sample)", "err", "std (model)", "std (sample)", "err",
        "p95 (target)", "p95 (sample)", "err",
    ]  # fmt: skip
    return "\n".join(
        [
            "## Latency calibration",
            "",
            f"Command: `{SCRIPT} --section latency`",
            "",
            f"{n:,} samples per model from `BlockStream(default_rng(0))`. Model columns are the "
            "values the model reports (`mean_s`, `std_s`) after `inflation` and `cv_scale`; the "
            "p95 target is the calibration input where there is one. The default lognormal has "
            f"mu = {mu_sigma.mu:.4f}, sigma = {mu_sigma.sigma:.4f} (std {mu_sigma.std_s:.3f} s; "
            "the paper measured 0.27 s). The empirical trace is "
            f"`{TRACE.relative_to(ROOT)}` (mean {trace.mean():.3f} s, std {trace.std():.3f} s).",
            "",
            table(head, rows),
            "",
        ]
    )


# -- tokens -----------------------------------------------------------------------------


def token_section(n: int = 200_000) -> str:
    rows = []
    tm = TokenModel()
    for role in ("planner", "verifier"):
        for max_tokens in (256, 512):
            s = BlockStream(np.random.default_rng(3))
            x = np.array([tm.draw(role, max_tokens, s) for _ in range(n)])
            total = x.sum(axis=1)
            m = tm.mean_total(role, max_tokens)
            rows.append([
                "TokenModel", role, max_tokens, m, float(total.mean()), pct(total.mean() / m - 1),
                f"{(x[:, 1] == max_tokens).mean():.3f}", int(x[:, 1].min()), int(x[:, 1].max()),
                tm.worst_case(role, max_tokens),
            ])  # fmt: skip
    um = UnitCostModel()
    for max_tokens, by_role in DEFAULT_UNIT_RANGES.items():
        for role, (lo, hi) in by_role.items():
            s = BlockStream(np.random.default_rng(4))
            x = np.array([um.draw(role, max_tokens, s)[1] for _ in range(n)])
            m = um.mean_total(role, max_tokens)
            rows.append([
                f"UnitCostModel U[{lo:g}, {hi:g}] units", role, max_tokens, m,
                float(x.mean()), pct(x.mean() / m - 1), "", int(x.min()), int(x.max()),
                um.worst_case(role, max_tokens),
            ])  # fmt: skip
    head = [
        "model", "role", "max_tokens", "mean total (analytic)", "mean total (sample)", "err",
        "P(cap hit)", "min completion", "max completion", "worst case",
    ]  # fmt: skip
    return "\n".join(
        [
            "## Token calibration",
            "",
            f"Command: `{SCRIPT} --section tokens`",
            "",
            f"{n:,} calls per row. `TokenModel()` defaults: prompt 120 tokens per role, completion "
            f"lognormal with CV 0.6 capped at `max_tokens`, location solved (mu = {tm.mu['planner']:.4f}, "
            f"sigma = {tm.sigma:.4f}) so that a 512-token call averages 380 tokens in all (the "
            "paper's measurement). `UnitCostModel()` defaults: 40 tokens per unit, reported as "
            "completion tokens (prompt 0).",
            "",
            table(head, rows),
            "",
        ]
    )


# -- queueing ---------------------------------------------------------------------------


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
    }  # fmt: skip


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
                     concurrency=c)  # fmt: skip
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


def queueing_section(reps: int = 8, n: int = 200_000, warmup: int = 2_000) -> str:
    cases = [("exponential", c, rho) for c in (1, 2, 4) for rho in (0.5, 0.8, 0.9)]
    cases += [("lognormal", 1, rho) for rho in (0.5, 0.8)]
    jobs = [(d, c, rho, n, warmup, (c, int(rho * 100), r, 0 if d == "exponential" else 1))
            for d, c, rho in cases for r in range(reps)]  # fmt: skip
    ctx = multiprocessing.get_context("fork") if sys.platform != "win32" else None
    with ProcessPoolExecutor(max_workers=2, mp_context=ctx) as pool:
        out = list(pool.map(queue_run, jobs, chunksize=1))
        exact = list(pool.map(exact_path_check, [(c, n, 7 + c) for c in (1, 2, 4)]))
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
            label, c, rho, wq, float(w.mean()), f"+/- {half:.3g}", pct(w.mean() / wq - 1),
            pct(half / wq), "" if pw is None else round(pw, 4), round(float(pws), 4),
            round(float(util), 4), f"{p95:.4g} / {hp95:.4g}",
        ])  # fmt: skip
    head = [
        "queue", "c", "rho", "Wq theory (s)", "Wq sim (s)", "95% CI", "err", "CI / theory",
        "P(wait) theory", "P(wait) sim", "utilization", "wait p95 exact / histogram",
    ]  # fmt: skip
    return "\n".join(
        [
            "## Endpoint vs queueing theory",
            "",
            f"Command: `{SCRIPT} --section queueing` (reps {reps}, customers {n:,}, warm-up "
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
            table(head, rows),
            "",
            "Exact check: on one sample path at utilization 0.9 the endpoint's waits are "
            "compared with the Kiefer-Wolfowitz recursion for a FIFO c-server queue (each "
            "customer takes the server that frees first), fed the same arrival and service times:",
            "",
            table(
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


# -- faults -----------------------------------------------------------------------------


def _max_in_window(times: np.ndarray, amounts: np.ndarray, window: float = 60.0) -> float:
    csum = np.concatenate([[0.0], np.cumsum(amounts)])
    ends = np.searchsorted(times, times + window, side="left")
    return float((csum[ends] - csum[np.arange(len(times))]).max())


def _greedy_fleet(faults: EndpointFaults, robots: int, horizon: float, seed: int = 1):
    env = simpy.Environment()
    st = EpisodeStreams.from_seed(seed)
    ep = LLMEndpoint(env, LognormalLatency(), TokenModel(), st.llm_latency, st.llm_tokens,
                     concurrency=8, faults=faults, fault_stream=st.faults)  # fmt: skip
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
                     st.llm_tokens, concurrency=10**6, faults=faults, fault_stream=st.faults)  # fmt: skip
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


def faults_section() -> str:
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
        ])  # fmt: skip
    from scipy import stats as sst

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
    ])  # fmt: skip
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
    ])  # fmt: skip
    ep, res = _stream_calls(EndpointFaults(outages=[(10.0, 20.0)], max_retries=0), 300, 0.1)
    inside = [r for r in res if 10.0 <= r.t_request < 20.0]
    rows.append([
        "outage (10 s, 20 s), no retries, a call every 0.1 s for 30 s",
        f"inside: {sum(r.error == 'outage' for r in inside)} of {len(inside)} rejected "
        f"(latency {max(r.latency_s for r in inside):.1f} s); outside: "
        f"{sum(r.ok for r in res if r not in inside)} of {len(res) - len(inside)} ok",
        "",
    ])  # fmt: skip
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
        ])  # fmt: skip
    return "\n".join(
        [
            "## Faults",
            "",
            f"Command: `{SCRIPT} --section faults`",
            "",
            "Rate limits are sliding-window token buckets (spent capacity returns 60 s after it "
            "was spent), so the bound holds in every 60 s window, checked here over all windows "
            "starting at an admission. A request counts prompt + max_tokens (632 tokens) against "
            "tpm at admission.",
            "",
            table(["scenario", "measured", "notes"], rows),
            "",
        ]
    )


SECTIONS = {
    "latency": latency_section,
    "tokens": token_section,
    "queueing": queueing_section,
    "faults": faults_section,
}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--section", choices=[*SECTIONS, "all"], default="all")
    ap.add_argument("--out", type=Path, help="write the Markdown here instead of stdout")
    ap.add_argument("--reps", type=int, default=8, help="queueing replications per row")
    ap.add_argument("--customers", type=int, default=200_000, help="per queueing replication")
    args = ap.parse_args(argv)
    names = list(SECTIONS) if args.section == "all" else [args.section]
    parts = []
    if args.section == "all":
        parts += [
            "# Validation: latency, tokens, endpoint",
            "",
            f"Produced by `{SCRIPT} --out docs/validation.md` (all sections; each section also "
            "names the command that reproduces it alone). Fixed seeds: a rerun gives the same "
            "numbers. The properties behind these tables are asserted, with fixed seeds and "
            "stated tolerances, by `pytest tests/test_latency.py tests/test_tokens.py "
            "tests/test_endpoint.py tests/test_endpoint_queueing.py "
            "tests/test_endpoint_faults.py`.",
            "",
        ]
    for name in names:
        if name == "queueing":
            parts.append(queueing_section(args.reps, args.customers))
        else:
            parts.append(SECTIONS[name]())
    text = "\n".join(parts)
    if args.out:
        args.out.write_text(text)
    else:
        print(text)


if __name__ == "__main__":
    main()
