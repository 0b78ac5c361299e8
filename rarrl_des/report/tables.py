"""Display tables from a results summary: formatted strings, markdown, CSV and the console.

``format_summary`` is the one place that decides how a number is shown (TSR in percent with
its spread, times in seconds, tokens as integers, significance marks from the paired tests),
so the markdown report and the CLI show the same thing.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import pandas as pd

from .._io import atomic_write, atomic_write_text

MISSING = "—"  # shown for a missing or NaN value


def write_csv(df: pd.DataFrame, path: str | os.PathLike[str], *, index: bool = False) -> Path:
    """Write ``df`` as CSV atomically (e.g. ``summary.csv``)."""
    return atomic_write(path, lambda fh: df.to_csv(fh, index=index, lineterminator="\n"))


# --------------------------------------------------------------------------------------------
# Column specifications


@dataclass(frozen=True, slots=True)
class ColumnSpec:
    """How one summary metric is shown: header, kind of number, decimals."""

    header: str
    kind: Literal["rate", "float", "int", "text", "sig"]
    decimals: int = 1


#: Every summary column ``format_summary`` knows how to show, in display order.
COLUMN_SPECS: dict[str, ColumnSpec] = {
    "policy": ColumnSpec("Policy", "text"),
    "condition": ColumnSpec("Condition", "text"),
    "params": ColumnSpec("Params", "text"),
    "n_seeds": ColumnSpec("Seeds", "int"),
    "n_episodes": ColumnSpec("Episodes", "int"),
    "tsr": ColumnSpec("TSR", "rate", 1),
    "el": ColumnSpec("EL (steps)", "float", 1),
    "time_s": ColumnSpec("Time (s)", "float", 1),
    "llm_time_s": ColumnSpec("LLM time (s)", "float", 1),
    "llm_wait_s": ColumnSpec("LLM wait (s)", "float", 2),
    "tokens": ColumnSpec("Tokens", "int"),
    "ri": ColumnSpec("RI", "float", 1),
    "rf": ColumnSpec("RF", "rate", 1),
    "re": ColumnSpec("RE", "sig", 3),
    "ri_before_shock": ColumnSpec("RI before shock", "float", 1),
    "ri_after_shock": ColumnSpec("RI after shock", "float", 1),
    "rate_before_shock": ColumnSpec("Think rate before shock", "rate", 1),
    "rate_after_shock": ColumnSpec("Think rate after shock", "rate", 1),
    "throughput_per_h": ColumnSpec("Throughput (/h)", "float", 1),
    "wait_p50_s": ColumnSpec("Wait p50 (s)", "float", 2),
    "wait_p95_s": ColumnSpec("Wait p95 (s)", "float", 2),
    "utilization": ColumnSpec("Utilization", "rate", 1),
}

#: The main results table: outcome and cost per (policy, condition).
DEFAULT_COLUMNS: tuple[str, ...] = (
    "policy",
    "condition",
    "tsr",
    "el",
    "time_s",
    "llm_time_s",
    "llm_wait_s",
    "tokens",
    "ri",
    "rf",
    "re",
)
#: Present only in scenarios with budget shocks.
SHOCK_COLUMNS: tuple[str, ...] = (
    "ri_before_shock",
    "ri_after_shock",
    "rate_before_shock",
    "rate_after_shock",
)
#: Present only in fleet scenarios.
FLEET_COLUMNS: tuple[str, ...] = ("throughput_per_h", "wait_p50_s", "wait_p95_s", "utilization")


def significance_mark(p: float | None) -> str:
    """``**`` for p < 0.01, ``*`` for p < 0.05, otherwise (or for NaN/None) nothing."""
    if p is None:
        return ""
    try:
        p = float(p)
    except (TypeError, ValueError):
        return ""
    if math.isnan(p):
        return ""
    if p < 0.01:
        return "**"
    if p < 0.05:
        return "*"
    return ""


def format_p(p: float | None) -> str:
    """A p-value for prose: ``p<0.001``, ``p=0.012``, or ``p n/a`` (NaN: e.g. no variance)."""
    if p is None or _isnan(p):
        return "p n/a"
    p = float(p)
    return "p<0.001" if p < 0.001 else f"p={p:.3f}"


def _isnan(x: Any) -> bool:
    try:
        return math.isnan(float(x))
    except (TypeError, ValueError):
        return x is None


def _number(x: float, spec: ColumnSpec, pct: bool) -> str:
    x = float(x)
    if spec.kind == "rate":
        return f"{100 * x:.{spec.decimals}f}" if pct else f"{x:.3f}"
    if spec.kind == "int":
        return f"{x:,.0f}"
    if spec.kind == "sig":  # significant digits, trailing zeros kept (0.500, 12.0)
        return f"{x:,.0f}" if abs(x) >= 10**spec.decimals else f"{x:#.{spec.decimals}g}"
    return f"{x:.{spec.decimals}f}"


def format_value(
    value: Any, spec: ColumnSpec, *, spread: Any = None, p: Any = None, pct: bool = True
) -> str:
    """One cell: ``value ± spread`` then the significance mark, e.g. ``72.5 ± 2.1**``."""
    if spec.kind == "text":
        return (
            MISSING
            if value is None or (isinstance(value, float) and math.isnan(value))
            else str(value)
        )
    if _isnan(value):
        return MISSING
    cell = _number(value, spec, pct)
    if spread is not None and not _isnan(spread):
        cell += f" ± {_number(spread, spec, pct)}"
    return cell + significance_mark(p)


def _finite(x: Any) -> bool:
    return x is not None and math.isfinite(x)


def format_pm(x: float | None, s: float | None = None, *, scale: float = 1.0, decimals: int = 1,
              mark: str = "") -> str:
    """``x ± s`` with thousands separators and ``decimals`` after scaling, then ``mark``
    (``MISSING`` for NaN; no ``± s`` for a NaN or missing ``s``): a study's table cell."""
    if not _finite(x):
        return MISSING
    cell = f"{x * scale:,.{decimals}f}"
    if _finite(s):
        cell += f" ± {s * scale:,.{decimals}f}"
    return cell + mark


