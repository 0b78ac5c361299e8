"""``rarrl-des sensitivity``: the plan (before any cell runs), then the study; the ranking."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..experiment.preview import training_lines
from ..rl.cache import ProgressFactory
from ..scenario import validate_scenario
from ..sweep import Sweep
from ..sweep.preview import sweep_preview
from ..sweep.run import sweep_workers
from .markdown import ranking
from .run import run_study
from .study import Study, load_study

__all__ = ["sensitivity_command", "study_plan"]


def study_plan(study: Study, workers: int = 1) -> list[str]:
    """What the study will run: its method and cells, then the sweep's plan of the cells
    (episodes, rough time); learned entries deployed unchanged are trained once, not per cell."""
    distinct = len({c.cell_id for c in study.cells})
    head = [f"study {study.name}: {study.size_text()}, {len(study.parameters)} parameters -> "
            f"{len(study.cells):,} cells ({distinct:,} distinct)"
            + (" (--quick: smoke-test size)" if study.quick else "")]
    learned = [p for p in study.base.policies if p.is_learned]
    if learned and study.spec.learned == "deploy":
        d = study.base.model_dump(mode="json")
        d["policies"] = [p for p, c in zip(d["policies"], study.base.policies, strict=True)
                         if not c.is_learned]
        rest = validate_scenario(d, study.base.source) if d["policies"] else None
        head += [f"learned policies ({', '.join(p.label for p in learned)}): trained once for "
                 "the base scenario, deployed unchanged in every cell (not estimated below)",
                 *training_lines([study.base], workers)]
        if rest is None:
            return head
        cells = _cells_of(study, rest)
    else:
        cells = study.cells
    return head + sweep_preview(cells, workers).lines()


def _cells_of(study: Study, base: Any) -> list:
    """The study's cells over another base (the plan of the baselines alone)."""
    return Sweep(study.path, study.sweep.spec, base, study.text).cells()


def sensitivity_command(study_file: str | Path, out: str | Path | None = None,
                        method: str | None = None, quick: bool = False,
                        backend: str = "serial", workers: int | None = None,
                        address: str | None = None, overwrite: bool = False,
                        progress: ProgressFactory | None = None,
                        echo: Callable[[str], None] | None = None,
                        on_plan: Callable[[list[str]], None] | None = None) -> dict[str, Any]:
    """What ``rarrl-des sensitivity`` does: load (every cell validated), say the plan, run
    (resuming), analyze; print each output's leading parameters. ``out`` defaults to
    ``runs/sensitivity/<study name>-<method>[-quick]``."""
    study = load_study(study_file, method=method, quick=quick)
    n_workers = sweep_workers(backend, workers, address)  # before any folder is made
    if on_plan:
        on_plan(study_plan(study, n_workers))
    if out is None:
        out = (Path("runs") / "sensitivity"
               / f"{study.name}-{study.method}{'-quick' if quick else ''}")
    res = run_study(study, out, backend=backend, workers=workers, address=address,
                    progress=progress, overwrite=overwrite, log=echo)
    if echo:
        for o in [*study.spec.outputs, *study.spec.decisions]:
            r = ranking(res["indices"], o.name, study.method)
            key = "mu_star" if study.method == "morris" else "ST"
            top = ", ".join(f"{k} {v:.3g}" for k, v in r[key].head(3).items())
            echo(f"{o.name}: {top}")
        echo(f"{len(study.cells)} cells; results in {res['out_dir']}/sensitivity.md")
    return res
