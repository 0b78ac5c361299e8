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
from .common import (
    STATE,
    EvalSetOpt,
    SetOpt,
    check_train_seeds,
    command_line,
    console,
    echo,
    out_console,
    progress_bars,
    say_plan,
    yaml_mapping,
)
from .sensitivity import is_study_file, validate_study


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
    eval_set: EvalSetOpt = None,
    checkpoint: Annotated[Optional[list[str]], typer.Option(metavar="[LABEL=]PATH", help="Use this trained policy (a `rarrl-des train` folder or its policy.pt) instead of the cached one: [LABEL=]PATH, LABEL needed when the scenario has several learned policies (repeatable).")] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing run directory.")] = False,
    slo: Annotated[Optional[str], typer.Option(help="e2el:MS: latency_summary.json's goodput counts the calls that succeeded within MS milliseconds.")] = None,
) -> None:
    """Run every policy x condition x seed of a scenario: table, figures, run directory.

    The plan (what will be trained or is cached, how many episodes, roughly how long) is
    printed before anything runs.
    """
    # imported when the command runs (see the module docstring)
    from ..api import load_scenario, run_scenario
    from ..report.console import console_table
    from ..report.requests import parse_slo
    from ..rl.spec import with_train_seeds

    freeze_import_heap()  # a CLI process: keep the import heap out of the cycle collector

    slo_ms = parse_slo(slo)
    scn = load_scenario(scenario, set_ or ())
    if checkpoint:
        from ..scenario import with_overrides  # (lazy: see the module docstring)

        scn = with_overrides(scn, _checkpoint_overrides(scn, checkpoint), "--checkpoint")
    if train_seeds is not None:
        check_train_seeds(train_seeds, sum(p.train_steps for p in scn.policies if p.is_learned))
        scn = with_train_seeds(scn, train_seeds)
    if out is None:
        out = Path("runs") / f"{scn.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    notes = _retrain_notes(scenario, scn, set_ or ())
    t0 = time.perf_counter()
    try:
        with progress_bars() as bars:
            res = run_scenario(scn, out, seeds=seeds, episodes=episodes, workers=workers,
                               progress=bars, overwrite=overwrite, command=command_line(),
                               eval_overrides=eval_set or (), slo_e2el_ms=slo_ms,
                               train_backend=backend, train_address=address,
                               on_plan=lambda pv: say_plan(pv.lines() + notes))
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


def _checkpoint_overrides(scn, given: list[str]) -> list[str]:
    """``--checkpoint [LABEL=]PATH`` as ``policies[i].checkpoint=<absolute policy.pt>``."""
    from ..errors import UserError  # (lazy: see the module docstring)

    learned = {p.label: i for i, p in enumerate(scn.policies) if p.is_learned}
    out, named = [], {}
    for item in given:
        label, sep, path = item.partition("=")
        if not sep:
            label, path = "", item
        if not label:
            if len(learned) != 1:
                raise UserError(f"--checkpoint {item}: say which learned policy (LABEL=PATH); "
                                f"the scenario has {list(learned) or 'none'}")
            label = next(iter(learned))
        if label not in learned:
            raise UserError(f"--checkpoint {item}: {label!r} is not a learned policy of the "
                            f"scenario ({list(learned)})")
        file = Path(path).expanduser().resolve()
        file = file / "policy.pt" if file.is_dir() else file
        if not file.is_file():
            raise UserError(f"--checkpoint {item}: {file} not found")
        if label in named and named[label] != file:  # the last won, silently
            raise UserError(f"--checkpoint {item}: {label!r} was given {named[label]} already; "
                            "name one checkpoint per learned policy")
        named[label] = file
        out.append(f"policies[{learned[label]}].checkpoint={file}")
    return out


def _retrain_notes(path: Path, scn, set_: list[str]) -> list[str]:
    """Which learned policies ``--set`` makes train again (cached for the scenario as it is)."""
    if not set_ or not any(p.is_learned for p in scn.policies):
        return []
    # imported when the command runs (see the module docstring)
    from ..experiment.preview import retrain_notes, trainings
    from ..scenario import load_scenario

    return retrain_notes(trainings(scn), trainings(load_scenario(path)))


