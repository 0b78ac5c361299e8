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
import yaml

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
    _check_kinds(frame, path)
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
    _check_values(frame, path)
    return frame


#: Columns that hold numbers (``success``: true/false or 0/1), and those that cannot be negative.
_NUMERIC = ("seed", "episode", "robot", "success", "steps", "time_s", "llm_time_s", "llm_wait_s",
            "tokens", "ri", "return_", "budget_total")
_NON_NEGATIVE = ("steps", "time_s", "llm_time_s", "llm_wait_s", "tokens", "ri", "budget_total")
#: What identifies one episode row (a learned policy's rows also by training seed).
_ROW_KEY = ("policy", "condition", "split", "seed", "episode", "robot", "train_seed")


def _check_policies(run_dir: Path, labels: list[str]) -> None:
    """Every policy of the episodes is one the run's ``scenario.resolved.yaml`` names (a run
    written before that file: not checked)."""
    resolved = Path(run_dir) / "scenario.resolved.yaml"
    try:
        policies = yaml.safe_load(resolved.read_text())["policies"]
        known = {p.get("name") or p["kind"] for p in policies}
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError):
        return
    unknown = sorted(set(labels) - known)
    if unknown:
        raise UserError(f"{episodes_file(run_dir)}: policies {unknown} are not the run's "
                        f"({resolved.name} names {sorted(known)}); not summarized")


def _check_kinds(frame: pd.DataFrame, path: Path) -> None:
    """Every number column holds numbers (a damaged or hand-edited file: text, say)."""
    for col in _NUMERIC:
        if not (pd.api.types.is_numeric_dtype(frame[col]) or pd.api.types.is_bool_dtype(frame[col])):
            first = frame[col].iloc[0] if len(frame) else None
            raise UserError(f"{path}: column {col}: holds {frame[col].dtype} values (first: "
                            f"{first!r}), not numbers; not summarized")


def _check_values(frame: pd.DataFrame, path: Path) -> None:
    """Values a run cannot have written: negative counts and times, a success other than 0/1,
    the same episode twice."""
    for col in _NON_NEGATIVE:
        bad = frame[col].to_numpy(dtype=float) < 0
        if bad.any():
            row = int(np.argmax(bad))
            raise UserError(f"{path}: column {col}: {int(bad.sum()):,} negative values (first in "
                            f"row {row}: {frame[col].iloc[row]}); not the records of a run")
    ok = frame["success"].isin([0, 1])
    if not ok.all():
        row = int(np.argmax(~ok.to_numpy()))
        raise UserError(f"{path}: column success: {int((~ok).sum()):,} values other than true "
                        f"and false (first in row {row}: {frame['success'].iloc[row]})")
    key = [c for c in _ROW_KEY if c in frame.columns]
    dup = frame.duplicated(key)
    if dup.any():
        row = int(np.argmax(dup.to_numpy()))
        what = ", ".join(f"{c} {frame[c].iloc[row]}" for c in key)
        raise UserError(f"{path}: {int(dup.sum()):,} episodes appear twice (first: {what}); "
                        "not the records of one run")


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
    _check_policies(run_dir, labels)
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
