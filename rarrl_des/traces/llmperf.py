"""Reading llmperf's per-request JSON: a list of request records, successes and failures.

llmperf (ray-project/llmperf) writes one record per request: ``end_to_end_latency_s``,
``ttft_s``, ``inter_token_latency_s``, ``number_input_tokens``, ``number_output_tokens``,
``error_code`` and ``error_msg`` (null / "" on success). ``load_llmperf`` keeps both: the
successful requests' latencies and token counts, and what failed (HTTP 429 rate limits apart
from every other failure), so that a calibration can turn the failures into an ``llm.faults``
block instead of dropping them. Every problem is one ``DataFileError`` naming the file and the
record.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DataFileError

__all__ = ["LLMPERF_FIELDS", "RATE_LIMITED", "LlmperfTrace", "load_llmperf"]

#: The fields a successful record must carry (seconds, tokens), as llmperf names them.
LLMPERF_FIELDS = ("end_to_end_latency_s", "ttft_s", "number_input_tokens", "number_output_tokens")
#: The HTTP status of a rate-limited request.
RATE_LIMITED = 429
#: Largest file read (bytes): llmperf files are tens of kilobytes; 200 MB is no such file.
_MAX_BYTES = 200_000_000


@dataclass(frozen=True)
class LlmperfTrace:
    """The requests of one llmperf file: the successes' measurements and the failures.

    The arrays hold the successful requests, in file order. ``outcomes`` has one letter per
    record in file order: ``.`` success, ``R`` rate-limited (429), ``x`` any other failure.
    """

    source: Path
    e2e_s: np.ndarray
    ttft_s: np.ndarray
    input_tokens: np.ndarray
    output_tokens: np.ndarray
    outcomes: str

    @property
    def n_records(self) -> int:
        return len(self.outcomes)

    @property
    def n_ok(self) -> int:
        return int(self.e2e_s.size)

    @property
    def n_rate_limited(self) -> int:
        return self.outcomes.count("R")

    @property
    def n_failed(self) -> int:
        """Failures other than 429s (timeouts, 5xx, llmperf's own checks)."""
        return self.outcomes.count("x")

    @property
    def itl_s(self) -> np.ndarray:
        """Time per output token after the first token: ``(e2e - ttft) / output_tokens``.

        llmperf's own ``inter_token_latency_s`` counts the time to the first token too (its
        ``inter_token_latency_s * number_output_tokens`` is the end-to-end latency, within a
        few percent, in every shipped file), so it is not used: with this definition
        ``ttft + itl * output_tokens`` is each request's end-to-end latency exactly.
        """
        return (self.e2e_s - self.ttft_s) / self.output_tokens

    def first_admitted_run(self) -> int | None:
        """Successes before the first 429 (None without a 429): the requests a rate limit let
        through before it started refusing."""
        i = self.outcomes.find("R")
        return None if i < 0 else self.outcomes[:i].count(".")


def load_llmperf(path: str | os.PathLike[str]) -> LlmperfTrace:
    """Read an llmperf JSON file (a list of request records); see the module docstring.

    A record with ``error_code`` null (or absent) is a success and must carry the fields of
    ``LLMPERF_FIELDS`` as finite numbers (latencies > 0, ``ttft_s`` at most the end-to-end
    latency, token counts >= 1); a failure needs only its ``error_code``. At least one request
    must have succeeded.
    """
    p = Path(path)
    records = _records(p)
    e2e, ttft, n_in, n_out, outcomes = [], [], [], [], []
    for i, rec in enumerate(records):
        if not isinstance(rec, dict):
            raise DataFileError(f"{p}: record {i}: expected an object with llmperf's fields, "
                                f"got {type(rec).__name__}")
        code = rec.get("error_code")
        if code is not None:
            outcomes.append("R" if _is_429(code) else "x")
            continue
        values = [_field(p, i, rec, name) for name in LLMPERF_FIELDS]
        if values[1] > values[0]:
            raise DataFileError(f"{p}: record {i}: ttft_s {values[1]!r} is above "
                                f"end_to_end_latency_s {values[0]!r}")
        for name, v in zip(LLMPERF_FIELDS[2:], values[2:], strict=True):
            if v != int(v) or v < 1:
                raise DataFileError(f"{p}: record {i}: {name} must be a whole number >= 1, got {v!r}")
        e2e.append(values[0])
        ttft.append(values[1])
        n_in.append(int(values[2]))
        n_out.append(int(values[3]))
        outcomes.append(".")
    if not e2e:
        raise DataFileError(f"{p}: no successful request among {len(records)} "
                            f"({outcomes.count('R')} rate-limited, {outcomes.count('x')} failed)")
    return LlmperfTrace(p, np.asarray(e2e), np.asarray(ttft), np.asarray(n_in),
                        np.asarray(n_out), "".join(outcomes))


def _records(p: Path) -> list[Any]:
    """The file's JSON list of records (one-line errors for anything else)."""
    if not p.is_file():
        raise DataFileError(f"{p}: " + ("not a file" if p.exists() else "llmperf file not found"))
    try:
        if p.stat().st_size > _MAX_BYTES:
            raise DataFileError(f"{p}: larger than {_MAX_BYTES // 1_000_000} MB; not an llmperf file")
        text = p.read_bytes().decode("utf-8-sig")
    except OSError as exc:
        raise DataFileError(f"{p}: cannot read ({exc.strerror or exc})") from exc
    except UnicodeDecodeError as exc:
        raise DataFileError(f"{p}: not a UTF-8 text file (byte {exc.start}); expected llmperf JSON") from exc
    try:
        data = json.loads(text, parse_constant=_no_constant)
    except json.JSONDecodeError as exc:
        raise DataFileError(f"{p}: not valid JSON (line {exc.lineno}, column {exc.colno}: "
                            f"{exc.msg})") from None
    except ValueError as exc:  # NaN / Infinity, or a number Python cannot hold
        raise DataFileError(f"{p}: {exc}") from None
    except RecursionError:
        raise DataFileError(f"{p}: JSON nested too deeply; not an llmperf file") from None
    if not isinstance(data, list):
        raise DataFileError(f"{p}: expected a JSON list of llmperf request records, got "
                            f"{'an object' if isinstance(data, dict) else type(data).__name__}")
    if not data:
        raise DataFileError(f"{p}: an empty list: no requests")
    return data


def _no_constant(name: str) -> float:
    raise ValueError(f"{name} is not a measurement (NaN and Infinity are refused)")


def _is_429(code: Any) -> bool:
    try:
        return int(code) == RATE_LIMITED
    except (TypeError, ValueError):
        return False


def _field(p: Path, i: int, rec: dict, name: str) -> float:
    """A successful record's number ``name``: present, a number, finite, positive."""
    if name not in rec:
        raise DataFileError(f"{p}: record {i}: no field {name!r} (a successful llmperf record "
                            f"has {', '.join(LLMPERF_FIELDS)})")
    v = rec[name]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise DataFileError(f"{p}: record {i}: {name} must be a number, got {v!r}")
    try:
        v = float(v)
    except OverflowError:
        v = math.inf
    if not math.isfinite(v) or v <= 0.0:
        raise DataFileError(f"{p}: record {i}: {name} must be a positive finite number, got {v!r}")
    return v