def _is_sweep_file(path: Path) -> bool:
    """A YAML mapping with ``base`` and no ``task``: a sweep file (``rarrl-des sweep``)."""
    data = yaml_mapping(path)
    return data is not None and "base" in data and "task" not in data


def _validate_sweep(path: Path, overrides: bool) -> None:
    """Validate a sweep file and every cell; say how big it is."""
    # imported when the command runs (see the module docstring)
    from ..errors import UserError
    from ..sweep.cells import load_sweep
    from .tools import sweep_plan

    if overrides:
        raise UserError(f"{path}: a sweep file: --set and --eval-set apply to scenario files")
    lines = sweep_plan(path)
    base = load_sweep(path).base
    out_console.print(f"{path}: ok (a sweep of {base.task.kind}, policies: "
                      f"{', '.join(p.label for p in base.policies)})", markup=False,
                      highlight=False)
    say_plan(lines + [f"run it with `rarrl-des sweep {path}`"])


def validate(
    scenario: Annotated[Path, typer.Argument(help="Scenario YAML file (or a sweep or study file).")],
    set_: SetOpt = None,
    eval_set: EvalSetOpt = None,
) -> None:
    """Check a scenario file (schema, ranges, referenced files) without running it, and print
    the plan `run` would follow."""
    # imported when the command runs (see the module docstring)
    from ..experiment import make_plan
    from ..experiment.preview import preview
    from ..scenario import load_scenario

    if _is_sweep_file(scenario):
        if is_study_file(scenario):
            return validate_study(scenario, bool(set_ or eval_set))
        return _validate_sweep(scenario, bool(set_ or eval_set))
    scn = load_scenario(scenario, set_ or ())
    if any(p.is_learned and not p.checkpoint for p in scn.policies):
        from ..rl.spec import check_randomize  # (lazy: see the module docstring)

        check_randomize(scn)  # what `run` refuses before training (issue 30 item 8)
    plan = make_plan(scn, eval_overrides=eval_set or ())  # builds every world
    conds = list(plan.conditions)
    out_console.print(f"{scenario}: ok ({scn.task.kind}; policies: "
                      f"{', '.join(p.label for p in scn.policies)}; conditions: {', '.join(conds)})",
                      markup=False, highlight=False)
    say_plan(preview(plan).lines() + _retrain_notes(scenario, scn, set_ or ()))


def report(
    run_dir: Annotated[Path, typer.Argument(help="A run directory written by `rarrl-des run`.")],
    reference: Annotated[Optional[str], typer.Option(help="Policy for the paired t-tests (default: the scenario's).")] = None,
    out: Annotated[Optional[Path], typer.Option(help="Folder of the new report (default: <RUN_DIR>-report-<time>, beside the run).")] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing report folder written by this tool.")] = False,
) -> None:
    """Recompute the summary, the summary figures and report.md from a run's episodes, into a
    new folder beside the run (the run directory is never rewritten). The run's command, seeds
    and trained policies are kept in the new report; bad episodes write nothing."""
    # imported when the command runs (see the module docstring)
    from ..report.console import console_table
    from ..report.recompute import episodes_file, recompute_report
    from ..scenario import load_scenario

    episodes_file(run_dir)  # not a run directory: say so before reading its scenario
    scn = load_scenario(run_dir / "scenario.resolved.yaml")
    ref = reference or scn.reference_policy
    if out is None:
        out = run_dir.parent / f"{run_dir.name}-report-{time.strftime('%Y%m%d-%H%M%S')}"
    summary = recompute_report(run_dir, out, scn.name, scn.description, ref, command_line(),
                               overwrite=overwrite)
    out_console.print(console_table(summary))
    echo(f"new report in {out} (reference: {ref}); {run_dir} is unchanged")
