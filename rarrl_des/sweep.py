"""Parameter sweeps: a grid (or list, or zip) of scenario variants, run on a backend, resumable.

A sweep file names a base scenario and the keys to vary::

    base: ../runtime_delivery.yaml        # relative to the sweep file
    set: {fleet.robots: 4}                # optional overrides of the base
    grid:                                 # or list: [{key: value, ...}, ...], or zip: {key: [...]}
      llm.latency.inflation: [1.0, 1.5, 2.0]
      llm.concurrency: [1, 2]

Keys are the dotted paths of ``--set`` (list items as ``budget.shocks[0].fraction``). Each
*cell* is the base scenario with the cell's values applied; every cell is validated (schema
and world) before anything runs. A cell runs every policy x condition of its scenario
(``run_scenario``, tuned baselines tuned on the cell's own validation seeds) and gives one
summary row per policy x condition.

The sweep folder::

    sweep.json            manifest: the sweep file, settings, and every cell (values and id)
    sweep.source.yaml     a copy of the sweep file
    cells/<cell_id>.parquet   one file per finished cell (written to a temporary file, then renamed)
    sweep.parquet, sweep.csv  one row per cell x policy x condition: swept values + summary
    failures.csv          cells that raised (values, seeds, error, traceback), if any
    plots/*.png           TSR, time, tokens and queue wait against the swept parameters
    sweep.md              what was run and the figures

``cell_id`` is a hash of the cell's resolved scenario (seeds and episodes included), so a
re-run into the same folder skips finished cells, and a resumed sweep gives exactly the
results of an uninterrupted one: each cell's seeds come from its scenario, never from the
order in which cells happen to run, and results are assembled in cell order.
"""

from __future__ import annotations

import contextlib
import copy
import difflib
import hashlib
import itertools
import json
import re
import shutil
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import pandas as pd
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ._io import atomic_write_path, atomic_write_text
from ._pool import BACKENDS, TaskFailed, imap_unordered
from .errors import ScenarioError, SweepCellsFailed, SweepError, UserError
from .experiment import run_scenario
from .scenario import (
    FileName,
    Scenario,
    condition_scenarios,
    get_path,
    load_scenario,
    set_path,
    split_path,
    validate_scenario,
    world_config,
)

__all__ = [
    "BACKENDS", "Cell", "Sweep", "SweepCellsFailed", "SweepError", "SweepSpec",
    "load_sweep", "run_sweep", "sweep_command",
]

#: The metrics plotted against the swept parameters: (column, axis label, scale, heat-map format).
PLOT_METRICS = (
    ("tsr", "task success rate, TSR (%)", 100.0, "{:.0f}"),
    ("time_s", "time per episode (s)", 1.0, "{:.1f}"),
    ("tokens", "tokens per episode", 1.0, "{:.0f}"),
    ("llm_wait_s", "LLM queue wait per episode (s)", 1.0, "{:.2f}"),
)
_FORMAT = 1  # version of the folder layout and of the cell-id recipe

ProgressFactory = Callable[[str, int], Callable[..., None]]


# --- the sweep file ---------------------------------------------------------------------

NonEmptyList = Annotated[list[Any], Field(min_length=1)]


