"""What the commands share: the consoles, the progress bars, the ``--set`` option, the state
``main`` reads when a command stops (debug, what an interrupt kept, the signal)."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from typing import Annotated, Any, Optional

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from .._progress import periodic_progress
from ..errors import UserError

console = Console(stderr=True)
# Tables are wide: when printing to a file or pipe, do not squeeze them into 80 columns.
out_console = Console() if sys.stdout.isatty() else Console(width=200)

#: ``debug``; ``interrupted``: what a command says it kept when Ctrl-C stopped it; ``signal``.
STATE: dict[str, Any] = {"debug": False}

SetOpt = Annotated[Optional[list[str]], typer.Option(
    "--set", metavar="KEY=VALUE", help="Override a scenario key, e.g. --set llm.latency.inflation=1.5 (repeatable). "
    "This changes the training world too: learned policies are trained again for it.")]
EvalSetOpt = Annotated[Optional[list[str]], typer.Option(
    "--eval-set", metavar="KEY=VALUE", help="Override a scenario key in the evaluation worlds only (repeatable): "
    "learned policies and tuned baselines are the ones of the unchanged scenario.")]


def command_line() -> str:
    """The command as the user typed it (recorded in ``report.md``)."""
    return "rarrl-des " + " ".join(sys.argv[1:])


def check_train_seeds(n: int, steps: int) -> None:
    """Refuse ``--train-seeds n`` above ``MAX_TRAIN_SEEDS`` at once, with its size (``steps``:
    the training steps of one seed, every learned policy together), before any planning."""
    # imported when checked: the scenario package is heavy for ``--help``
    from ..experiment.preview import format_duration
    from ..rl.spec import TRAIN_STEPS_PER_CPU_S
    from ..scenario.fields import MAX_TRAIN_SEEDS

    if n > MAX_TRAIN_SEEDS and steps > 0:  # (no learned policy: nothing is trained)
        raise UserError(f"--train-seeds {n:,}: {n:,} trainings of {steps:,} steps (~"
                        f"{format_duration(n * steps / TRAIN_STEPS_PER_CPU_S)} of CPU); at most "
                        f"{MAX_TRAIN_SEEDS:,} training seeds per learned policy")


def yaml_mapping(path: Any) -> dict | None:
    """The top-level mapping of a YAML file, to tell a scenario from a sweep or study file;
    None when it is not a regular file (a FIFO would block), unreadable or not a mapping: the
    loader that runs then says why."""
    from ..scenario.strict_yaml import load_yaml  # (only where a file is sniffed)

    try:
        if not path.is_file():
            return None
        data = load_yaml(path.read_text()).data
    except Exception:  # noqa: BLE001 - not readable here: the loader that runs says why
        return None
    return data if isinstance(data, dict) else None


def say_plan(lines: list[str]) -> None:
    """The plan of a run, before it starts: one plain line each, on stderr."""
    for line in lines:
        echo(f"plan: {line}")


def echo(message: str) -> None:
    """A line on stderr, as plain text (never read as rich markup)."""
    console.print(message, markup=False, highlight=False, soft_wrap=True)


@contextlib.contextmanager
def progress_bars() -> Iterator:
    """A rich progress display; yields ``factory(description, total) -> advance(n, info=None)``.

    ``info`` (a training diagnostics dict) shows SPS, return, TSR and tokens beside the bar.
    When stderr is not a terminal (a log file, a pipe, CI) a bar shows nothing until the end:
    plain lines every 10 s instead (``_progress.periodic_progress``).
    """
    if not console.is_terminal:
        yield periodic_progress(echo)
        return
    prog = Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
        TimeElapsedColumn(), TimeRemainingColumn(), TextColumn("{task.fields[info]}"),
        console=console, transient=False,
    )

    def factory(description: str, total: int):
        task = prog.add_task(description, total=total, info="")

        def advance(n: int, info: dict | None = None) -> None:
            fields = {}
            if info:
                fields["info"] = (f"SPS {info.get('sps', 0):.0f}  return {info.get('return_mean', 0):+.2f}"
                                  f"  TSR {100 * info.get('tsr', 0):.0f}%  tokens {info.get('tokens_mean', 0):.0f}")
            prog.update(task, advance=n, **fields)

        return advance

    with prog:
        yield factory
