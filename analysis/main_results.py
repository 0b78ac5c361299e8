"""Main results on the abstract tasks (paper Table "Main results").

The study is ``rarrl_des.studies.main_results``; this is its command line:

    python analysis/main_results.py [SCENARIO ...] [--out DIR] [--quick]
"""

from _cli import guard, parser, run_study

from rarrl_des.studies import main_results as study


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, study.DEFAULTS, "runs/main_results")
    return run_study(study.run, ap.parse_args(argv))


if __name__ == "__main__":
    guard(main)
