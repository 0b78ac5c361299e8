"""``rarrl-des sweep``: load a sweep file, run it (resuming), report; fail if a cell failed."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pandas as pd

from ..errors import SweepCellsFailed
from .cells import load_sweep
from .run import ProgressFactory, run_sweep

__all__ = ["sweep_command"]


def sweep_command(
    sweep_file: str | Path,
    out: str | Path | None = None,
    backend: str = "serial",
    workers: int | None = None,
    address: str | None = None,
    episodes: int | None = None,
    seeds: int | None = None,
    overwrite: bool = False,
    progress: ProgressFactory | None = None,
    echo: Callable[[str], None] | None = None,
    plots: bool = True,
) -> pd.DataFrame:
    """What ``rarrl-des sweep`` does: load, run (resuming), report; raises
    ``SweepCellsFailed`` (exit code 1) at the end if any cell failed. ``out`` defaults to
    ``runs/sweeps/<sweep name>``."""
    sw = load_sweep(sweep_file)
    out = Path(out) if out is not None else Path("runs") / "sweeps" / sw.name
    frame = run_sweep(sw, out, backend=backend, workers=workers, address=address,
                      episodes=episodes, seeds=seeds, progress=progress, overwrite=overwrite,
                      log=echo, plots=plots)
    out_dir = frame.attrs.get("out_dir", str(out))
    fails = frame.attrs.get("failures", [])
    n = len(sw.cells(episodes=episodes, seeds=seeds))
    if echo:
        done = frame["cell"].nunique() if not frame.empty else 0
        echo(f"{done} of {n} cells finished; results in {out_dir}/sweep.csv")
    if fails:
        raise SweepCellsFailed(
            f"{len(fails)} of {n} cells failed (first: cell {fails[0]['cell']}, "
            f"{fails[0]['error']}); see {out_dir}/failures.csv; finished cells are kept, "
            "re-run the same command to retry the failed ones")
    return frame
