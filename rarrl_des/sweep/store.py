"""The sweep folder: a manifest, one parquet file per finished cell, the assembled results.

A folder holds one sweep at a time: its manifest (``sweep.json``) records the cells' ids, and
a run into a folder that holds another sweep (or other files) is refused unless
``overwrite``. A cell is stored whole or not at all (written to a temporary file, then
renamed), so a sweep killed at any point resumes where it stopped.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import shutil
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from .._io import (
    atomic_write_path,
    atomic_write_text,
    kind_name,
    read_marker,
    write_marker,
)
from ..errors import SweepError
from .cells import FORMAT, Cell, Sweep

__all__ = ["SweepStore"]

#: Everything a sweep writes into its folder (what ``overwrite`` removes).
OURS = ("cells", "plots", "sweep.json", "sweep.source.yaml", "sweep.csv", "sweep.parquet",
        "failures.csv", "sweep.md")


def fingerprint(cells: list[Cell]) -> str:
    """One hash of every cell id, in order: a folder holds the sweep with this fingerprint."""
    return hashlib.sha256(json.dumps([c.cell_id for c in cells]).encode()).hexdigest()[:16]


class SweepStore:
    """A sweep folder: its manifest, the finished cells, the results."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.cells_dir = out / "cells"

    def cell_path(self, cell_id: str) -> Path:
        return self.cells_dir / f"{cell_id}.parquet"

    def has(self, cell_id: str) -> bool:
        return self.cell_path(cell_id).is_file()

    def drop_damaged(self, cells: list[Cell]) -> list[Cell]:
        """Remove stored cell files that cannot be read (a power cut before the rename's data
        reached the disk, a file truncated by hand): those cells run again. Returns them."""
        damaged = []
        for c in cells:
            p = self.cell_path(c.cell_id)
            if not p.is_file():
                continue
            try:
                pq.read_metadata(p)
            except (OSError, ValueError, pa.ArrowException):
                with contextlib.suppress(OSError):
                    p.unlink()
                damaged.append(c)
        return damaged

    def open(self, sweep: Sweep, cells: list[Cell], settings: dict, overwrite: bool) -> None:
        """Claim the folder for this sweep (keeping the cells of an earlier run of the same
        sweep and settings), clear what a killed run left, write the manifest."""
        fp = fingerprint(cells)
        self._claim(sweep, settings, fp, overwrite)
        try:
            self.cells_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise SweepError(f"{self.out}: cannot write the sweep folder: {e.strerror or e}") from None
        write_marker(self.out, "sweep")  # only a folder with it is ever emptied by --overwrite
        for tmp in self.cells_dir.glob(".*.tmp"):  # left by a killed run
            with contextlib.suppress(OSError):
                tmp.unlink()
        record = {
            "format": FORMAT,
            "name": sweep.name,
            "description": sweep.spec.description,
            "sweep_file": str(sweep.path),
            "base": str(sweep.base.source),
            "kind": sweep.kind,
            "keys": sweep.keys,
            "settings": settings,
            "fingerprint": fp,
            "cells": [{"cell": c.index, "cell_id": c.cell_id, "values": c.values,
                       "seeds": c.seeds_text()} for c in cells],
        }
        atomic_write_text(self.out / "sweep.source.yaml", sweep.text)
        atomic_write_text(self.out / "sweep.json", json.dumps(record, indent=1, default=str) + "\n")

    def _claim(self, sweep: Sweep, settings: dict, fp: str, overwrite: bool) -> None:
        """Refuse a folder that holds something else: another sweep unless ``overwrite`` (then
        empty it), anything but a sweep folder of ours always (issue 30 item 2)."""
        out = self.out
        manifest = out / "sweep.json"
        if out.exists() and not out.is_dir():
            raise SweepError(f"{out}: exists and is not a folder")
        if out.is_dir() and any(out.iterdir()) and not _is_ours(out):
            raise SweepError(f"{out}: exists and is not a sweep folder of rarrl-des ("
                             + _what_it_is(out) + "); not replaced, even with --overwrite "
                             "(choose another --out)")
        if manifest.is_file():
            try:
                old = json.loads(manifest.read_text())
            except (OSError, ValueError):
                old = {}
            if old.get("fingerprint") != fp:
                if not overwrite:
                    raise SweepError(f"{out}: {_mismatch(old, sweep, settings)}; pass --overwrite "
                                     "to replace it, or choose another --out")
                self.wipe()
            elif overwrite:
                self.wipe()
        elif overwrite:
            self.wipe()

    def wipe(self) -> None:  # only ever called on a folder _claim found to be ours
        """Remove what a sweep writes (and nothing else) from the folder."""
        for name in OURS:
            p = self.out / name
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            elif p.exists():
                p.unlink()

    def write_cell(self, cell_id: str, summary: pd.DataFrame) -> None:
        df = summary.reset_index(drop=True).copy()
        df.insert(0, "cell_id", cell_id)
        atomic_write_path(self.cell_path(cell_id), lambda t: df.to_parquet(t, index=False))

    def read_cell(self, cell_id: str) -> pd.DataFrame:
        return pd.read_parquet(self.cell_path(cell_id))

    def collect(self, cells: list[Cell], keys: list[str]) -> pd.DataFrame:
        """Every finished cell's rows, in cell order, with the swept values in front."""
        parts = []
        for c in cells:
            if not self.has(c.cell_id):
                continue
            df = self.read_cell(c.cell_id).drop(columns=["cell_id"])
            front = pd.DataFrame({"cell": [c.index] * len(df), "cell_id": [c.cell_id] * len(df)})
            for k in keys:
                front[k] = [c.columns[k]] * len(df)
            parts.append(pd.concat([front, df], axis=1))
        if not parts:
            return pd.DataFrame(columns=["cell", "cell_id", *keys])
        frame = pd.concat(parts, ignore_index=True)
        for k in keys:
            frame[k] = _one_type(frame[k])
        return frame

    def write_results(self, frame: pd.DataFrame, failures: list[dict[str, Any]]) -> None:
        """``sweep.parquet`` and ``sweep.csv`` (if any cell finished); ``failures.csv`` if
        any cell failed (an old one is removed otherwise)."""
        out = self.out
        if not frame.empty:
            atomic_write_path(out / "sweep.parquet", lambda t: frame.to_parquet(t, index=False))
            atomic_write_path(out / "sweep.csv",
                              lambda t: frame.to_csv(t, index=False, lineterminator="\n"))
        if failures:
            fdf = pd.DataFrame(failures)
            atomic_write_path(out / "failures.csv",
                              lambda t: fdf.to_csv(t, index=False, lineterminator="\n"))
        else:
            with contextlib.suppress(FileNotFoundError):
                (out / "failures.csv").unlink()


