"""Cells: the points of a sweep, each a validated scenario with a content-addressed id.

``cell_id`` is a hash of the cell's resolved scenario (seeds and episodes included; referenced
files by content), so two runs of the same cell share an id, whatever the order of the cells.
"""

from __future__ import annotations

import copy
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ScenarioError, SweepError, UserError
from ..scenario import (
    Scenario,
    condition_scenarios,
    get_path,
    load_scenario,
    set_path,
    validate_scenario,
    world_config,
)
from .spec import SweepSpec, read_spec

__all__ = ["FORMAT", "Cell", "Sweep", "cell_id_of", "load_sweep"]

FORMAT = 1  # version of the folder layout and of the cell-id recipe


def shown_values(values: dict[str, Any]) -> str:
    """A cell's values as ``key=value, ...`` (non-strings as JSON)."""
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
    for p, cfg in zip(d["policies"], scn.policies, strict=True):
        if cfg.is_learned and cfg.checkpoint:
            digests = [_file_digest(scn.resolve_path(f)) for f in cfg.checkpoint_files]
            p["checkpoint"] = digests if isinstance(cfg.checkpoint, list) else digests[0]
    return d


def cell_id_of(scn: Scenario) -> str:
    """The content hash of a cell's scenario (16 hex digits)."""
    blob = json.dumps({"format": FORMAT, "scenario": _identity(scn)}, sort_keys=True)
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
        return shown_values(self.values) or "(base scenario)"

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
        out = []
        for i, values in enumerate(self.spec.cell_values()):
            scn = self._cell_scenario(i, values, base, episodes, seeds)
            dump = scn.model_dump(mode="json")
            columns = {k: _column_value(get_path(dump, k)) for k in self.keys}
            out.append(Cell(i, dict(values), columns, scn, cell_id_of(scn)))
        return out

    def _cell_scenario(self, i: int, values: dict[str, Any], base: dict, episodes: int | None,
                       seeds: int | None) -> Scenario:
        """The base with cell ``i``'s values (and ``episodes``/``seeds``) applied, validated."""
        source = self.base.source
        where = f"{self.path}: cell {i} ({shown_values(values) or 'base'})"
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
        return scn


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


def load_base(p: Path, base: str) -> Scenario:
    """The base scenario a study file ``p`` names (relative to its folder); a bad one is a
    ``SweepError`` naming ``p`` and its ``base``."""
    base_path = Path(base).expanduser()
    if not base_path.is_absolute():
        base_path = p.parent / base_path
    try:
        return load_scenario(base_path)
    except ScenarioError as e:
        raise SweepError(f"{p}: base: {e}") from None


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file and every one of its cells."""
    p, text, spec = read_spec(path)
    base = load_base(p, spec.base)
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
