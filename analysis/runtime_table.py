"""Runtime evaluation with calibrated latency (paper Table "ALFRED runtime").

The study is ``rarrl_des.studies.runtime_table``; this is its command line:

    python analysis/runtime_table.py [SCENARIO ...] [--out DIR] [--quick]
"""

from _cli import guard, parser, run_study

from rarrl_des.studies import runtime_table as study


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, study.DEFAULTS, "runs/runtime_table")
    return run_study(study.run, ap.parse_args(argv))


if __name__ == "__main__":
    guard(main)
