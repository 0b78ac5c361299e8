"""``rarrl-des run``, ``validate`` and ``report``: a scenario's run directory, and checking it.

The package's heavy modules (pandas, scipy, matplotlib through ``api`` and ``scenario``) are
imported inside the commands, when one runs: ``rarrl-des --help`` does not load them.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Optional

import typer

from .._pool import freeze_import_heap
from .common import STATE, SetOpt, command_line, console, out_console, progress_bars


def run(
    scenario: Annotated[Path, typer.Argument(help="Scenario YAML file.")],
    out: Annotated[Optional[Path], typer.Option(help="Run directory (default: runs/<name>-<time>).")] = None,
    seeds: Annotated[Optional[int], typer.Option(min=1, help="Test seeds (default: the scenario's).")] = None,
    episodes: Annotated[Optional[int], typer.Option(min=1, help="Episodes per seed (default: the scenario's).")] = None,
    workers: Annotated[Optional[int], typer.Option(min=1, help="Worker processes (default: the scenario's).")] = None,
    train_seeds: Annotated[Optional[int], typer.Option(min=1, help="Training seeds of every learned policy, trained in parallel (default: each entry's train_seeds, 1).")] = None,
    backend: Annotated[str, typer.Option(help="Where missing learned policies train, --workers at a time: process (this machine) or ray.")] = "process",
    address: Annotated[Optional[str], typer.Option(help="--backend ray: the cluster's address (default: a local Ray instance).")] = None,
    set_: SetOpt = None,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing run directory.")] = False,
) -> None:
    """Run every policy x condition x seed of a scenario: table, figures, run directory."""
    # imported when the command runs (see the module docstring)
    from ..api import load_scenario, run_scenario
    from ..report.tables import console_table
    from ..rl.spec import with_train_seeds

    freeze_import_heap()  # a CLI process: keep the import heap out of the cycle collector

    scn = load_scenario(scenario, set_ or ())
    if train_seeds is not None:
        scn = with_train_seeds(scn, train_seeds)
    if out is None:
        out = Path("runs") / f"{scn.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    t0 = time.perf_counter()
    try:
        with progress_bars() as bars:
            res = run_scenario(scn, out, seeds=seeds, episodes=episodes, workers=workers,
                               progress=bars, overwrite=overwrite, command=command_line(),
                               train_backend=backend, train_address=address)
    except KeyboardInterrupt:
        kept = (f"{out} was left as it was" if out.exists() else f"{out} was not created")
        learned = any(p.is_learned for p in scn.policies)
        STATE["interrupted"] = (f"interrupted: nothing was written ({kept}; the run's temporary "
                                "folder was removed)" + ("; policies trained before the "
                                "interrupt stay in the cache" if learned else ""))
        raise
    out_console.print(console_table(res.summary))
    wall = time.perf_counter() - t0
    console.print(f"{res.n_episodes} episodes, {res.n_steps} decision steps in {wall:.1f} s; "
                  f"results in [bold]{res.out_dir}[/]")


def validate(
    scenario: Annotated[Path, typer.Argument(help="Scenario YAML file.")],
    set_: SetOpt = None,
) -> None:
    """Check a scenario file (schema, ranges, referenced files) without running it."""
    # imported when the command runs (see the module docstring)
    from ..experiment import make_plan
    from ..scenario import load_scenario

    scn = load_scenario(scenario, set_ or ())
    make_plan(scn)  # resolves every condition and builds every world
    conds = [c.name for c in scn.conditions] or ["default"]
    out_console.print(f"{scenario}: ok ({scn.task.kind}; policies: "
                      f"{', '.join(p.label for p in scn.policies)}; conditions: {', '.join(conds)})")


def report(
    run_dir: Annotated[Path, typer.Argument(help="A run directory written by `rarrl-des run`.")],
    reference: Annotated[Optional[str], typer.Option(help="Policy for the paired t-tests (default: the scenario's).")] = None,
) -> None:
    """Recompute summary.csv, the summary figures and report.md from a run's episodes."""
    # imported when the command runs (see the module docstring)
    from ..report.rundir import episodes_file, rewrite_report
    from ..report.tables import console_table
    from ..scenario import load_scenario

    episodes_file(run_dir)  # not a run directory: say so before reading its scenario
    scn = load_scenario(run_dir / "scenario.resolved.yaml")
    ref = reference or scn.reference_policy
    summary = rewrite_report(run_dir, scn.name, scn.description, ref, command_line())
    out_console.print(console_table(summary))
    console.print(f"rewrote summary.csv, figures and report.md in {run_dir} (reference: {ref})")
