"""The ``rarrl-des`` command line: run, validate, trace, calibrate, train, sweep, sensitivity,
reproduce, report.

Mistakes in the input end with one line naming the file and field, and exit code 2
(``--debug`` shows the traceback). Ctrl-C stops promptly and says what was kept. The commands
live in small modules (``run``, ``train``, ``trace``, ``tools``, ``sensitivity``); this one holds the app and
``main``.
"""

from __future__ import annotations

import contextlib
import signal
import sys
from typing import Annotated, Any

import typer
from rich.text import Text

from ..errors import EpisodeError, UserError
from .common import STATE, console
from .run import report, run, validate
from .sensitivity import sensitivity
from .tools import calibrate, reproduce, sweep
from .trace import trace
from .train import train

__all__ = ["app", "main"]

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="When should an LLM-driven robot think? Discrete-event studies of the RARRL paper.",
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # click's plain help: `--seeds INTEGER RANGE`, no `<bool>` noise
)
for _command in (run, validate, trace, calibrate, train, sweep, sensitivity, reproduce, report):
    app.command()(_command)


@app.callback()
def _main(
    debug: Annotated[bool, typer.Option("--debug", help="Show full tracebacks on errors.")] = False,
) -> None:
    STATE["debug"] = debug


def _usage_error_types() -> tuple[tuple[type, ...], tuple[type, ...]]:
    """The exception classes of a command-line usage error and of an abort.

    Typer 0.29+ carries its own copy of click (``typer.exceptions.TyperException`` is the base
    of its usage errors); older typer releases use click itself, which is then installed. Only
    what is importable is used: click is not a dependency of this project.
    """
    usage: list[type] = []
    abort: list[type] = [typer.Abort]
    with contextlib.suppress(ImportError):
        from typer.exceptions import TyperException  # (not in every typer release)

        usage.append(TyperException)
    with contextlib.suppress(ImportError):
        import click  # (not a dependency: see the docstring)

        usage.append(click.exceptions.ClickException)
        abort.append(click.exceptions.Abort)
    return tuple(usage), tuple(abort)


def _error_line(msg: str, hint: str = "") -> None:
    # Plain text: a message is never read as rich markup (e.g. 'conditions[slow]').
    console.print(Text.assemble(("error:", "red"), " ", msg, hint), soft_wrap=True)


def _usage_line(e: Exception) -> str:
    """A usage error in one line: the command, click's message and where the help is."""
    ctx = getattr(e, "ctx", None)
    path = ctx.command_path if ctx is not None else "rarrl-des"
    return f"{path}: {e.format_message()} (see {path} --help)"  # type: ignore[attr-defined]


def _interrupted(code: int | None = None) -> None:
    """Say what an interrupt kept and exit with ``code`` (default: 130, or 128 + the signal
    that stopped the command: 143 for SIGTERM)."""
    console.print(STATE.get("interrupted") or
                  "interrupted: finished results already written are kept; "
                  "nothing half-written was left", highlight=False, soft_wrap=True, markup=False)
    if code is None:
        code = 128 + STATE["signal"] if "signal" in STATE else 130
    sys.exit(code)


def _on_sigterm(signum: int, frame: Any) -> None:
    STATE["signal"] = signum
    raise KeyboardInterrupt


def main() -> None:
    """Console entry point: one-line errors with exit code 2, tracebacks only with --debug.

    Ctrl-C (and SIGTERM) stop the command and print what was kept; exit code 130 (143).
    """
    STATE.clear()
    STATE["debug"] = False
    debug = "--debug" in sys.argv
    with contextlib.suppress(ValueError):  # not in the main thread
        signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        rc = app(standalone_mode=False)
    except UserError as e:
        if debug:
            raise
        _error_line(str(e))
        sys.exit(e.exit_code)
    except EpisodeError as e:
        if debug:
            raise
        _error_line(str(e), " (an internal error: rerun with --debug for the traceback)")
        sys.exit(e.exit_code)
    except (typer.Exit, SystemExit) as e:
        code = getattr(e, "exit_code", None)
        sys.exit((getattr(e, "code", 0) if code is None else code) or 0)
    except KeyboardInterrupt:
        _interrupted()
    except Exception as e:  # usage errors (bad option, missing argument, value out of range)
        usage, abort = _usage_error_types()
        if isinstance(e, usage) and hasattr(e, "format_message"):
            if debug:
                raise
            if type(e).__name__ == "NoArgsIsHelpError":  # `rarrl-des` alone: the help
                e.show()  # type: ignore[attr-defined]
            else:
                _error_line(_usage_line(e))
            sys.exit(2)
        if isinstance(e, abort):
            _interrupted(130)
        raise
    # Without standalone mode typer turns Ctrl-C into exit code 130 and returns the code of
    # a ``typer.Exit`` instead of exiting with it.
    if isinstance(rc, int) and not isinstance(rc, bool) and rc:
        if rc == 130:
            _interrupted()
        sys.exit(rc)
