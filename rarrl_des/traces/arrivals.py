"""Reading a request-arrival trace: when other tenants' requests came, and their token counts.

The format is the Azure LLM inference trace's (Azure/AzurePublicDataset,
``AzureLLMInferenceTrace_{code,conv}.csv``): a CSV with the columns ``TIMESTAMP`` (a date and
time, or seconds), ``ContextTokens`` (prompt) and ``GeneratedTokens`` (completion), one row per
request. ``load_arrivals`` gives the arrival times in seconds from the first request, in order.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import DataFileError

__all__ = ["ARRIVAL_COLUMNS", "ArrivalTrace", "load_arrivals"]

#: The columns an arrival trace must have.
ARRIVAL_COLUMNS = ("TIMESTAMP", "ContextTokens", "GeneratedTokens")
#: Largest arrival file read (bytes); the Azure traces are under 1 MB.
_MAX_BYTES = 500_000_000


@dataclass(frozen=True)
class ArrivalTrace:
    """Arrival times (s from the first request, non-decreasing) and each request's tokens."""

    source: Path
    times_s: np.ndarray
    prompt_tokens: np.ndarray
    completion_tokens: np.ndarray

    @property
    def n(self) -> int:
        return int(self.times_s.size)

    @property
    def span_s(self) -> float:
        """From the first to the last arrival."""
        return float(self.times_s[-1] - self.times_s[0])

    def interarrival_cv(self) -> float:
        """Coefficient of variation of the gaps between arrivals (std with ddof 0 / mean)."""
        gaps = np.diff(self.times_s)
        return float(gaps.std() / gaps.mean())


def load_arrivals(path: str | os.PathLike[str]) -> ArrivalTrace:
    """Read an arrival trace (see the module docstring); rows are sorted by time if they are
    not. Every problem is one ``DataFileError`` naming the file (and the line of a bad value)."""
    p = Path(path)
    if not p.is_file():
        raise DataFileError(f"{p}: " + ("not a file" if p.exists() else "arrival trace not found"))
    try:
        if p.stat().st_size > _MAX_BYTES:
            raise DataFileError(f"{p}: larger than {_MAX_BYTES // 1_000_000} MB")
        frame = pd.read_csv(p, dtype=str, keep_default_na=False, skipinitialspace=True)
    except OSError as exc:
        raise DataFileError(f"{p}: cannot read ({exc.strerror or exc})") from exc
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, ValueError) as exc:
        raise DataFileError(f"{p}: not a readable CSV ({str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__})") from None
    missing = [c for c in ARRIVAL_COLUMNS if c not in frame.columns]
    if missing:
        raise DataFileError(f"{p}: no column {', '.join(map(repr, missing))} (an arrival trace "
                            f"has {', '.join(ARRIVAL_COLUMNS)}; columns: {', '.join(frame.columns)})")
    if len(frame) < 2:
        raise DataFileError(f"{p}: {len(frame)} request(s); an arrival trace needs at least 2")
    times = _seconds(p, frame["TIMESTAMP"])
    tokens = [_tokens(p, frame[c], c) for c in ARRIVAL_COLUMNS[1:]]
    order = np.argsort(times, kind="stable")
    times = times[order] - times[order[0]]
    if times[-1] <= 0.0:
        raise DataFileError(f"{p}: every request arrives at the same time; no arrival process")
    return ArrivalTrace(p, times, tokens[0][order], tokens[1][order])


def _bad(p: Path, col: pd.Series, mask: np.ndarray, what: str) -> None:
    bad = np.flatnonzero(mask)
    if bad.size:
        i = int(bad[0])
        raise DataFileError(f"{p}: line {i + 2}: {what} {col.iloc[i]!r} in column {col.name!r}"
                            + (f" ({bad.size} such values)" if bad.size > 1 else ""))


def _seconds(p: Path, col: pd.Series) -> np.ndarray:
    """Timestamps as seconds: numbers as they are, dates and times from the first."""
    text = col.str.strip()
    numbers = pd.to_numeric(text, errors="coerce")
    if numbers.notna().all():
        values = numbers.to_numpy(dtype=float)
        _bad(p, col, ~np.isfinite(values), "non-finite time")
        return values
    stamps = pd.to_datetime(text, errors="coerce", format="ISO8601")
    _bad(p, col, stamps.isna().to_numpy(), "not a date and time (e.g. 2023-11-16 18:17:03.98)")
    return (stamps - stamps.min()).dt.total_seconds().to_numpy(dtype=float)


def _tokens(p: Path, col: pd.Series, name: str) -> np.ndarray:
    values = pd.to_numeric(col.str.strip(), errors="coerce").to_numpy(dtype=float)
    _bad(p, col, ~np.isfinite(values) | (values < 0) | (values != np.round(values)) | (values > 1e9),
         "not a token count (a whole number >= 0)")
    return values.astype(np.int64)
