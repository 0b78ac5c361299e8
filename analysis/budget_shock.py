"""Robustness to a budget shock (paper Table "Robustness to budget shock").

The study is ``rarrl_des.studies.budget_shock``; this is its command line:

    python analysis/budget_shock.py [SCENARIO] [--out DIR] [--quick]
"""

from _cli import guard, parser, run_study

from rarrl_des.studies import budget_shock as study


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, study.DEFAULTS, "runs/budget_shock_study")
    return run_study(study.run, ap.parse_args(argv))


if __name__ == "__main__":
    guard(main)
