"""A loaded study: the spec, the base scenario, the sampled points as a sweep of cells.

Every point is one cell of a ``list`` sweep (``sweep.Sweep``) over the base scenario, so the
cells are validated (schema and world) when the study loads, before any runs, and run
through the sweep machinery (resumable, on any backend, cells identified by content). Every
cell keeps the base's seeds: common random numbers across the cells.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ScenarioError, SweepError
from ..scenario import (
    Scenario,
    condition_scenarios,
    get_path,
    set_path,
    validate_scenario,
)
from ..sim.actions import ACT, ACTION_NAMES
from ..sim.tasks import TASKS
from ..sweep import Cell, Sweep, SweepSpec
from ..sweep.cells import load_base
from .design import cell_count, sample
from .spec import DecisionSpec, OutputSpec, StudySpec, read_study

__all__ = ["QUICK", "Study", "load_study"]

#: ``--quick``: the smoke-test size of any study (same code path, fewer of everything).
QUICK = {"trajectories": 2, "n": 8, "evaluation": {"seeds": 1, "episodes": 2,
                                                    "validation_seeds": 1, "validation_episodes": 2}}
#: Most cells a study may have (as a sweep: each cell is a run with its own tuning).
MAX_CELLS = 10_000


@dataclass
class Study:
    """A loaded, validated study file: its points and their cells."""

    path: Path
    spec: StudySpec
    text: str
    base: Scenario           # the base scenario with the study's ``set`` (and --quick) applied
    method: str
    quick: bool
    design: np.ndarray       # the points as SALib drew them (points x parameters)
    points: list[dict[str, Any]]
    sweep: Sweep
    _cells: list[Cell] = field(default_factory=list, repr=False)

    @property
    def name(self) -> str:
        return self.spec.name or self.path.stem

    @property
    def parameters(self) -> list[str]:
        return [p.path for p in self.spec.parameters]

    @property
    def cells(self) -> list[Cell]:
        if not self._cells:
            self._cells = self.sweep.cells()
        return self._cells

    def size_text(self) -> str:
        if self.method == "morris":
            m = self.spec.morris
            return f"Morris, {m.trajectories} trajectories on {m.levels} levels"
        s = self.spec.sobol
        return f"Sobol, n = {s.n}{' with second order' if s.second_order else ''}"


def load_study(path: str | Path, method: str | None = None, quick: bool = False) -> Study:
    """Read and validate a study file, draw its points and validate every cell; every mistake
    is one line naming the file (and field, or cell) before anything runs."""
    p, text, spec = read_study(path)
    if method is not None and method not in ("morris", "sobol"):
        raise SweepError(f"--method {method!r}: expected morris or sobol")
    method = method or spec.method
    if quick:
        spec = spec.model_copy(update={
            "morris": spec.morris.model_copy(update={"trajectories": QUICK["trajectories"]}),
            "sobol": spec.sobol.model_copy(update={"n": QUICK["n"]})})
    n = cell_count(spec, method)
    if n > MAX_CELLS:
        raise SweepError(f"{p}: {method}: {n:,} cells, more than the {MAX_CELLS:,} a study may "
                         "have (each cell is a run with its own tuning); use a smaller sample")
    base = _base(p, spec, quick)
    _check_outputs(p, spec, base)
    x, points = sample(spec, method)
    sweep = Sweep(p, SweepSpec.model_validate({"name": spec.name, "base": spec.base,
                                               "list": points}), base, text)
    study = Study(p, spec, text, base, method, quick, x, points, sweep)
    study.cells  # noqa: B018 - validates every cell up front
    return study


def _base(p: Path, spec: StudySpec, quick: bool) -> Scenario:
    """The base scenario with the study's ``set`` (and ``--quick``'s sizes) applied."""
    base = load_base(p, spec.base)
    d = base.model_dump(mode="json")
    try:
        for k, v in spec.set_.items():
            set_path(d, k, v, where=f"{p}: set")
        if quick:
            d["evaluation"].update(QUICK["evaluation"])
        for i, prm in enumerate(spec.parameters):  # the path exists (its value is replaced)
            set_path(d, prm.path, get_path(d, prm.path), where=f"{p}: parameters[{i}].path")
        return validate_scenario(d, base.source)
    except ScenarioError as e:
        msg = str(e)
        raise SweepError(msg if msg.startswith(f"{p}: ") else f"{p}: set: {msg}") from None


def _check_outputs(p: Path, spec: StudySpec, base: Scenario) -> None:
    """Every output names a policy and condition of the base, every decision a tunable rule."""
    labels = {pc.label: pc for pc in base.policies}
    conds = [name for name, _ in condition_scenarios(base)]
    for kind, items in (("outputs", spec.outputs), ("decisions", spec.decisions)):
        for i, o in enumerate(items):
            where = f"{p}: {kind}[{i}]"
            if o.policy not in labels:
                raise SweepError(f"{where}.policy: {o.policy!r} is not a policy of the base "
                                 f"scenario ({', '.join(labels)})")
            if o.condition is None and len(conds) > 1:
                raise SweepError(f"{where}.condition: the base has conditions "
                                 f"{', '.join(conds)}: name one")
            if o.condition is not None and o.condition not in conds:
                raise SweepError(f"{where}.condition: {o.condition!r} is not a condition of the "
                                 f"base ({', '.join(conds)})")
            if isinstance(o, DecisionSpec):
                _check_decision(where, o, labels[o.policy], base)


def _check_decision(where: str, o: DecisionSpec, pc: Any, base: Scenario) -> None:
    stages = TASKS[base.task.kind].STAGES
    if o.stage is None:
        if pc.kind != "fixed" or not isinstance(pc.k, list) or len(pc.k) < 2:
            raise SweepError(f"{where}: without a stage, a decision is a fixed rule's tuned k: "
                             f"{o.policy!r} is not a fixed rule with a list of k to tune")
        if o.actions is not None:
            raise SweepError(f"{where}.actions: only for a stage rule's stage")
        return
    if pc.kind != "stage_rule" or pc.table is not None:
        raise SweepError(f"{where}.stage: {o.policy!r} is not a tuned stage rule (kind "
                         "stage_rule without a table)")
    if o.stage not in stages:
        raise SweepError(f"{where}.stage: {o.stage!r} is not a stage of {base.task.kind} "
                         f"({', '.join(stages)})")
    bad = [a for a in o.actions or [] if a not in ACTION_NAMES]
    if bad:
        raise SweepError(f"{where}.actions: {bad[0]!r} is not an action ({', '.join(ACTION_NAMES)})")


def counted_actions(o: DecisionSpec) -> list[str]:
    """The actions a stage decision counts as 1 (default: every THINK)."""
    return list(o.actions) if o.actions is not None else [a for a in ACTION_NAMES if a != ACTION_NAMES[ACT]]


def output_specs(study: Study) -> list[OutputSpec | DecisionSpec]:
    return [*study.spec.outputs, *study.spec.decisions]
