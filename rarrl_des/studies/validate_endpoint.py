"""Validation tables for the LLM endpoint, its latency and token models, as Markdown
(docs/validation.md).

Sections: latency calibration, token calibration (here), endpoint vs M/M/1 and M/M/c (Erlang C)
and M/G/1 (Pollaczek-Khinchine) (``validate_queueing``), faults (``validate_faults``). Every
number comes from fixed seeds, so a rerun prints the same tables.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ..report.tables import format_change, pipe_table
from ..sim.latency import (
    EmpiricalLatency,
    ExponentialLatency,
    HeavyTailMixture,
    LognormalLatency,
    TokenLinearLatency,
)
from ..sim.latency_build import make_latency_model
from ..sim.rng import BlockStream
from ..sim.tokens import DEFAULT_UNIT_RANGES, TokenModel, UnitCostModel
from .study import REPO, SCENARIOS
from .validate_faults import faults_section
from .validate_queueing import queueing_section

TRACE = SCENARIOS / "data" / "gpt4o_mini_latencies.csv"
SCRIPT = "python analysis/validate_endpoint.py"


# -- latency ----------------------------------------------------------------------------


def _latency_models(trace: np.ndarray) -> list[tuple[str, object, float | None]]:
    """(name, model, p95 target or None) of every latency model the section checks."""
    return [
        ("lognormal (mean 0.82, p95 1.34)", LognormalLatency(), 1.34),
        ("lognormal, inflation 1.5", LognormalLatency(inflation=1.5), 1.5 * 1.34),
        ("lognormal, cv_scale 2", LognormalLatency(cv_scale=2.0), None),
        ("gamma fitted to (0.82, p95 1.34)", make_latency_model("gamma", p95_s=1.34), 1.34),
        ("gamma (0.82, std 0.27), cv_scale 2", make_latency_model("gamma", cv_scale=2.0), None),
        ("weibull fitted to (0.82, p95 1.34)", make_latency_model("weibull", p95_s=1.34), 1.34),
        ("weibull (0.82, std 0.27), inflation 1.5", make_latency_model("weibull", inflation=1.5), None),
        ("empirical (300-call trace)", EmpiricalLatency(trace), float(np.quantile(trace, 0.95))),
        ("empirical, cv_scale 2", EmpiricalLatency(trace, cv_scale=2.0), None),
        ("heavy tail: lognormal, p 0.05 x4", HeavyTailMixture(LognormalLatency(), 0.05, 4.0), None),
        ("exponential (mean 0.82)", ExponentialLatency(0.82), 0.82 * math.log(20.0)),
    ]


def _latency_rows(trace: np.ndarray, n: int) -> list[list]:
    rows = []
    for name, model, p95 in _latency_models(trace):
        s = BlockStream(np.random.default_rng(0))
        x = np.fromiter((model.sample(s) for _ in range(n)), float, n)
        q = float(np.quantile(x, 0.95))
        rows.append([
            name, model.mean_s, float(x.mean()), format_change(x.mean() / model.mean_s - 1),
            model.std_s, float(x.std()), format_change(x.std() / model.std_s - 1),
            "" if p95 is None else p95, q, "" if p95 is None else format_change(q / p95 - 1),
        ])
    # Token-linear: TTFT lognormal + 2 ms per completion token, tokens from the token model.
    tok = TokenModel()
    lin = TokenLinearLatency(LognormalLatency(0.3, 0.5), tpot_s=0.002)
    s_tok, s_lat = BlockStream(np.random.default_rng(1)), BlockStream(np.random.default_rng(2))
    comp = np.array([tok.draw("planner", 512, s_tok)[1] for _ in range(n)])
    x = np.array([lin.sample(s_lat, int(c)) for c in comp])
    expect = lin.mean_for(tok.mean_total("planner", 512) - 120)
    rows.append([
        "token-linear: TTFT lognormal(0.3, p95 0.5) + 2 ms/token, 512-token calls",
        expect, float(x.mean()), format_change(x.mean() / expect - 1), "", float(x.std()), "", "",
        float(np.quantile(x, 0.95)), "",
    ])
    return rows


def latency_section(n: int = 200_000) -> str:
    trace = np.loadtxt(TRACE, skiprows=1)
    rows = _latency_rows(trace, n)
    mu_sigma = LognormalLatency()
    head = ["model", "mean (model)", "mean (sample)", "err", "std (model)", "std (sample)", "err",
            "p95 (target)", "p95 (sample)", "err"]
    return "\n".join([
        "## Latency calibration",
        "",
        f"Command: `{SCRIPT} --section latency`",
        "",
        f"{n:,} samples per model from `BlockStream(default_rng(0))`. Model columns are the "
        "values the model reports (`mean_s`, `std_s`) after `inflation` and `cv_scale`; the "
        "p95 target is the calibration input where there is one. The default lognormal has "
        f"mu = {mu_sigma.mu:.4f}, sigma = {mu_sigma.sigma:.4f} (std {mu_sigma.std_s:.3f} s; "
        "the paper measured 0.27 s). The empirical trace is "
        f"`{TRACE.relative_to(REPO)}` (mean {trace.mean():.3f} s, std {trace.std():.3f} s).",
        "",
        pipe_table(head, rows),
        "",
    ])


# -- tokens -----------------------------------------------------------------------------


def _token_rows(n: int) -> list[list]:
    rows = []
    tm = TokenModel()
    for role in ("planner", "verifier"):
        for max_tokens in (256, 512):
            s = BlockStream(np.random.default_rng(3))
            x = np.array([tm.draw(role, max_tokens, s) for _ in range(n)])
            total = x.sum(axis=1)
            m = tm.mean_total(role, max_tokens)
            rows.append([
                "TokenModel", role, max_tokens, m, float(total.mean()), format_change(total.mean() / m - 1),
                f"{(x[:, 1] == max_tokens).mean():.3f}", int(x[:, 1].min()), int(x[:, 1].max()),
                tm.worst_case(role, max_tokens),
            ])
    um = UnitCostModel()
    for max_tokens, by_role in DEFAULT_UNIT_RANGES.items():
        for role, (lo, hi) in by_role.items():
            s = BlockStream(np.random.default_rng(4))
            x = np.array([um.draw(role, max_tokens, s)[1] for _ in range(n)])
            m = um.mean_total(role, max_tokens)
            rows.append([
                f"UnitCostModel U[{lo:g}, {hi:g}] units", role, max_tokens, m,
                float(x.mean()), format_change(x.mean() / m - 1), "", int(x.min()), int(x.max()),
                um.worst_case(role, max_tokens),
            ])
    return rows


def token_section(n: int = 200_000) -> str:
    tm = TokenModel()
    head = ["model", "role", "max_tokens", "mean total (analytic)", "mean total (sample)", "err",
            "P(cap hit)", "min completion", "max completion", "worst case"]
    return "\n".join([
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
        pipe_table(head, _token_rows(n)),
        "",
    ])


# -- the page ---------------------------------------------------------------------------


SECTIONS: dict[str, Callable[[], str]] = {
    "latency": latency_section,
    "tokens": token_section,
    "queueing": lambda: queueing_section(SCRIPT),
    "faults": lambda: faults_section(SCRIPT),
}
HEADER = [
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


def render(section: str = "all", reps: int = 8, customers: int = 200_000) -> str:
    """The Markdown of one section (``SECTIONS``) or, for ``all``, the whole page."""
    names = list(SECTIONS) if section == "all" else [section]
    parts = list(HEADER) if section == "all" else []
    for name in names:
        if name == "queueing":
            parts.append(queueing_section(SCRIPT, reps, customers))
        else:
            parts.append(SECTIONS[name]())
    return "\n".join(parts)
