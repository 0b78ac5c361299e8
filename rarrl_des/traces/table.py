"""Reading measured latency traces: a CSV (or one number per line), or an llmperf JSON file
-> samples in seconds.

The loader behind ``dist: empirical`` scenarios and ``rarrl-des calibrate``. Every problem is a
:class:`DataFileError` whose one-line message names the file (and the line of a bad value).
"""

from __future__ import annotations

import csv
import io
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from rarrl_des.errors import DataFileError

from .llmperf import load_llmperf

__all__ = ["JSON_COLUMNS", "is_number", "load_latency_samples"]

#: The columns of an llmperf JSON file a latency can be read from (the first is the default).
JSON_COLUMNS = ("end_to_end_latency_s", "ttft_s")

#: Column names taken for a latency in seconds when no column is given.
_LATENCY_NAMES = {
    "latency",
    "latency_s",
    "latency_sec",
    "latency_secs",
    "latency_seconds",
    "seconds",
    "secs",
    "sec",
    "duration_s",
    "elapsed_s",
    "service_time_s",
}


def load_latency_samples(
    path: str | os.PathLike[str],
    column: str | None = None,
    min_samples: int = 2,
    *,
    allow_zero: bool = False,
) -> np.ndarray:
    """Read latency samples in seconds from a CSV file or a plain one-number-per-line file.

    The column is ``column`` if given, else the only numeric column, else the one column named
    like a latency (``latency``, ``latency_s``, ``seconds``, ...). Blank lines and lines
    starting with ``#`` are skipped. Every value must be finite and positive (zero too, unless
    ``allow_zero``). Any problem raises :class:`DataFileError` with a one-line message naming
    the file (and the line of the first bad value).

    A ``.json`` file is read as llmperf request records (``traces.llmperf``): the successful
    requests' ``end_to_end_latency_s`` (or ``column``: one of ``JSON_COLUMNS``).
    """
    p = Path(path)
    if p.suffix.lower() == ".json":
        return _json_samples(p, column, min_samples)
    kept = _data_lines(p)
    frame, has_header = _read_table(p, kept)
    line_of_row = [n for n, _ in kept[1:]] if has_header else [n for n, _ in kept]
    if frame.shape[0] == 0:
        raise DataFileError(f"{p}: no data rows under the header")

    name = _pick_column(p, frame, column, has_header)
    values = _to_seconds(p, frame[name], name if has_header else None, line_of_row, allow_zero)
    if values.size < min_samples:
        raise DataFileError(
            f"{p}: only {values.size} latency sample(s); need at least {min_samples}"
        )
    return values


def _json_samples(p: Path, column: str | None, min_samples: int) -> np.ndarray:
    """The successful requests' latencies of an llmperf file."""
    name = JSON_COLUMNS[0] if column is None else column
    if name not in JSON_COLUMNS:
        raise DataFileError(f"{p}: column {name!r}: an llmperf file gives "
                            f"{' or '.join(JSON_COLUMNS)}")
    trace = load_llmperf(p)
    values = trace.e2e_s if name == JSON_COLUMNS[0] else trace.ttft_s
    if values.size < min_samples:
        raise DataFileError(f"{p}: only {values.size} successful request(s); need at least "
                            f"{min_samples}")
    return values


