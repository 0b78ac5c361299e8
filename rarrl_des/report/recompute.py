"""``rarrl-des report``: a run's summary and report recomputed from its episodes, written as a
new report beside the old one (the run directory is never rewritten).

The episodes are checked before anything is written (a truncated file, a missing column, an
infinite or missing value: one line naming the file and the column), and the new folder is
written all or nothing (staged and renamed, as a run directory). The original command and seeds
are kept (from the run's ``run.json``); the timeline is copied, since it is drawn from episodes
the run recorded and cannot be redrawn from the records.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from .._io import commit_dir, stage_dir
from ..errors import UserError
from ..metrics import summarize
from .markdown import write_report
from .rundir import RUN_RECORD, SeedPlan, learned_notes, summary_figures
from .tables import write_csv

__all__ = ["EPISODE_COLUMNS", "episodes_file", "read_episodes", "read_run_record",
           "recompute_report"]

#: Columns every run's ``episodes.parquet`` has and the summary reads.
EPISODE_COLUMNS = ("policy", "condition", "split", "seed", "episode", "robot", "params",
                   "success", "steps", "time_s", "llm_time_s", "llm_wait_s", "tokens", "ri",
                   "return_", "budget_total", "shock_time_s")
#: Columns that may be NaN (no shock in the episode; no calls for the wait quantiles).
_MAY_BE_NAN = frozenset({"shock_time_s", "wait_p50_s", "wait_p95_s"})


def episodes_file(run_dir: Path) -> Path:
    """A run directory's ``episodes.parquet``; a ``UserError`` if there is none."""
    path = Path(run_dir) / "episodes.parquet"
    if not path.is_file():
        raise UserError(f"{run_dir}: not a run directory (no episodes.parquet)")
    return path


def read_episodes(run_dir: Path) -> pd.DataFrame:
    """The run's episodes, checked: readable, every column the summary needs, finite numbers."""
    path = episodes_file(run_dir)
    try:
        frame = pq.read_table(path).to_pandas()
    except (OSError, pa.ArrowException) as e:
        raise UserError(f"{path}: cannot read it ({' '.join(str(e).split())[:200]}); the run's "
                        "records are damaged: run the scenario again") from None
    missing = [c for c in EPISODE_COLUMNS if c not in frame.columns]
    if missing:
        raise UserError(f"{path}: no column {', '.join(missing)}: not the episodes of a "
                        "rarrl-des run")
    for col in frame.columns:
        if col in _MAY_BE_NAN or not pd.api.types.is_numeric_dtype(frame[col]):
            continue
        bad = ~np.isfinite(frame[col].to_numpy(dtype=float))
        if bad.any():
            row = int(np.argmax(bad))
            raise UserError(f"{path}: column {col}: {int(bad.sum()):,} values are not finite "
                            f"numbers (first in row {row}: {frame[col].iloc[row]}); not summarized")
    if frame.empty:
        raise UserError(f"{path}: no episodes")
    return frame


def read_run_record(run_dir: Path) -> dict[str, Any]:
    """The run's ``run.json`` (empty for a run directory written before it existed)."""
    try:
        rec = json.loads((Path(run_dir) / RUN_RECORD).read_text())
    except FileNotFoundError:
        return {}
    except (OSError, ValueError) as e:
        raise UserError(f"{Path(run_dir) / RUN_RECORD}: cannot read it ({e})") from None
    return rec if isinstance(rec, dict) else {}


def _seeds_text(record: dict[str, Any], episodes: pd.DataFrame) -> str:
    if isinstance(record.get("seeds"), dict):
        try:
            return SeedPlan(**record["seeds"]).describe()
        except TypeError:
            pass
    seeds = sorted(episodes.loc[episodes["split"] == "test", "seed"].unique())
    per_seed = int(episodes.groupby(["policy", "condition", "seed"]).size().max()
                   / max(1, int(episodes["robot"].max()) + 1))
    return f"test seeds {seeds[0]}..{seeds[-1]} x {per_seed} episodes" if seeds else ""


def recompute_report(run_dir: Path, out: Path, name: str, description: str, reference: str,
                     command: str, *, overwrite: bool = False) -> pd.DataFrame:
    """Recompute ``summary.csv`` (paired tests against ``reference``), the summary figures and
    ``report.md`` from ``run_dir``'s episodes into the new folder ``out`` (all or nothing);
    returns the summary. ``command`` (this one) is recorded after the run's own."""
    episodes = read_episodes(run_dir)
    labels = list(dict.fromkeys(episodes["policy"]))
    if reference not in labels:
        raise UserError(f"--reference {reference!r}: not a policy of this run ({labels})")
    record = read_run_record(run_dir)
    params = {(p, c): v for (p, c), v in
              episodes.groupby(["policy", "condition"], sort=False)["params"].first().items()}
    summary = summarize(episodes, reference, params)
    tmp = stage_dir(out, overwrite, "report folder", "report")
    try:
        write_csv(summary, tmp / "summary.csv")
        figs = summary_figures(summary, episodes_file(run_dir), tmp)
        if (Path(run_dir) / "timeline.png").is_file():
            shutil.copyfile(Path(run_dir) / "timeline.png", tmp / "timeline.png")
            figs.append("timeline.png")
        original = record.get("command") or "(not recorded)"
        notes = [f"recomputed from {Path(run_dir).resolve()} with reference `{reference}`"]
        notes += learned_notes(record.get("learned") or [])
        write_report(tmp, name, description, summary, figs, notes,
                     f"{original}\n# this report:\n{command}", _seeds_text(record, episodes))
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    commit_dir(tmp, out, "report", overwrite)
    return summary
