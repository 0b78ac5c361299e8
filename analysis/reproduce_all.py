"""Run all seven studies of the RARRL paper (tables and figures) into one folder.

    python analysis/reproduce_all.py [--quick] [--out DIR] [--workers 2] [--only STUDY ...]

Trained policies are cached in ``$RARRL_DES_CACHE`` if set, else in ``DIR/cache`` (reused by a
later run into the same folder). ``--quick`` is a smoke test (same code paths, tiny sizes;
the numbers mean nothing). See ``rarrl_des/reproduce.py`` and docs/results.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rarrl_des.errors import UserError  # noqa: E402
from rarrl_des.reproduce import STUDIES, reproduce  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smoke-test sizes (a few minutes)")
    ap.add_argument("--out", type=Path, default=None,
                    help="output folder (default: runs/reproduce-quick or runs/reproduce-full)")
    ap.add_argument("--workers", type=int, default=2, help="processes (trainings, studies) at a time")
    ap.add_argument("--only", nargs="+", choices=STUDIES, default=None, help="run only these studies")
    args = ap.parse_args(argv)
    out = args.out or Path("runs") / ("reproduce-quick" if args.quick else "reproduce-full")
    try:
        readme = reproduce(out, quick=args.quick, workers=args.workers, studies=args.only)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(readme)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
