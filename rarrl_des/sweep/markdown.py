"""``sweep.md``: what a sweep ran, what failed, notes, and its figures."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from .._io import atomic_write_text
from .cells import Cell, Sweep

__all__ = ["write_sweep_md"]


def write_sweep_md(out: Path, sweep: Sweep, cells: list[Cell], frame: pd.DataFrame,
                   fail_rows: list[dict], figures: list[str], notes: list[str], backend: str,
                   workers: int) -> None:
    """Write ``out/sweep.md`` (figure paths relative to ``out``)."""
    done = frame["cell"].nunique() if not frame.empty else 0
    lines = [f"# Sweep {sweep.name}", ""]
    if sweep.spec.description:
        lines += [sweep.spec.description.strip(), ""]
    lines += [
        f"- sweep file: `{sweep.path}`",
        f"- base scenario: `{sweep.base.source}`",
        f"- {sweep.kind} over {', '.join(f'`{k}`' for k in sweep.keys)}: {len(cells)} cells, "
        f"{done} finished, {len(fail_rows)} failed (last run: backend {backend}, {workers} worker(s))",
        "- each cell runs every policy x condition of its scenario on its own seeds "
        "(`cells/<cell_id>.parquet`); results are in `sweep.csv` / `sweep.parquet`",
        "",
    ]
    if fail_rows:
        lines += ["## Failed cells", "", "| cell | values | seeds | error |", "|---|---|---|---|"]
        for r in fail_rows:
            err = str(r["error"]).replace("|", "\\|").replace("\n", " ")
            lines.append(f"| {r['cell']} | {r['values']} | {r['seeds']} | {err} |")
        lines += ["", "Re-run the same command to retry them (finished cells are kept).", ""]
    if notes:
        lines += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    if figures:
        lines += ["## Figures", ""] + [f"![{Path(f).stem}]({f})" for f in figures] + [""]
    atomic_write_text(out / "sweep.md", "\n".join(lines))