def _data_lines(p: Path) -> list[tuple[int, str]]:
    """The file's non-blank, non-comment lines with their line numbers (UTF-8 text only)."""
    if not p.exists():
        raise DataFileError(f"{p}: latency file not found")
    if not p.is_file():
        raise DataFileError(f"{p}: not a file")
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise DataFileError(f"{p}: cannot read latency file ({exc.strerror or exc})") from exc
    if b"\x00" in raw:
        raise DataFileError(f"{p}: not a text file (binary content); expected a CSV of latencies")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DataFileError(
            f"{p}: not a UTF-8 text file (byte {exc.start}); expected a CSV"
        ) from exc

    # Keep the original line number of every line pandas will see.
    kept = [
        (i, line)
        for i, line in enumerate(text.splitlines(), start=1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not kept:
        raise DataFileError(f"{p}: file is empty (no latency values)")
    return kept


def _read_table(p: Path, kept: list[tuple[int, str]]) -> tuple[pd.DataFrame, bool]:
    """The lines as a table of strings, and whether the first line is a header."""
    first = kept[0][1]
    sep = next((s for s in (",", "\t", ";") if s in first), ",")
    has_header = not all(is_number(f) for f in _split_fields(first, sep))
    try:
        frame = pd.read_csv(
            io.StringIO("\n".join(line for _, line in kept)),
            sep=sep,
            header=0 if has_header else None,
            skipinitialspace=True,
            skip_blank_lines=False,
            dtype=str,
            keep_default_na=False,
        )
    except (pd.errors.ParserError, pd.errors.EmptyDataError, csv.Error, ValueError) as exc:
        msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        # pandas counts lines of the filtered text; report the file's own line numbers.
        msg = re.sub(r"line (\d+)", lambda m: f"line {_orig_line(kept, int(m.group(1)))}", msg)
        raise DataFileError(f"{p}: not a readable CSV ({msg})") from exc
    return frame, has_header


def _orig_line(kept: Sequence[tuple[int, str]], n: int) -> int:
    return kept[n - 1][0] if 1 <= n <= len(kept) else n


def _split_fields(line: str, sep: str) -> list[str]:
    return next(csv.reader([line], delimiter=sep, skipinitialspace=True), [])


def is_number(s: str) -> bool:
    """Whether ``float(s)`` accepts ``s``."""
    try:
        float(s)
    except ValueError:
        return False
    return True


def _numeric_fraction(col: pd.Series) -> float:
    s = col.str.strip()
    s = s[s != ""]
    if s.empty:
        return 0.0
    return float(pd.to_numeric(s, errors="coerce").notna().mean())


def _pick_column(p: Path, frame: pd.DataFrame, column: str | None, has_header: bool) -> Any:
    cols = list(frame.columns)
    if column is not None:
        if not has_header:
            raise DataFileError(f"{p}: --column {column!r} given but the file has no header row")
        if column not in cols:
            raise DataFileError(f"{p}: no column {column!r} (columns: {', '.join(map(str, cols))})")
        return column
    if not has_header:
        if len(cols) == 1:
            return cols[0]
        raise DataFileError(
            f"{p}: {len(cols)} columns and no header row; add a header and pass --column"
        )
    numeric = [c for c in cols if _numeric_fraction(frame[c]) == 1.0]
    named = [c for c in cols if _looks_like_latency(str(c))]
    if len(numeric) == 1:
        return numeric[0]
    if len(numeric) > 1:
        named_numeric = [c for c in numeric if c in named]
        if len(named_numeric) == 1:
            return named_numeric[0]
        raise DataFileError(
            f"{p}: several numeric columns ({', '.join(map(str, numeric))}); "
            "pass --column to say which holds the latency in seconds"
        )
    # No fully numeric column: a column named like a latency is probably meant, and its bad
    # value gets reported with its line number below.
    if len(named) == 1:
        return named[0]
    raise DataFileError(
        f"{p}: no numeric column (columns: {', '.join(map(str, cols))}); "
        "expected latencies in seconds, one per row"
    )


def _looks_like_latency(name: str) -> bool:
    n = name.strip().lower().replace(" ", "_").replace("-", "_")
    return n in _LATENCY_NAMES or (n.startswith("latency") and not n.endswith("ms"))


def _to_seconds(
    p: Path, col: pd.Series, name: Any, line_of_row: Sequence[int], allow_zero: bool
) -> np.ndarray:
    where = f"column {name!r}" if name is not None else "the file"
    text = col.str.strip()
    values = pd.to_numeric(text, errors="coerce").to_numpy(dtype=float)

    def fail(mask: np.ndarray, what: str) -> None:
        bad = np.flatnonzero(mask)
        if bad.size:
            i = int(bad[0])
            more = f" ({bad.size} such values)" if bad.size > 1 else ""
            raise DataFileError(
                f"{p}: line {line_of_row[i]}: {what} {text.iloc[i]!r} in {where}{more}"
            )

    fail(
        np.isnan(values)
        & (text != "").to_numpy()
        & ~text.str.lower().isin(["nan", "na", "n/a", "null", "none"]).to_numpy(),
        "non-numeric value",
    )
    fail(np.isnan(values), "missing or NaN value")
    fail(np.isinf(values), "infinite value")
    fail(values < 0, "negative latency")
    if not allow_zero:
        fail(values == 0, "zero latency (latencies must be > 0 s)")
    return values
