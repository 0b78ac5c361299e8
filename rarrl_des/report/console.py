"""The results table on the console: the summary's cells, fitted to a 100-column terminal.

Compared with ``report.md``'s table (``tables.format_summary``) the console one drops metric
columns that are zero in every row (the LLM queue wait of a single robot, say), names each
policy's tuned parameters below the table instead of in a column (they are the same in every
condition), writes ``57.5±7.9**`` without spaces, and folds a cell rather than cutting it:
significance marks are never lost.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import pandas as pd
from rich import box
from rich.table import Table

from .tables import DEFAULT_COLUMNS, MISSING, _looks_numeric, format_summary, table_legend

__all__ = ["console_table", "shown_columns"]

#: Shorter headers than ``report.md``'s, where the cells are narrower than the header.
SHORT_HEADERS = {"EL (steps)": "EL", "LLM time (s)": "LLM (s)", "LLM wait (s)": "Wait (s)"}


def shown_columns(summary: pd.DataFrame) -> list[str]:
    """The default columns present in ``summary`` without ``params`` and without a metric
    that is zero (or missing) in every row, with its spread."""
    out = []
    for c in DEFAULT_COLUMNS:
        if c not in summary.columns or c == "params":
            continue
        values = pd.to_numeric(summary[c], errors="coerce")
        spread = pd.to_numeric(summary.get(f"{c}_se", pd.Series(dtype=float)), errors="coerce")
        if c not in ("policy", "condition") and values.fillna(0).eq(0).all() \
                and spread.fillna(0).eq(0).all() and pd.api.types.is_numeric_dtype(summary[c]):
            continue
        out.append(c)
    return out


def tuned_line(summary: pd.DataFrame) -> str:
    """``tuned parameters: fixed k=5; heuristic threshold=0.4`` (empty without any)."""
    if "params" not in summary.columns:
        return ""
    seen: dict[str, list[str]] = {}
    for pol, par in zip(summary["policy"], summary["params"].fillna("").astype(str), strict=True):
        if par.strip() and par not in seen.setdefault(str(pol), []):
            seen[str(pol)].append(par)
    return "; ".join(f"{p} {', '.join(v)}" for p, v in seen.items() if v)


def console_table(
    summary: pd.DataFrame,
    *,
    title: str | None = None,
    columns: Sequence[str] | None = None,
    spread: Literal["se", "std", "none"] = "se",
    pct: bool = True,
) -> Table:
    """A ``rich.table.Table`` of the summary for the CLI, with the legend (and the tuned
    parameters) as caption; ``columns`` as ``format_summary``'s (default ``shown_columns``)."""
    shown = format_summary(summary, columns=columns or shown_columns(summary), pct=pct,
                           spread=spread)
    caption = table_legend(summary, spread=spread, pct=pct).replace("`", "")
    tuned = tuned_line(summary) if columns is None else ""
    if tuned:
        caption = f"tuned on validation seeds: {tuned}. {caption}"
    if "el" in summary.columns:
        caption = caption.rstrip(".") + "; EL: episode length in steps."
    table = Table(title=title, caption=caption or None, header_style="bold", box=box.SIMPLE_HEAD, caption_justify="left",
                  show_edge=False, pad_edge=False, padding=(0, 0))
    for j, name in enumerate(shown.columns):
        cells = shown.iloc[:, j].tolist()
        numeric = bool(cells) and all(_looks_numeric(c) for c in cells if c != MISSING)
        table.add_column(SHORT_HEADERS.get(str(name), str(name)), justify="right" if numeric else "left", no_wrap=j < 2,
                         overflow="fold")
    for rec in shown.itertuples(index=False, name=None):
        table.add_row(*[str(c).replace(" ± ", "±") for c in rec])
    return table