class SweepSpec(BaseModel):
    """The schema of a sweep file (unknown keys are rejected)."""

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    name: FileName | None = None
    description: str = ""
    base: str
    set_: dict[str, Any] = Field(default_factory=dict, alias="set")
    grid: dict[str, NonEmptyList] | None = None
    list_: Annotated[list[dict[str, Any]], Field(min_length=1)] | None = Field(default=None, alias="list")
    zip_: dict[str, NonEmptyList] | None = Field(default=None, alias="zip")

    @model_validator(mode="after")
    def _one_kind(self) -> SweepSpec:
        given = [k for k, v in (("grid", self.grid), ("list", self.list_), ("zip", self.zip_))
                 if v is not None]
        if len(given) != 1:
            raise ValueError("give exactly one of 'grid', 'list' or 'zip'"
                             + (f" (got {', '.join(given)})" if given else ""))
        if self.grid is not None and not self.grid:
            raise ValueError("grid: give at least one key")
        if self.zip_ is not None:
            if not self.zip_:
                raise ValueError("zip: give at least one key")
            lengths = {k: len(v) for k, v in self.zip_.items()}
            if len(set(lengths.values())) > 1:
                shown = ", ".join(f"{k}: {n}" for k, n in lengths.items())
                raise ValueError(f"zip: the lists must have the same length (got {shown})")
        return self

    @property
    def kind(self) -> str:
        return "grid" if self.grid is not None else "list" if self.list_ is not None else "zip"

    def keys(self) -> list[str]:
        """The swept keys, in order of first appearance."""
        if self.grid is not None:
            return list(self.grid)
        if self.zip_ is not None:
            return list(self.zip_)
        return list(dict.fromkeys(k for cell in self.list_ or [] for k in cell))

    def cell_values(self) -> list[dict[str, Any]]:
        """One ``{key: value}`` per cell: the cartesian product (last key fastest), the list,
        or the zipped lists."""
        if self.grid is not None:
            keys = list(self.grid)
            return [dict(zip(keys, combo, strict=True))
                    for combo in itertools.product(*(self.grid[k] for k in keys))]
        if self.zip_ is not None:
            keys = list(self.zip_)
            n = len(next(iter(self.zip_.values())))
            return [{k: self.zip_[k][i] for k in keys} for i in range(n)]
        return [dict(c) for c in self.list_ or []]


def _format_spec_error(err: dict) -> str:
    loc = [p for p in err.get("loc", ()) if p not in ("function-after",)]
    field_ = ""
    for p in loc:
        field_ += f"[{p}]" if isinstance(p, int) else (f".{p}" if field_ else str(p))
    msg = str(err.get("msg", "invalid"))
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    if err.get("type") == "extra_forbidden" and loc:
        valid = [f.alias or n for n, f in SweepSpec.model_fields.items()]
        hint = difflib.get_close_matches(str(loc[-1]), valid, n=1)
        msg = "unknown key" + (f" (did you mean {hint[0]!r}?)" if hint else "")
    return f"{field_}: {msg}" if field_ else msg


def _shown(values: dict[str, Any]) -> str:
    return ", ".join(f"{k}={json.dumps(v) if not isinstance(v, str) else v}" for k, v in values.items())


def _column_value(v: Any) -> Any:
    """A swept value as a table cell: scalars as they are, anything else as JSON."""
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    return json.dumps(v, sort_keys=True)


def _file_digest(p: Path) -> str:
    try:
        return hashlib.sha256(p.read_bytes()).hexdigest()[:16]
    except OSError:
        return f"missing:{p}"


def _identity(scn: Scenario) -> dict[str, Any]:
    """What determines a cell's results: the scenario (without name, description and worker
    count), with referenced files (latency traces, checkpoints) by content, not by path."""
    d = scn.model_dump(mode="json", exclude={"name", "description"})
    d["evaluation"].pop("workers", None)
    lat = d["llm"]["latency"]
    if lat.get("path"):
        lat["path"] = _file_digest(scn.resolve_path(lat["path"]))
    for p in d["policies"]:
        if p.get("checkpoint"):
            p["checkpoint"] = _file_digest(scn.resolve_path(p["checkpoint"]))
    return d


