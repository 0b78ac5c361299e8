"""Run all seven studies of the RARRL paper (tables and figures) into one folder.

    python analysis/reproduce_all.py [--quick] [--out DIR] [--workers 2] [--only STUDY ...]

Trained policies are cached in ``$RARRL_DES_CACHE`` if set, else in ``DIR/cache`` (reused by a
later run into the same folder). ``--quick`` is a smoke test (same code paths, tiny sizes;
the numbers mean nothing). See ``rarrl_des/studies/reproduce.py`` and docs/results.md; the
same is ``rarrl-des reproduce``.
"""

import argparse
from pathlib import Path

from _cli import guard

from rarrl_des.studies.reproduce import STUDIES, reproduce


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smoke-test sizes (a few minutes)")
    ap.add_argument("--out", type=Path, default=None,
                    help="output folder (default: runs/reproduce-quick or runs/reproduce-full)")
    ap.add_argument("--workers", type=int, default=2, help="processes (trainings, studies) at a time")
    ap.add_argument("--only", nargs="+", choices=STUDIES, default=None, help="run only these studies")
    args = ap.parse_args(argv)
    out = args.out or Path("runs") / ("reproduce-quick" if args.quick else "reproduce-full")
    print(reproduce(out, quick=args.quick, workers=args.workers, studies=args.only))
    return 0


if __name__ == "__main__":
    guard(main)
