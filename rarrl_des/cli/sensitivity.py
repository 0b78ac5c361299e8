"""``rarrl-des sensitivity``: a thin wrapper over ``rarrl_des.sensitivity``.

The package (SALib, pandas) is imported inside the command, when it runs: ``rarrl-des --help``
does not load it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import echo, progress_bars, say_plan, yaml_mapping


def sensitivity(
    study_file: Annotated[Path, typer.Argument(help="Study YAML file (base scenario, parameters with ranges, outputs, method).")],
    method: Annotated[Optional[str], typer.Option(help="morris or sobol (default: the study file's).")] = None,
    quick: Annotated[bool, typer.Option(help="Smoke-test size: 2 Morris trajectories or Sobol n = 8, 1 seed x 2 episodes per cell (same code path).")] = False,
    out: Annotated[Optional[Path], typer.Option(help="Study folder (default: runs/sensitivity/<name>-<method>); re-running into it resumes.")] = None,
    backend: Annotated[str, typer.Option(help="serial, process or ray.")] = "serial",
    workers: Annotated[Optional[int], typer.Option(min=1, help="Parallel cells (process, ray; default 2).")] = None,
    address: Annotated[Optional[str], typer.Option(help="Join the ray cluster at ADDR (with --backend ray).")] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace a study folder that holds another study.")] = False,
) -> None:
    """Global sensitivity analysis (Morris or Sobol, SALib): which uncertain parameter moves
    each output and each tuned decision; samples, indices, figures; resumable."""
    # imported when the command runs (see the module docstring)
    from ..sensitivity import sensitivity_command

    with progress_bars() as bars:
        sensitivity_command(study_file, out, method=method, quick=quick, backend=backend,
                            workers=workers, address=address, overwrite=overwrite,
                            progress=bars, echo=echo, on_plan=say_plan)


def is_study_file(path: Path) -> bool:
    """A YAML mapping with ``base`` and ``parameters``: a study file (not a sweep file)."""
    data = yaml_mapping(path)
    return data is not None and "base" in data and "parameters" in data


def validate_study(path: Path, overrides: bool) -> None:
    """``rarrl-des validate STUDY.yaml``: the study file and every cell, and the plan."""
    # imported when the command runs (see the module docstring)
    from ..errors import UserError
    from ..sensitivity import load_study, study_plan
    from .common import out_console

    if overrides:
        raise UserError(f"{path}: a study file: --set and --eval-set apply to scenario files")
    study = load_study(path)
    out_console.print(f"{path}: ok (a sensitivity study of {study.base.task.kind}: "
                      f"{len(study.parameters)} parameters, {len(study.cells)} cells)",
                      markup=False, highlight=False)
    say_plan(study_plan(study) + [f"run it with `rarrl-des sensitivity {path}`"])