def cell_id_of(scn: Scenario) -> str:
    blob = json.dumps({"format": _FORMAT, "scenario": _identity(scn)}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Cell:
    """One point of a sweep: its values, the resolved scenario, and a content hash."""

    index: int
    values: dict[str, Any]          # as given in the sweep file
    columns: dict[str, Any]         # every swept key's resolved value (list cells: base value if unset)
    scenario: Scenario
    cell_id: str

    @property
    def label(self) -> str:
        return _shown(self.values) or "(base scenario)"

    def seeds_text(self) -> str:
        ev = self.scenario.evaluation
        text = (f"test seeds {ev.base_seed}..{ev.base_seed + ev.seeds - 1} x {ev.episodes} episodes")
        tunable = any(isinstance(getattr(p, a, None), list) and len(getattr(p, a)) > 1
                      for p in self.scenario.policies for a in ("k", "threshold"))
        if tunable:
            text += (f"; validation seeds {ev.base_seed}..{ev.base_seed + ev.validation_seeds - 1}"
                     f" x {ev.validation_episodes} episodes")
        return text


@dataclass
class Sweep:
    """A loaded, validated sweep file."""

    path: Path
    spec: SweepSpec
    base: Scenario              # the base scenario with the sweep's ``set`` applied
    text: str = ""
    _cells: dict[tuple, list[Cell]] = field(default_factory=dict, repr=False)

    @property
    def name(self) -> str:
        return self.spec.name or self.path.stem

    @property
    def kind(self) -> str:
        return self.spec.kind

    @property
    def keys(self) -> list[str]:
        return self.spec.keys()

    def cells(self, *, episodes: int | None = None, seeds: int | None = None) -> list[Cell]:
        """Every cell, validated (schema and world). ``episodes``/``seeds`` override every
        cell's ``evaluation`` (as ``--episodes``/``--seeds`` do)."""
        key = (episodes, seeds)
        if key not in self._cells:
            self._cells[key] = self._build_cells(episodes, seeds)
        return self._cells[key]

    def _build_cells(self, episodes: int | None, seeds: int | None) -> list[Cell]:
        base = self.base.model_dump(mode="json")
        source = self.base.source
        keys = self.keys
        out = []
        for i, values in enumerate(self.spec.cell_values()):
            where = f"{self.path}: cell {i} ({_shown(values) or 'base'})"
            d = copy.deepcopy(base)
            try:
                for k, v in values.items():
                    set_path(d, k, copy.deepcopy(v), where=f"{self.path}: {self.kind}")
                if episodes is not None:
                    d["evaluation"]["episodes"] = episodes
                if seeds is not None:
                    d["evaluation"]["seeds"] = seeds
                d["evaluation"]["workers"] = 1  # cells are the unit of parallelism
                scn = validate_scenario(d, source)
            except ScenarioError as e:
                msg = str(e)
                if msg.startswith(f"{self.path}: "):  # a bad key: already names the sweep file
                    raise SweepError(f"{msg} (in cell {i})") from None
                raise SweepError(f"{where}: {_strip_source(msg, source)}") from None
            try:
                _check_world(scn)
            except UserError as e:
                raise SweepError(f"{where}: {_strip_source(str(e), source)}") from None
            dump = scn.model_dump(mode="json")
            columns = {k: _column_value(get_path(dump, k)) for k in keys}
            out.append(Cell(i, dict(values), columns, scn, cell_id_of(scn)))
        return out


def _strip_source(msg: str, source: Path | None) -> str:
    for prefix in (f"{source}: ", "<scenario>: "):
        if source is not None and msg.startswith(prefix):
            return msg[len(prefix):]
    return msg


def _check_world(scn: Scenario) -> None:
    """What ``rarrl-des validate`` checks beyond the schema: every condition builds a world."""
    variants = sorted({getattr(p, "variant", "full") for p in scn.policies})
    for _name, cs in condition_scenarios(scn):
        for v in variants:
            world_config(cs, variant=v)


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file and every one of its cells."""
    p = Path(path)
    if not p.exists():
        raise SweepError(f"{p}: no such sweep file")
    if p.is_dir():
        raise SweepError(f"{p}: is a directory, not a sweep file")
    p = p.resolve()
    try:
        text = p.read_text()
        data = yaml.safe_load(text)
    except (OSError, UnicodeDecodeError) as e:
        raise SweepError(f"{p}: cannot read: {e}") from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        line = f" at line {mark.line + 1}" if mark is not None else ""
        raise SweepError(f"{p}: not valid YAML{line}: {getattr(e, 'problem', None) or 'invalid'}") from None
    if not isinstance(data, dict):
        raise SweepError(f"{p}: a sweep file must be a YAML mapping, got {type(data).__name__}")
    try:
        spec = SweepSpec.model_validate(data)
    except ValidationError as e:
        errs = e.errors()
        more = f" (and {len(errs) - 1} more)" if len(errs) > 1 else ""
        raise SweepError(f"{p}: {_format_spec_error(errs[0])}{more}") from None
    for k in spec.keys():
        try:
            split_path(k)
        except ScenarioError:
            raise SweepError(f"{p}: {spec.kind}: {k!r} is not a key path "
                             "(expected e.g. llm.latency.inflation or budget.shocks[0].fraction)") from None
    base_path = Path(spec.base).expanduser()
    if not base_path.is_absolute():
        base_path = p.parent / base_path
    try:
        base = load_scenario(base_path)
    except ScenarioError as e:
        raise SweepError(f"{p}: base: {e}") from None
    if spec.set_:
        d = base.model_dump(mode="json")
        try:
            for k, v in spec.set_.items():
                set_path(d, k, v, where=f"{p}: set")
            base = validate_scenario(d, base.source)
        except ScenarioError as e:
            msg = str(e)
            raise SweepError(msg if msg.startswith(f"{p}: ")
                             else f"{p}: set: {_strip_source(msg, base.source)}") from None
    sw = Sweep(p, spec, base, text)
    sw.cells()  # validate every cell up front
    return sw


# --- the sweep folder -------------------------------------------------------------------

_OURS = ("cells", "plots", "sweep.json", "sweep.source.yaml", "sweep.csv", "sweep.parquet",
         "failures.csv", "sweep.md")


def _fingerprint(cells: list[Cell]) -> str:
    return hashlib.sha256(json.dumps([c.cell_id for c in cells]).encode()).hexdigest()[:16]


class _Store:
    def __init__(self, out: Path) -> None:
        self.out = out
        self.cells_dir = out / "cells"

    def cell_path(self, cell_id: str) -> Path:
        return self.cells_dir / f"{cell_id}.parquet"

    def has(self, cell_id: str) -> bool:
        return self.cell_path(cell_id).is_file()

    def open(self, sweep: Sweep, cells: list[Cell], settings: dict, overwrite: bool) -> None:
        out = self.out
        manifest = out / "sweep.json"
        fp = _fingerprint(cells)
        if out.exists() and not out.is_dir():
            raise SweepError(f"{out}: exists and is not a folder")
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
        elif out.is_dir() and any(out.iterdir()) and not overwrite:
            raise SweepError(f"{out}: exists and is not a sweep folder (no sweep.json); "
                             "choose another --out, or pass --overwrite to write into it")
        elif overwrite:
            self.wipe()
        try:
            self.cells_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise SweepError(f"{out}: cannot write the sweep folder: {e.strerror or e}") from None
        for tmp in self.cells_dir.glob(".*.tmp"):  # left by a killed run
            with contextlib.suppress(OSError):
                tmp.unlink()
        record = {
            "format": _FORMAT,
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
        atomic_write_text(out / "sweep.source.yaml", sweep.text)
        atomic_write_text(manifest, json.dumps(record, indent=1, default=str) + "\n")

    def wipe(self) -> None:
        for name in _OURS:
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


def _mismatch(old: dict, sweep: Sweep, settings: dict) -> str:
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


# --- running a cell ---------------------------------------------------------------------


def _run_cell(payload: tuple[int, str, Scenario]) -> dict[str, Any]:
    """Run one cell (in any process): its summary, or the error it raised."""
    _index, _cell_id, scn = payload
    try:
        res = run_scenario(scn, workers=1)
        return {"ok": True, "summary": res.summary}
    except Exception as e:  # noqa: BLE001 - reported with the cell; KeyboardInterrupt propagates
        return {"ok": False, "error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()}


# --- the sweep --------------------------------------------------------------------------


def run_sweep(
    sweep: Sweep | str | Path,
    out_dir: str | Path,
    backend: str = "serial",
    workers: int | None = None,
    address: str | None = None,
    episodes: int | None = None,
    seeds: int | None = None,
    progress: ProgressFactory | None = None,
    overwrite: bool = False,
    *,
    log: Callable[[str], None] | None = None,
    plots: bool = True,
) -> pd.DataFrame:
    """Run every cell not yet stored in ``out_dir``; return one row per cell x policy x
    condition (cells in sweep order; failed cells absent).

    ``backend``: ``serial``, ``process`` (a spawn process pool, ``workers`` default 2) or
    ``ray`` (a local instance with ``workers`` CPUs, default 2, or the cluster at
    ``address``). ``progress(description, total)`` returns ``advance(n)``, called per cell.
    Failed cells are written to ``failures.csv`` and listed in ``frame.attrs["failures"]``;
    ``log(message)`` hears about each failure as it happens. ``plots=False`` skips the
    figures (``plots/``).
    """
    if not isinstance(sweep, Sweep):
        sweep = load_sweep(sweep)
    if backend not in BACKENDS:
        raise UserError(f"--backend {backend!r}: expected one of {', '.join(BACKENDS)}")
    if address and backend != "ray":
        raise UserError("--address joins a ray cluster: use it with --backend ray")
    if workers is not None and workers < 1:
        raise UserError(f"--workers {workers}: must be at least 1")
    workers = 1 if backend == "serial" else (workers or 2)
    cells = sweep.cells(episodes=episodes, seeds=seeds)
    out = Path(out_dir).expanduser().resolve()
    store = _Store(out)
    store.open(sweep, cells, {"episodes": episodes, "seeds": seeds}, overwrite)

    # Unique cells (two cells with the same scenario are one run) not finished yet.
    by_id: dict[str, list[Cell]] = {}
    for c in cells:
        by_id.setdefault(c.cell_id, []).append(c)
    todo = [group[0] for cid, group in by_id.items() if not store.has(cid)]
    advance = progress(f"sweep {sweep.name} ({backend})", len(cells)) if progress else None
    skipped = len(cells) - sum(len(by_id[c.cell_id]) for c in todo)
    if advance and skipped:
        advance(skipped)
    if log and skipped:
        log(f"{skipped} of {len(cells)} cells already finished in {out}: skipped")

    failures: dict[str, dict[str, Any]] = {}
    first = {c.cell_id: c for c in todo}

    def on_result(payload: tuple[int, str, Scenario], r: dict[str, Any]) -> None:
        cid = payload[1]
        cell = first[cid]
        if r.get("ok"):
            store.write_cell(cid, r["summary"])
        else:
            failures[cid] = r
            if log:
                log(f"cell {cell.index} ({cell.label}) failed on {cell.seeds_text()}: {r['error']}")
        if advance:
            advance(len(by_id[cid]))

    if todo:
        payloads = [(c.index, c.cell_id, c.scenario) for c in todo]
        for i, r in imap_unordered(_run_cell, [(p,) for p in payloads], workers,
                                   backend=backend, address=address, capture_errors=True):
            if isinstance(r, TaskFailed):  # the worker died (or ray lost it)
                r = {"ok": False, "error": r.error, "traceback": r.traceback}
            on_result(payloads[i], r)

    frame = _collect(store, cells, sweep.keys)
    fail_rows = [
        {"cell": c.index, "cell_id": c.cell_id, **c.columns, "values": json.dumps(c.values),
         "seeds": c.seeds_text(), "base_seed": c.scenario.evaluation.base_seed,
         "error": failures[c.cell_id]["error"], "traceback": failures[c.cell_id]["traceback"]}
        for c in cells if c.cell_id in failures
    ]
    if not frame.empty:
        atomic_write_path(out / "sweep.parquet", lambda t: frame.to_parquet(t, index=False))
        atomic_write_path(out / "sweep.csv",
                            lambda t: frame.to_csv(t, index=False, lineterminator="\n"))
    if fail_rows:
        fdf = pd.DataFrame(fail_rows)
        atomic_write_path(out / "failures.csv",
                            lambda t: fdf.to_csv(t, index=False, lineterminator="\n"))
    else:
        with contextlib.suppress(FileNotFoundError):
            (out / "failures.csv").unlink()
    figures, notes = (write_plots(frame, sweep, out / "plots") if plots and not frame.empty
                      else ([], []))
    _write_report(out, sweep, cells, frame, fail_rows, figures, notes, backend, workers)
    frame.attrs["failures"] = fail_rows
    frame.attrs["out_dir"] = str(out)
    return frame


def _collect(store: _Store, cells: list[Cell], keys: list[str]) -> pd.DataFrame:
    """Every finished cell's rows, in cell order, with the swept values in front."""
    parts = []
    for c in cells:
        if not store.has(c.cell_id):
            continue
        df = store.read_cell(c.cell_id).drop(columns=["cell_id"])
        front = pd.DataFrame({"cell": [c.index] * len(df), "cell_id": [c.cell_id] * len(df)})
        for k in keys:
            front[k] = [c.columns[k]] * len(df)
        parts.append(pd.concat([front, df], axis=1))
    if not parts:
        return pd.DataFrame(columns=["cell", "cell_id", *keys])
    frame = pd.concat(parts, ignore_index=True)
    for k in keys:  # a column that mixes numbers and text is written as text
        col = frame[k]
        if col.dtype == object and not col.map(lambda v: v is None or isinstance(v, str)).all():
            if not col.map(lambda v: v is None or isinstance(v, (int, float)) and not isinstance(v, bool)).all():
                frame[k] = col.map(lambda v: v if v is None else str(v))
    return frame


# --- plots and report -------------------------------------------------------------------


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", str(s)).strip("_") or "x"


def _axes(frame: pd.DataFrame, sweep: Sweep) -> list[str]:
    """The swept keys that take more than one value (a zip's keys move together: the first)."""
    varying = [k for k in sweep.keys if k in frame.columns and frame[k].nunique(dropna=False) > 1]
    if sweep.kind == "zip":
        return varying[:1]
    return varying


def write_plots(frame: pd.DataFrame, sweep: Sweep, folder: Path) -> tuple[list[str], list[str]]:
    """Line plots (one swept axis, hue = policy) or heat maps (two axes, one per policy and
    metric), per condition. Returns (figure paths relative to the sweep folder, notes)."""
    from .report import figures  # report/ sits above sweep.py: imported only when plotting

    if folder.exists():
        shutil.rmtree(folder, ignore_errors=True)
    axes = _axes(frame, sweep)
    notes: list[str] = []
    paths: list[str] = []
    if not axes:
        notes.append("no swept key takes more than one value among the finished cells: nothing to plot")
        return paths, notes
    if sweep.kind == "zip" and len([k for k in sweep.keys if frame[k].nunique() > 1]) > 1:
        others = [k for k in sweep.keys if k != axes[0]]
        notes.append(f"zip: {', '.join(others)} move together with {axes[0]}; plots use {axes[0]} as x")
    if len(axes) > 2:
        notes.append(f"{len(axes)} swept axes ({', '.join(axes)}): plots cover one or two axes, so "
                     "none were drawn; see sweep.csv (e.g. pandas pivot_table on two of them)")
        return paths, notes
    conds = list(dict.fromkeys(frame["condition"]))
    folder.mkdir(parents=True, exist_ok=True)
    for cond in conds:
        sub = frame[frame["condition"] == cond]
        csuf = f"__{_slug(cond)}" if len(conds) > 1 else ""
        ctitle = f" ({cond})" if len(conds) > 1 else ""
        for metric, label, scale, fmt in PLOT_METRICS:
            if metric not in sub.columns:
                continue
            if len(axes) == 1:
                x = axes[0]
                p = folder / f"{metric}_vs_{_slug(x)}{csuf}.png"
                err = f"{metric}_se" if f"{metric}_se" in sub.columns else None
                figures.plot_lines(sub, x, metric, "policy", p, x, label, err,
                                   title=f"{label} against {x}{ctitle}", yscale=scale,
                                   hue_label="policy")
                paths.append(str(p.relative_to(folder.parent)))
            else:
                x, y = axes
                for pol in dict.fromkeys(sub["policy"]):
                    ps = sub[sub["policy"] == pol]
                    p = folder / f"{metric}__{_slug(pol)}{csuf}.png"
                    figures.plot_heatmap(ps, x, y, metric, p, x, y,
                                         f"{label}: {pol}{ctitle}", fmt=fmt, scale=scale,
                                         cbar_label=label)
                    paths.append(str(p.relative_to(folder.parent)))
    return paths, notes


def _write_report(out: Path, sweep: Sweep, cells: list[Cell], frame: pd.DataFrame,
                  fail_rows: list[dict], figures_: list[str], notes: list[str], backend: str,
                  workers: int) -> None:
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
    if figures_:
        lines += ["## Figures", ""] + [f"![{Path(f).stem}]({f})" for f in figures_] + [""]
    atomic_write_text(out / "sweep.md", "\n".join(lines))


# --- command line -----------------------------------------------------------------------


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
    ``SweepCellsFailed`` (exit code 1) at the end if any cell failed."""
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