def _one_type(col: pd.Series) -> pd.Series:
    """A swept column that mixes numbers and text is written as text."""
    if col.dtype == object and not col.map(lambda v: v is None or isinstance(v, str)).all():
        if not col.map(lambda v: v is None or isinstance(v, (int, float)) and not isinstance(v, bool)).all():
            return col.map(lambda v: v if v is None else str(v))
    return col


def _mismatch(old: dict, sweep: Sweep, settings: dict) -> str:
    """Why a folder's manifest is not this sweep's, in words."""
    if not old:
        return "holds an unreadable sweep.json"
    if old.get("settings") != settings:
        def show(s: dict) -> str:
            return ", ".join(f"--{k} {v}" for k, v in s.items() if v is not None) or "the sweep's own settings"
        return (f"holds a sweep run with {show(old.get('settings') or {})}, "
                f"not {show(settings)}")
    if old.get("sweep_file") != str(sweep.path):
        return f"holds another sweep ({old.get('sweep_file')})"
    return ("holds a different definition of this sweep (the sweep file, its base scenario or "
            "a file they name changed since)")


def _is_ours(out: Path) -> bool:
    """A sweep folder rarrl-des wrote: its marker says so, or (a folder of a version before
    markers) it has no marker and its ``sweep.json`` is a sweep manifest."""
    marker = read_marker(out)
    if marker is not None:
        return marker.get("kind") == "sweep"
    try:
        manifest = json.loads((out / "sweep.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(manifest, dict) and {"format", "fingerprint", "cells"} <= set(manifest)


def _what_it_is(out: Path) -> str:
    marker = read_marker(out)
    if marker is not None:
        return f"a {kind_name(marker.get('kind'))}"
    return "no sweep.json" if not (out / "sweep.json").exists() else "sweep.json is no manifest"