def format_num(x: float | None, *, scale: float = 1.0, decimals: int = 1, signed: bool = False) -> str:
    """One number as ``format_pm`` shows it, with its sign when ``signed``."""
    if not _finite(x):
        return MISSING
    return f"{x * scale:+,.{decimals}f}" if signed else f"{x * scale:,.{decimals}f}"


def format_change(x: float) -> str:
    """A relative change in percent with its sign and two decimals (``+1.25%``)."""
    return f"{100 * x:+.2f}%"


def _header(name: str, pct: bool) -> str:
    spec = COLUMN_SPECS.get(name)
    if spec is None:
        return name
    if spec.kind == "rate" and pct:
        return f"{spec.header} (%)"
    return spec.header


def format_summary(
    summary: pd.DataFrame,
    columns: Sequence[str] | None = None,
    pct: bool = True,
    *,
    spread: Literal["se", "std", "none"] = "se",
    mark_reference: bool = True,
) -> pd.DataFrame:
    """Display strings for ``summary``, one row per (policy, condition), in input order.

    ``columns`` are summary column names (default ``DEFAULT_COLUMNS`` that are present, plus
    ``params`` when any row has tuned parameters); headers become readable names with units.
    Rates (TSR, RF, utilization, think rates) are shown in percent when ``pct``, otherwise
    as fractions. Each metric ``m`` gets ``± m_se`` (``spread="se"``, SE over episodes) or
    ``± m_std`` (``spread="std"``, std over seeds; only where that column exists) and, when
    ``p_m`` exists, ``*`` (p < 0.05) or ``**`` (p < 0.01) after the value. The reference
    policy is tagged ``(ref)`` when ``mark_reference``.
    """
    if columns is None:
        columns = [c for c in DEFAULT_COLUMNS if c in summary.columns]
        if (
            "params" in summary.columns
            and summary["params"].fillna("").astype(str).str.strip().any()
        ):
            columns.insert(
                columns.index("condition") + 1 if "condition" in columns else 1, "params"
            )
    missing = [c for c in columns if c not in summary.columns]
    if missing:
        raise KeyError(f"summary has no column(s) {missing}; it has {list(summary.columns)}")

    out: dict[str, list[str]] = {}
    for name in columns:
        spec = COLUMN_SPECS.get(name) or _guess_spec(summary[name])
        spread_col = None if spread == "none" else f"{name}_{spread}"
        p_col = f"p_{name}"
        cells = []
        for _, row in summary.iterrows():
            s = row[spread_col] if spread_col in summary.columns else None
            p = row[p_col] if p_col in summary.columns else None
            cell = format_value(row[name], spec, spread=s, p=p, pct=pct)
            if (
                name == "policy"
                and mark_reference
                and "reference" in summary.columns
                and str(row["reference"]) == str(row["policy"])
            ):
                cell += " (ref)"
            cells.append(cell)
        out[_header(name, pct)] = cells
    return pd.DataFrame(out, index=range(len(summary)))


