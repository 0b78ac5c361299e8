"""Episode records: held in memory, or streamed to parquet parts and combined; ``Results``.

Long runs stay bounded in memory: each job's rows become one arrow table, kept in memory or
written at once as a parquet part (whole or absent: ``_io.atomic_write_path``); the parts are
combined, in job order and one at a time, into ``episodes.parquet``, and the summary reads
back only the columns it needs.
"""

from __future__ import annotations

import shutil
from dataclasses import fields
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from .._io import atomic_write_path
from ..sim.records import REQUEST_COLUMNS, EpisodeRecord

__all__ = ["NOT_SUMMARIZED", "EpisodeSink", "Results", "episode_schema", "request_schema",
           "summary_frame"]

#: Episode columns the summary never reads (left out when it reads the records back).
NOT_SUMMARIZED = ("params", "split")

_ARROW_TYPES = {"int": "int64", "float": "float64", "bool": "bool_", "str": "string"}


def episode_schema(row: dict[str, Any]) -> pa.Schema:
    """The arrow schema of episode rows: typed from ``EpisodeRecord`` (so a float column that
    happens to hold whole numbers in one job stays float), other columns inferred."""
    declared = {}
    for f in fields(EpisodeRecord):
        name = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", "")
        if name in _ARROW_TYPES:
            declared[f.name] = getattr(pa, _ARROW_TYPES[name])()
    declared.update(policy=pa.string(), condition=pa.string(), split=pa.string(),
                    seed=pa.int64(), episode=pa.int64(), params=pa.string())
    inferred = pa.Table.from_pylist([row]).schema
    return pa.schema([(k, declared.get(k, inferred.field(k).type)) for k in row])


def request_schema() -> pa.Schema:
    """The arrow schema of request rows (``requests.parquet``: ``sim.records.REQUEST_COLUMNS``
    after the job's columns)."""
    types = {"robot": pa.int64(), "role": pa.string(), "level": pa.int64(),
             "max_tokens": pa.int64(), "prompt_tokens": pa.int64(),
             "completion_tokens": pa.int64(), "ok": pa.bool_(), "error": pa.string(),
             "attempts": pa.int64()}
    job = [("policy", pa.string()), ("condition", pa.string()), ("split", pa.string()),
           ("seed", pa.int64()), ("episode", pa.int64()), ("train_seed", pa.int64())]
    return pa.schema(job + [(c, types.get(c, pa.float64())) for c in REQUEST_COLUMNS])


class EpisodeSink:
    """Collects each job's episode rows as an arrow table: in memory, or as a parquet part
    in ``parts_dir``. Called as ``sink(i, rows)`` with the job's index ``i``. ``schema``:
    fixed columns (request rows); default: typed from the first episode row."""

    def __init__(self, parts_dir: Path | None = None, schema: pa.Schema | None = None) -> None:
        self.parts_dir = parts_dir
        self.schema: pa.Schema | None = schema
        self.tables: dict[int, pa.Table] = {}
        self.parts: dict[int, Path] = {}
        self.n_rows = 0
        self.n_steps = 0
        if parts_dir is not None:
            parts_dir.mkdir(parents=True, exist_ok=True)

    def __call__(self, i: int, rows: list[dict]) -> None:
        if not rows:
            return
        if self.schema is None:
            self.schema = episode_schema(rows[0])
        table = pa.Table.from_pylist(rows, schema=self.schema)
        self.n_rows += table.num_rows
        if "steps" in rows[0]:
            self.n_steps += sum(int(r["steps"]) for r in rows)
        if self.parts_dir is None:
            self.tables[i] = table
            return
        path = self.parts_dir / f"part-{i:06d}.parquet"
        atomic_write_path(path, lambda tmp: pq.write_table(table, tmp))
        self.parts[i] = path

    def frame(self) -> pd.DataFrame:
        """All rows in job order (in-memory sink)."""
        if not self.tables and self.schema is not None:
            return self.schema.empty_table().to_pandas()
        return pa.concat_tables([self.tables[i] for i in sorted(self.tables)]).to_pandas()

    def combine(self, target: Path) -> None:
        """Concatenate the parts, in job order, into ``target`` (one part in memory at a time)."""
        writer = pq.ParquetWriter(target, self.schema)
        try:
            for i in sorted(self.parts):
                writer.write_table(pq.read_table(self.parts[i], schema=self.schema))
        finally:
            writer.close()
        shutil.rmtree(self.parts_dir, ignore_errors=True)


def summary_frame(path: Path) -> pd.DataFrame:
    """The episode columns the summary reads, from ``episodes.parquet``."""
    names = pq.ParquetFile(path).schema_arrow.names
    return pd.read_parquet(path, columns=[c for c in names if c not in NOT_SUMMARIZED])


class Results:
    """What a run produces: per-episode records and the summary table.

    With a run directory the records live in ``episodes_path`` (``episodes.parquet``) and
    ``episodes`` reads the whole table back on first use; for a large run read only the
    columns needed: ``pd.read_parquet(res.episodes_path, columns=[...])``.
    ``tuned``: the chosen parameters of tuned baselines; ``traces``: the recorded designated
    episodes (``experiment.trace.EpisodeTrace``) by policy, when the run recorded them.
    """

    def __init__(self, summary: pd.DataFrame, episodes: pd.DataFrame | None = None,
                 tuned: dict[str, dict[str, Any]] | None = None, out_dir: Path | None = None,
                 *, episodes_path: Path | None = None, n_episodes: int | None = None,
                 n_steps: int | None = None, traces: dict[str, Any] | None = None) -> None:
        if episodes is None and episodes_path is None:
            raise ValueError("Results needs episodes or episodes_path")
        self.summary = summary
        self._episodes = episodes
        self.tuned = tuned or {}
        self.out_dir = out_dir
        self.episodes_path = episodes_path
        self.traces = traces or {}
        #: One row per LLM call of the test episodes, when the run recorded them (in memory).
        self.requests: pd.DataFrame | None = None
        self.n_episodes = len(episodes) if n_episodes is None and episodes is not None else n_episodes
        self.n_steps = (int(episodes["steps"].sum()) if n_steps is None and episodes is not None
                        else n_steps)

    @property
    def episodes(self) -> pd.DataFrame:
        """One row per robot and episode (read from ``episodes_path`` on first use)."""
        if self._episodes is None:
            self._episodes = pd.read_parquet(self.episodes_path)
        return self._episodes

    def __repr__(self) -> str:
        return (f"Results({len(self.summary)} summary rows, {self.n_episodes} episode rows, "
                f"out_dir={self.out_dir})")
