"""What the study scripts of this folder share: the common arguments and running a study.

Each ``analysis/<study>.py`` is a command line for ``rarrl_des.studies.<study>``: it parses
its arguments into a ``StudyOpts`` and runs the study. The checkout's own package is put first
on the import path, so that a script of this checkout runs this checkout's code even when
another copy of ``rarrl_des`` is installed.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's rarrl_des

from rarrl_des.errors import UserError  # noqa: E402
from rarrl_des.studies.study import QUICK, StudyOpts, rel  # noqa: E402


def parser(doc: str, default_scenarios: Sequence[Path] | None, default_out: str, *,
           train_seeds: bool = True) -> argparse.ArgumentParser:
    """A parser with the arguments every study script takes (``doc``: the script's docstring;
    ``train_seeds=False``: the script defines its own ``--train-seeds``)."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    if default_scenarios is not None:
        names = ", ".join(str(rel(p)) for p in default_scenarios)
        ap.add_argument("scenarios", nargs="*", type=Path, help=f"scenario file(s) (default: {names})")
    ap.add_argument("--out", type=Path, default=Path(default_out),
                    help=f"output folder (default: {default_out}; replaced if it exists)")
    ap.add_argument("--quick", action="store_true",
                    help=f"smoke-test sizes: {QUICK['seeds']} seeds x {QUICK['episodes']} episodes, "
                         f"{QUICK['train_steps']} training steps (numbers are not meaningful)")
    ap.add_argument("--seeds", type=int, default=None, help="test seeds (default: the scenario's)")
    ap.add_argument("--episodes", type=int, default=None,
                    help="test episodes per seed (default: the scenario's)")
    ap.add_argument("--train-steps", type=int, default=None,
                    help="training steps of every learned policy (default: the scenario's)")
    ap.add_argument("--train-seed", type=int, default=0, help="seed of every training run")
    if train_seeds:
        ap.add_argument("--train-seeds", type=int, default=None, metavar="N",
                        help="train every learned policy with N seeds (--train-seed ..), in "
                             "parallel; its rows then carry the spread over training seeds "
                             "(default: the scenario's, usually 1)")
        ap.set_defaults(common_train_seeds=True)
    ap.add_argument("--workers", type=int, default=1, help="worker processes (results do not depend on it)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="override a scenario key in every scenario (repeatable), as rarrl-des run --set")
    return ap


def opts_from_args(args: argparse.Namespace, **extra: Any) -> StudyOpts:
    return StudyOpts(out=args.out, scenarios=list(getattr(args, "scenarios", None) or []),
                     quick=args.quick, seeds=args.seeds, episodes=args.episodes,
                     train_steps=args.train_steps, train_seed=args.train_seed,
                     train_seeds=args.train_seeds if getattr(args, "common_train_seeds", False) else None,
                     workers=args.workers, overrides=list(args.overrides), extra=extra)


def run_study(run: Callable[[StudyOpts], Path], args: argparse.Namespace, **extra: Any) -> int:
    """Run a study with the parsed arguments and print its ``report.md``."""
    print(run(opts_from_args(args, **extra)))
    return 0


def guard(main: Callable[[], int]) -> None:
    """Exit with ``main()``'s status; a user error is one line and status 2."""
    try:
        status = main()
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    raise SystemExit(status)
