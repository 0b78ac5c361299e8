"""Running a study: its cells through ``sweep.run_sweep`` (resumable, any backend), then the
samples, the indices, the figures and ``sensitivity.md``.

The study folder::

    study.json            manifest: the study file, the method and size, the points
    study.source.yaml     a copy of the study file
    sweep/                the sweep of the cells (``sweep``'s resumable folder: re-running
                          into the same folder runs only the cells not finished)
    samples.parquet       one row per cell: its parameters, outputs and decisions
    indices.csv           per output x parameter: mu*, mu, sigma or S1, ST (S2), 95 % intervals
    morris.png | sobol.png, decisions.png
    sensitivity.md        what was run, the ranking per output, the figures

Learned policies (``learned: deploy``, the default) are trained once for the base scenario
(or taken from the cache) and every cell loads those weights (``--eval-set`` semantics:
nothing retrains per cell); ``learned: retrain`` trains them for each cell's world.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .._io import atomic_write_path, atomic_write_text
from ..errors import SweepCellsFailed, SweepError
from ..rl.cache import ProgressFactory, ensure_trained, training_jobs
from ..scenario import validate_scenario
from ..sweep import Sweep, SweepSpec, run_sweep
from ..sweep.run import CellEvaluator
from .design import analyze
from .markdown import write_markdown
from .outputs import index_columns, samples_frame
from .plots import write_figures
from .study import Study

__all__ = ["OURS", "deploy_learned", "run_study"]

#: What a study writes into its folder (besides ``sweep/``, which is the sweep's own).
OURS = ("study.json", "study.source.yaml", "samples.parquet", "indices.csv", "morris.png",
        "sobol.png", "decisions.png", "sensitivity.md")


def deploy_learned(study: Study, progress: ProgressFactory | None = None,
                   backend: str = "process") -> Sweep:
    """The study's sweep with every learned entry pinned to the checkpoints trained (once,
    cached) for the base scenario, so no cell retrains (``learned: retrain``, or no learned
    entry: the sweep as it is)."""
    learned = [i for i, p in enumerate(study.base.policies) if p.is_learned]
    if study.spec.learned == "retrain" or not learned:
        return study.sweep
    jobs = training_jobs(study.base)
    paths = ensure_trained(jobs, progress, backend=backend)
    files: dict[str, list[str]] = {}
    for job, path in zip(jobs, paths, strict=True):
        files.setdefault(job.policy.label, []).append(str(Path(path).resolve()))
    d = study.base.model_dump(mode="json")
    for i in learned:
        d["policies"][i]["checkpoint"] = files[study.base.policies[i].label]
    base = validate_scenario(d, study.base.source)
    spec = SweepSpec.model_validate({"name": study.spec.name, "base": study.spec.base,
                                     "list": study.points})
    return Sweep(study.path, spec, base, study.text)


def run_study(study: Study, out_dir: str | Path, backend: str = "serial",
              workers: int | None = None, address: str | None = None,
              progress: ProgressFactory | None = None, overwrite: bool = False, *,
              log: Callable[[str], None] | None = None,
              evaluate: CellEvaluator | None = None) -> dict[str, Any]:
    """Run every cell not yet finished in ``out_dir``, then analyze: returns ``samples``
    (one row per cell), ``indices`` (``design.INDEX_COLUMNS``) and ``out_dir``.

    ``evaluate`` replaces the simulator in each cell (``sweep.run_sweep``; the known answer
    of ``known.ishigami_cell``). Raises ``SweepCellsFailed`` if a cell failed (after writing
    what finished to ``samples.parquet``)."""
    out = Path(out_dir).expanduser().resolve()
    _claim(out, study, overwrite)
    _write_manifest(out, study)
    sweep = deploy_learned(study, progress) if evaluate is None else study.sweep
    frame = run_sweep(sweep, out / "sweep", backend=backend, workers=workers, address=address,
                      progress=progress, overwrite=overwrite, log=log, plots=False,
                      evaluate=evaluate)
    samples = samples_frame(study, frame)
    atomic_write_path(out / "samples.parquet", lambda t: samples.to_parquet(t, index=False))
    fails = frame.attrs.get("failures", [])
    if fails:
        raise SweepCellsFailed(
            f"{len(fails)} of {len(study.cells)} cells failed (first: cell {fails[0]['cell']}, "
            f"{fails[0]['error']}); see {out}/sweep/failures.csv; finished cells are kept, "
            "re-run the same command to retry the failed ones")
    indices = analyze(study.spec, study.method, study.design, index_columns(study, samples))
    atomic_write_path(out / "indices.csv",
                      lambda t: indices.to_csv(t, index=False, lineterminator="\n"))
    for name in ("morris.png", "sobol.png", "decisions.png"):  # an earlier method's figures
        (out / name).unlink(missing_ok=True)
    figures = write_figures(study, samples, indices, out)
    write_markdown(out, study, samples, indices, [p.name for p in figures], backend)
    return {"samples": samples, "indices": indices, "out_dir": out, "figures": figures}


def _claim(out: Path, study: Study, overwrite: bool) -> None:
    """Refuse a folder that is not a study folder (unless ``overwrite``: then clear ours)."""
    if out.exists() and not out.is_dir():
        raise SweepError(f"{out}: exists and is not a folder")
    manifest = out / "study.json"
    ours = out.is_dir() and manifest.is_file()
    if out.is_dir() and any(out.iterdir()) and not ours and not overwrite:
        raise SweepError(f"{out}: exists and is not a study folder (no study.json); choose "
                         "another --out, or pass --overwrite to write into it")
    if ours and not overwrite:
        try:
            old = [pt.get("cell_id") for pt in json.loads(manifest.read_text())["points"]]
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            old = None
        if old != [c.cell_id for c in study.cells]:
            raise SweepError(f"{out}: holds another study (or another method, size or "
                             "definition of this one); pass --overwrite to replace it, or "
                             "choose another --out")
    if overwrite:
        for name in OURS:
            (out / name).unlink(missing_ok=True)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise SweepError(f"{out}: cannot write the study folder: {e.strerror or e}") from None


def _write_manifest(out: Path, study: Study) -> None:
    record = {
        "name": study.name, "study_file": str(study.path), "base": str(study.base.source),
        "method": study.method, "size": study.size_text(), "quick": study.quick,
        "seed": study.spec.seed, "parameters": study.parameters,
        "points": [{"cell": c.index, "cell_id": c.cell_id, "values": c.values}
                   for c in study.cells],
    }
    atomic_write_text(out / "study.source.yaml", study.text)
    atomic_write_text(out / "study.json", json.dumps(record, indent=1, default=str) + "\n")
