"""``rarrl-des calibrate``, ``sweep`` and ``reproduce``: thin wrappers over their packages.

Each package is imported inside its command, when it runs: ``rarrl-des --help`` does not load
them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import console, echo, out_console, progress_bars, say_plan

#: Most cells a sweep may have: each cell is a run (with its own tuning) whose identity and
#: results the sweep holds in memory, and 10,000 cells already take hours on a few cores.
MAX_SWEEP_CELLS = 10_000


def sweep_plan(path: Path, episodes: int | None = None, seeds: int | None = None,
               workers: int = 1) -> list[str]:
    """Refuse a sweep of more than ``MAX_SWEEP_CELLS`` cells (counted before any cell is
    built), then validate every cell and say how much it will run and roughly how long on
    ``workers`` parallel cells (``sweep.preview``)."""
    # imported when the command runs (see the module docstring)
    import math

    from ..errors import UserError
    from ..sweep.cells import load_sweep
    from ..sweep.preview import sweep_preview
    from ..sweep.spec import read_spec

    p, _text, spec = read_spec(path)
    lists = spec.grid or spec.zip_ or {}
    n = (math.prod(len(v) for v in lists.values()) if spec.grid is not None
         else len(spec.list_ or []) if spec.list_ is not None else len(next(iter(lists.values()))))
    if n > MAX_SWEEP_CELLS:
        raise UserError(f"{p}: {spec.kind}: {n:,} cells, more than the {MAX_SWEEP_CELLS:,} a "
                        "sweep may have (each cell is a run with its own tuning); split it "
                        "into several sweeps or use fewer values")
    return sweep_preview(load_sweep(path).cells(episodes=episodes, seeds=seeds), workers).lines()


def _reproduce_plan(out: Path, quick: bool, workers: int, study: list[str] | None) -> list[str]:
    """The trainings ``reproduce`` will do (the cache it uses: $RARRL_DES_CACHE or OUT/cache)."""
    # imported when the command runs (see the module docstring)
    import os

    from ..errors import UserError
    from ..experiment.preview import training_lines
    from ..studies.reproduce import STUDIES, STUDY_WALL_S, study_scenarios

    chosen = list(study or STUDIES)
    if any(s not in STUDIES for s in chosen):
        raise UserError(f"--study {[s for s in chosen if s not in STUDIES]}: choose from "
                        f"{list(STUDIES)}")
    old = os.environ.get("RARRL_DES_CACHE")
    os.environ["RARRL_DES_CACHE"] = old or str(Path(out).resolve() / "cache")
    try:
        lines = training_lines(study_scenarios(out, quick, chosen), workers)
    finally:
        if old is None:
            os.environ.pop("RARRL_DES_CACHE", None)
    head = (f"reproduce {'--quick ' if quick else ''}{len(chosen)} studies into {out}: "
            "first the trainings, then the studies")
    if quick:
        return [head + " (their episodes are not estimated)"] + lines
    # ``workers`` studies at a time: their summed time over the workers, the longest at least
    times = [STUDY_WALL_S[s] for s in chosen]
    est = max(max(times), sum(times) / workers)
    return [head] + lines + [
        f"studies: ~{est / 60:.0f} min on {workers} worker{'s' if workers > 1 else ''} "
        "(measured on a 2 GHz Xeon, docs/benchmarks.md 9; longer on a loaded machine)"]


def calibrate(
    latencies: Annotated[Path, typer.Argument(help="CSV (or one number per line) of measured latencies in seconds, or an llmperf .json (its failures become an llm.faults block).")],
    column: Annotated[Optional[str], typer.Option(help="Column holding the latencies (llmperf: end_to_end_latency_s or ttft_s).")] = None,
    out: Annotated[Optional[Path], typer.Option(help="Output folder (default: runs/calibrate-<trace>-<time>/).")] = None,
    dist: Annotated[Optional[str], typer.Option(help="Force the block's distribution (lognormal, gamma, weibull, shifted_lognormal, shifted_gamma, shifted_weibull, mixture, empirical).")] = None,
    token_dependent: Annotated[bool, typer.Option("--token-dependent", help="llmperf only: fit latency = TTFT + ITL x completion_tokens (TTFT and ITL each a fitted distribution).")] = False,
    overwrite: Annotated[bool, typer.Option(help="Replace a calibration folder that this tool wrote (as a whole).")] = False,
) -> None:
    """Fit lognormal, gamma, Weibull (each also shifted) and a two-lognormal mixture to measured
    LLM latencies; pick by BIC, check p50/p90/p95/p99; print a scenario block."""
    # imported when the command runs (see the module docstring)
    import time

    from ..calibrate import run_calibrate

    if out is None:  # under runs/, as every command's output: never into the repository
        out = Path("runs") / f"calibrate-{latencies.stem}-{time.strftime('%Y%m%d-%H%M%S')}"
    run_calibrate(latencies, column=column, out_dir=out, dist=dist, console=out_console,
                  token_dependent=token_dependent, overwrite=overwrite)


def sweep(
    sweep_file: Annotated[Path, typer.Argument(help="Sweep YAML file (base scenario + grid, list or zip).")],
    out: Annotated[Optional[Path], typer.Option(help="Sweep folder (default: runs/sweeps/<name>); re-running into it resumes.")] = None,
    backend: Annotated[str, typer.Option(help="serial, process or ray.")] = "serial",
    workers: Annotated[Optional[int], typer.Option(min=1, help="Parallel cells (process, ray; default 2).")] = None,
    address: Annotated[Optional[str], typer.Option(help="Join the ray cluster at ADDR (with --backend ray).")] = None,
    episodes: Annotated[Optional[int], typer.Option(min=1, help="Episodes per seed in every cell.")] = None,
    seeds: Annotated[Optional[int], typer.Option(min=1, help="Test seeds in every cell.")] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace a sweep folder that holds another sweep.")] = False,
    plots: Annotated[bool, typer.Option("--plots/--no-plots", help="Draw TSR, time, tokens and queue wait against the swept keys.")] = True,
) -> None:
    """Run a parameter sweep: one row per cell x policy x condition, plots; resumable."""
    # imported when the command runs (see the module docstring)
    from ..sweep import sweep_command
    from ..sweep.run import sweep_workers

    say_plan(sweep_plan(sweep_file, episodes, seeds, sweep_workers(backend, workers, address)))
    with progress_bars() as bars:
        sweep_command(sweep_file, out, backend=backend, workers=workers, address=address,
                      episodes=episodes, seeds=seeds, overwrite=overwrite, progress=bars,
                      plots=plots, echo=echo)


def reproduce(
    out: Annotated[Path, typer.Option(help="Output folder for every study.")] = Path("runs/reproduce"),
    quick: Annotated[bool, typer.Option(help="Fewer seeds, episodes and training steps (same code paths).")] = False,
    workers: Annotated[int, typer.Option(min=1, help="Worker processes.")] = 2,
    study: Annotated[Optional[list[str]], typer.Option(metavar="NAME", help="Run only these studies (repeatable).")] = None,
    backend: Annotated[str, typer.Option(help="Where the learned policies train, --workers at a time: process (this machine) or ray (the studies run here).")] = "process",
    address: Annotated[Optional[str], typer.Option(help="--backend ray: the cluster's address (default: a local Ray instance); its workers must see the cache folder.")] = None,
) -> None:
    """Regenerate every table and figure of the RARRL paper on this model (docs/results.md).

    Says first which learned policies will be trained and which are cached.
    """
    # imported when the command runs (see the module docstring)
    from .._pool import check_backend
    from ..studies.reproduce import reproduce as run_reproduce

    check_backend(backend)
    say_plan(_reproduce_plan(out, quick, workers, study))
    with progress_bars() as bars:
        readme = run_reproduce(out, quick=quick, progress=bars, workers=workers, studies=study,
                               log=echo, backend=backend, address=address)
    console.print(f"done: {readme}")
