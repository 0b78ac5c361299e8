"""Validation tables for the LLM endpoint, its latency and token models, as Markdown.

    python analysis/validate_endpoint.py                      # every section, to stdout
    python analysis/validate_endpoint.py --section queueing   # one section
    python analysis/validate_endpoint.py --out docs/validation.md

The tables are ``rarrl_des.studies.validate_endpoint``'s (sections: latency calibration, token
calibration, endpoint vs M/M/1, M/M/c and M/G/1, faults); fixed seeds, so a rerun prints the
same tables.
"""

import argparse
from pathlib import Path

from _cli import guard

from rarrl_des._io import atomic_write_text
from rarrl_des.studies import validate_endpoint as study


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--section", choices=[*study.SECTIONS, "all"], default="all")
    ap.add_argument("--out", type=Path, help="write the Markdown here instead of stdout")
    ap.add_argument("--reps", type=int, default=8, help="queueing replications per row")
    ap.add_argument("--customers", type=int, default=200_000, help="per queueing replication")
    args = ap.parse_args(argv)
    text = study.render(args.section, args.reps, args.customers)
    if args.out:
        atomic_write_text(args.out, text)
    else:
        print(text)
    return 0


if __name__ == "__main__":
    guard(main)
