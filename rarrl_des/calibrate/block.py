"""The ``llm.latency`` (and ``llm.faults``) blocks of a scenario, as YAML, from a calibration."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from ..errors import UserError
from ..traces import LlmperfTrace, is_number
from .families import LognormalMixture
from .fit import FIT_DISTS, CalibrationReport, FitResult

__all__ = ["BLOCK_DISTS", "LLMPERF_CONCURRENCY", "faults_block", "latency_block",
           "token_dependent_block"]

#: Every ``dist`` a latency block may name.
BLOCK_DISTS: tuple[str, ...] = (*FIT_DISTS, "empirical")
#: Concurrent requests of the llmperf leaderboard runs (data README): the client's rate.
LLMPERF_CONCURRENCY = 5
#: Significant digits of the numbers written into a block.
_DIGITS = 6


def latency_block(
    report: CalibrationReport,
    dist: str | None = None,
    *,
    path: str | os.PathLike[str] | None = None,
    column: str | None = None,
    indent: int = 0,
) -> str:
    """YAML ``latency:`` block for a scenario's ``llm:`` section.

    ``dist`` defaults to ``report.recommended`` (the best fit unless it is rejected). A
    lognormal gives ``mean_s`` and ``p95_s``, gamma and Weibull ``mean_s`` and ``std_s``; a
    shifted family the same (of the whole) and ``shift_s``; ``mixture`` its two lognormal
    ``components``; ``empirical`` replays the samples from ``path`` (default: the report's
    source file; it is read relative to the scenario file) and ``column``. ``inflation`` and
    ``cv_scale`` are written at their neutral value 1.0. ``indent`` shifts the whole block
    right, e.g. 2 to paste it straight under ``llm:``.
    """
    lines = _latency_lines(report, dist, path, column) + ["  inflation: 1.0", "  cv_scale: 1.0"]
    return _indented(lines, indent)


def _latency_lines(report: CalibrationReport, dist: str | None,
                   path: str | os.PathLike[str] | None, column: str | None) -> list[str]:
    """The block's comment, ``latency:`` and its model keys (without the two knobs)."""
    dist = report.recommended if dist is None else dist
    if dist not in BLOCK_DISTS:
        raise UserError(f"unknown latency dist {dist!r}; choose one of {', '.join(BLOCK_DISTS)}")
    if dist == "empirical":
        trace = path if path is not None else report.source
        if trace is None:
            raise UserError("an empirical latency block needs the path of the trace file")
        head = (f"# empirical replay of {report.n} samples (mean {report.mean:.4g} s); "
                "path is relative to the scenario file")
        body: dict[str, Any] = {"dist": "empirical", "path": Path(trace).as_posix()}
        if column is not None:
            body["column"] = column
        return [head, "latency:"] + _keys(body)
    f = report.fit(dist)
    tags = ", best" if dist == report.best else ""
    head = (f"# {dist} fitted to {report.n} samples from {report.source or 'samples'} "
            f"({f.params_text()}; KS p {f.ks_pvalue:.2g}, BIC {f.bic:.1f}{tags}; "
            f"p50/p90/p95/p99 errors {', '.join(f'{100 * e:+.1f}%' for e in f.q_errors)})")
    return [head, "latency:"] + _keys(model_fields(f))


def model_fields(f: FitResult) -> dict[str, Any]:
    """A fit as the keys of a latency model (``dist`` and its fields, as ``_keys`` writes)."""
    if f.dist == "mixture":
        mix: LognormalMixture = f.frozen()
        comps = [{"weight": _sig(w), "dist": "lognormal", "mean_s": _sig(m), "std_s": _sig(s)}
                 for w, m, s in mix.component_moments()]
        return {"dist": "mixture", "components": comps}
    base = f.dist.removeprefix("shifted_")
    body: dict[str, Any] = {"dist": base, "mean_s": _sig(f.mean)}
    if f.dist == "lognormal":
        body["p95_s"] = _sig(f.p95)
    else:
        body["std_s"] = _sig(f.std)
    if f.dist != base:
        body["shift_s"] = _sig(f.shift)
    return body


