"""Running a sweep: every cell not yet stored, on the serial, process or Ray backend.

Cells are the unit of parallelism (each runs its scenario with one worker) and go through the
one process pool (``_pool.imap_unordered``); each result is stored as it comes, and the
results are assembled in cell order, so neither the backend nor an interruption changes them.
"""

from __future__ import annotations

import importlib.util
import json
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pandas as pd

from .._pool import BACKENDS, TaskFailed, imap_unordered
from ..errors import UserError
from ..experiment import run_scenario
from ..rl.cache import ProgressFactory
from ..scenario import Scenario
from .cells import Cell, Sweep, load_sweep
from .markdown import write_sweep_md
from .plots import write_plots
from .store import SweepStore

__all__ = ["CellEvaluator", "ProgressFactory", "run_sweep", "sweep_workers"]

#: ``evaluate(cell scenario) -> summary frame`` (rows: policy, condition, metrics).
CellEvaluator = Callable[[Scenario], pd.DataFrame]


def run_sweep(sweep: Sweep | str | Path, out_dir: str | Path, backend: str = "serial",
              workers: int | None = None, address: str | None = None,
              episodes: int | None = None, seeds: int | None = None,
              progress: ProgressFactory | None = None, overwrite: bool = False, *,
              log: Callable[[str], None] | None = None, plots: bool = True,
              evaluate: CellEvaluator | None = None) -> pd.DataFrame:
    """Run every cell not yet stored in ``out_dir``; return one row per cell x policy x
    condition (cells in sweep order; failed cells absent).

    ``backend``: ``serial``, ``process`` (a spawn process pool, ``workers`` default 2) or
    ``ray`` (a local instance with ``workers`` CPUs, default 2, or the cluster at
    ``address``). ``progress(description, total)`` returns ``advance(n)``, called per cell.
    Failed cells are written to ``failures.csv`` and listed in ``frame.attrs["failures"]``;
    ``log(message)`` hears about each failure as it happens. ``plots=False`` skips the
    figures (``plots/``). ``evaluate(scenario) -> summary`` replaces a cell's run (a
    module-level function, so that a worker can import it: a known-answer stand-in for the
    simulator, ``sensitivity.known``); the default runs the cell's scenario.
    """
    if not isinstance(sweep, Sweep):
        sweep = load_sweep(sweep)
    workers = sweep_workers(backend, workers, address)
    cells = sweep.cells(episodes=episodes, seeds=seeds)
    out = Path(out_dir).expanduser().resolve()
    store = SweepStore(out)
    store.open(sweep, cells, {"episodes": episodes, "seeds": seeds}, overwrite)
    for c in store.drop_damaged(cells):
        if log:
            log(f"cell {c.index} ({c.label}): its stored result could not be read (a damaged "
                "file); running it again")
    failures = _run_missing(sweep, cells, store, backend, workers, address, progress, log,
                            evaluate)

    frame = store.collect(cells, sweep.keys)
    fail_rows = _failure_rows(cells, failures)
    store.write_results(frame, fail_rows)
    figures, notes = (write_plots(frame, sweep, out / "plots") if plots and not frame.empty
                      else ([], []))
    write_sweep_md(out, sweep, cells, frame, fail_rows, figures, notes, backend, workers)
    frame.attrs["failures"] = fail_rows
    frame.attrs["out_dir"] = str(out)
    return frame


def sweep_workers(backend: str, workers: int | None, address: str | None) -> int:
    """Refuse options that do not fit together; the number of workers to use."""
    if backend not in BACKENDS:
        raise UserError(f"--backend {backend!r}: expected one of {', '.join(BACKENDS)}")
    if address and backend != "ray":
        raise UserError("--address joins a ray cluster: use it with --backend ray")
    if workers is not None and workers < 1:
        raise UserError(f"--workers {workers}: must be at least 1")
    if backend == "ray" and importlib.util.find_spec("ray") is None:  # before any folder is made
        raise UserError("--backend ray needs ray, an optional extra: pip install 'rarrl-des[ray]'")
    return 1 if backend == "serial" else (workers or 2)


def _run_missing(sweep: Sweep, cells: list[Cell], store: SweepStore, backend: str, workers: int,
                 address: str | None, progress: ProgressFactory | None,
                 log: Callable[[str], None] | None, evaluate: CellEvaluator | None = None,
                 ) -> dict[str, dict[str, Any]]:
    """Run the cells not stored yet and store each as it finishes; the failures by cell id.

    Two cells with the same scenario (the same id) are one run.
    """
    by_id: dict[str, list[Cell]] = {}
    for c in cells:
        by_id.setdefault(c.cell_id, []).append(c)
    todo = [group[0] for cid, group in by_id.items() if not store.has(cid)]
    advance = progress(f"sweep {sweep.name} ({backend})", len(cells)) if progress else None
    skipped = len(cells) - sum(len(by_id[c.cell_id]) for c in todo)
    if advance and skipped:
        advance(skipped)
    if log and skipped:
        log(f"{skipped} of {len(cells)} cells already finished in {store.out}: skipped")
    failures: dict[str, dict[str, Any]] = {}
    if not todo:  # (a finished sweep starts no pool, nor a ray instance)
        return failures
    results = imap_unordered(_run_cell, [(c.scenario, evaluate) for c in todo], workers,
                             backend=backend, address=address, capture_errors=True)
    for i, r in results:
        cell = todo[i]
        if isinstance(r, TaskFailed):  # the worker died (or ray lost it)
            r = {"ok": False, "error": r.error, "traceback": r.traceback}
        if r.get("ok"):
            store.write_cell(cell.cell_id, r["summary"])
        else:
            failures[cell.cell_id] = r
            if log:
                log(f"cell {cell.index} ({cell.label}) failed on {cell.seeds_text()}: {r['error']}")
        if advance:
            advance(len(by_id[cell.cell_id]))
    return failures


def _run_cell(scn: Scenario, evaluate: CellEvaluator | None = None) -> dict[str, Any]:
    """Run one cell (in any process): its summary, or the error it raised."""
    try:
        if evaluate is not None:
            return {"ok": True, "summary": evaluate(scn)}
        res = run_scenario(scn, workers=1)
        return {"ok": True, "summary": res.summary}
    except Exception as e:  # noqa: BLE001 - reported with the cell; KeyboardInterrupt propagates
        return {"ok": False, "error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()}


def _failure_rows(cells: list[Cell], failures: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per failed cell (cells that share a failed id each get one): ``failures.csv``."""
    return [
        {"cell": c.index, "cell_id": c.cell_id, **c.columns, "values": json.dumps(c.values),
         "seeds": c.seeds_text(), "base_seed": c.scenario.evaluation.base_seed,
         "error": failures[c.cell_id]["error"], "traceback": failures[c.cell_id]["traceback"]}
        for c in cells if c.cell_id in failures
    ]