def _guess_spec(series: pd.Series) -> ColumnSpec:
    if pd.api.types.is_bool_dtype(series) or not pd.api.types.is_numeric_dtype(series):
        return ColumnSpec(str(series.name), "text")
    if pd.api.types.is_integer_dtype(series):
        return ColumnSpec(str(series.name), "int")
    return ColumnSpec(str(series.name), "sig", 4)


def table_legend(summary: pd.DataFrame, *, spread: str = "se", pct: bool = True) -> str:
    """One sentence saying what ``±`` and the marks in ``format_summary``'s cells mean."""
    what = {"se": "standard error over episodes", "std": "standard deviation over seeds"}
    parts = []
    if spread in what:
        parts.append(f"± is the {what[spread]}")
    if pct:
        parts.append("rates are in percent")
    ref = _reference(summary)
    if any(c.startswith("p_") for c in summary.columns):
        against = f" against the reference policy `{ref}`" if ref else " against the reference"
        parts.append(
            f"`*` p < 0.05, `**` p < 0.01 (paired t-test on common random numbers{against})"
        )
    return "; ".join(parts) + "." if parts else ""


def _reference(summary: pd.DataFrame) -> str | None:
    if "reference" not in summary.columns:
        return None
    refs = [str(r) for r in pd.unique(summary["reference"].dropna())]
    return ", ".join(refs) if refs else None


# --------------------------------------------------------------------------------------------
# Markdown and console


def _md_cell(x: Any) -> str:
    s = "" if x is None or (isinstance(x, float) and math.isnan(x)) else str(x)
    return s.replace("\\", "\\\\").replace("|", "\\|").replace("\r", " ").replace("\n", " ")


def _looks_numeric(s: str) -> bool:
    t = s.strip().lstrip("+-−").replace(",", "")
    return bool(t) and (t[0].isdigit() or t[0] == "." or t == MISSING)


def to_markdown(df: pd.DataFrame, *, index: bool = False) -> str:
    """A GitHub pipe table of ``df`` (header, alignment row, one line per row; no trailing
    newline). Columns whose cells all look numeric are right-aligned; ``|`` is escaped."""
    frame = df.reset_index() if index else df
    headers = [_md_cell(c) for c in frame.columns]
    rows = [[_md_cell(v) for v in rec] for rec in frame.itertuples(index=False, name=None)]
    aligns = []
    for j in range(len(headers)):
        col = [r[j] for r in rows if r[j] and r[j] != MISSING]
        right = bool(col) and all(_looks_numeric(v) for v in col)
        aligns.append("---:" if right else ":---")
    widths = [max([len(headers[j]), 4, *(len(r[j]) for r in rows)]) for j in range(len(headers))]

    def line(cells: Sequence[str], align: Sequence[str] | None = None) -> str:
        padded = []
        for j, c in enumerate(cells):
            right = align is not None and align[j] == "---:"
            padded.append(c.rjust(widths[j]) if right else c.ljust(widths[j]))
        return "| " + " | ".join(padded) + " |"

    sep = (
        "| "
        + " | ".join(
            (("-" * (widths[j] - 1) + ":") if a == "---:" else (":" + "-" * (widths[j] - 1)))
            for j, a in enumerate(aligns)
        )
        + " |"
    )
    return "\n".join([line(headers), sep, *(line(r, aligns) for r in rows)])


def pipe_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A plain GitHub pipe table (no padding, no alignment row markers): floats with four
    significant digits, from 10,000 on as integers with thousands separators."""
    def fmt(x: Any) -> str:
        if isinstance(x, float):
            return f"{x:.4g}" if abs(x) < 1e4 else f"{x:,.0f}"
        return str(x)

    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(fmt(x) for x in row) + " |" for row in rows]
    return "\n".join(lines)


def write_table(df: pd.DataFrame, out_dir: str | os.PathLike[str], name: str, *,
                shown: pd.DataFrame | None = None, title: str = "", legend: str = "") -> str:
    """``name.csv`` (the numbers, ``df``) and ``name.md`` (``shown``, the display strings, or
    ``df``) in ``out_dir``; returns the Markdown block (bold title, table, legend)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(df, out / f"{name}.csv")
    md = to_markdown(shown if shown is not None else df)
    block = "\n\n".join(x for x in (f"**{title}**" if title else "", md, legend) if x)
    atomic_write_text(out / f"{name}.md", block + "\n")
    return block