def token_dependent_block(ttft: CalibrationReport, itl: CalibrationReport,
                          mean_completion_tokens: float, *, indent: int = 0) -> str:
    """``latency:`` = the recommended TTFT model plus ``token_linear.itl``: the lowest-BIC
    parametric (not mixture) fit of the time per output token (docs/calibration.md)."""
    lines = _latency_lines(ttft, None, None, "ttft_s" if ttft.recommended == "empirical" else None)
    kept = [f for f in itl.fits if f.dist != "mixture"]
    best = min(kept, key=lambda f: f.bic)
    lines[0] = "# token-dependent: latency = TTFT + ITL x completion_tokens; TTFT " + lines[0][2:]
    lines += ["  inflation: 1.0", "  cv_scale: 1.0", "  token_linear:",
              f"    # ITL {best.dist} fitted to {itl.n} requests ({best.params_text()}; "
              f"KS p {best.ks_pvalue:.2g})",
              f"    mean_completion_tokens: {_sig(mean_completion_tokens)!r}",
              "    itl: {" + ", ".join(f"{k}: {_yaml_scalar(v)}"
                                       for k, v in model_fields(best).items()) + "}"]
    return _indented(lines, indent)


def faults_block(trace: LlmperfTrace, *, indent: int = 0) -> str | None:
    """An ``llm.faults`` block from an llmperf file's failures (None if none failed).

    Failures other than 429s become ``p_transient`` (their share of all requests); 429s a
    requests-per-minute limit ``rpm`` = (share admitted) x (the client's rate when every call
    succeeds: ``LLMPERF_CONCURRENCY`` x 60 / mean latency). llmperf does not retry, so
    ``max_retries: 0`` reproduces the measurement; raise it to model a client that retries.
    """
    if trace.n_rate_limited == 0 and trace.n_failed == 0:
        return None
    body: dict[str, Any] = {}
    if trace.n_failed:
        body["p_transient"] = _sig(trace.n_failed / trace.n_records)
    if trace.n_rate_limited:
        client_rpm = LLMPERF_CONCURRENCY * 60.0 / float(trace.e2e_s.mean())
        body["rpm"] = _sig(client_rpm * (1.0 - trace.n_rate_limited / trace.n_records))
    body["max_retries"] = 0
    head = (f"# from {trace.n_records} requests of {trace.source}: {trace.n_rate_limited} "
            f"rate-limited (429), {trace.n_failed} other failures; llmperf does not retry")
    return _indented([head, "faults:"] + _keys(body), indent)


def _keys(body: dict[str, Any]) -> list[str]:
    """``  key: value`` lines; a list of mappings becomes ``  key:`` and flow-style items."""
    out = []
    for k, v in body.items():
        if isinstance(v, list):
            out.append(f"  {k}:")
            out += ["    - {" + ", ".join(f"{a}: {_yaml_scalar(b)}" for a, b in item.items()) + "}"
                    for item in v]
        else:
            out.append(f"  {k}: {_yaml_scalar(v)}")
    return out


def _indented(lines: list[str], indent: int) -> str:
    pad = " " * indent
    return "".join(f"{pad}{line}\n" for line in lines)


def _sig(x: float, digits: int = _DIGITS) -> float:
    return float(f"{x:.{digits}g}")


def _yaml_scalar(v: Any) -> str:
    if isinstance(v, (float, int)) and not isinstance(v, bool):
        return repr(v)
    s = str(v)
    # Quote strings that YAML would read as something else (numbers, booleans, null, syntax).
    plain = (
        s
        and not any(ch in s for ch in ":#{}[],&*!|>'\"%@`")
        and s.strip() == s
        and s.lower() not in {"true", "false", "yes", "no", "on", "off", "null", "~"}
        and not is_number(s)
    )
    return s if plain else json.dumps(s)
