"""Robustness to latency uncertainty (paper Figure "Robustness to latency uncertainty") and to
latency inflation (paper appendix, "Shift Robustness").

The study is ``rarrl_des.studies.latency_robustness``; this is its command line:

    python analysis/latency_robustness.py [--variance SCENARIO] [--inflation SCENARIO] [--cv 1 2 3]
"""

from pathlib import Path

from _cli import guard, parser, run_study

from rarrl_des.studies import latency_robustness as study
from rarrl_des.studies.study import rel


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, None, "runs/latency_robustness")
    ap.add_argument("--variance", type=Path, nargs="+", default=None,
                    help="scenario(s) of the variance sweep (default: "
                         + " ".join(str(rel(v)) for v in study.VARIANCE) + ")")
    ap.add_argument("--inflation", type=Path, default=None,
                    help=f"scenario of the inflation comparison (default: {rel(study.INFLATION)})")
    ap.add_argument("--cv", type=float, nargs="+", default=None,
                    help=f"CV multipliers (default: {' '.join(f'{s:g}' for s in study.CV)})")
    args = ap.parse_args(argv)
    return run_study(study.run, args, variance=args.variance, inflation=args.inflation, cv=args.cv)


if __name__ == "__main__":
    guard(main)
