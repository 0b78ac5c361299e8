"""Performance ceiling (paper Figure "Performance ceiling analysis").

The study is ``rarrl_des.studies.ceiling``; this is its command line:

    python analysis/ceiling.py [SCENARIO] [--exec-scale 1.5 1 0.5] [--eta 0.3 0.6 0.9]
"""

from _cli import guard, parser, run_study

from rarrl_des.studies import ceiling as study


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, study.DEFAULTS, "runs/ceiling")
    ap.add_argument("--exec-scale", type=float, nargs="+", default=None,
                    help=f"failure-probability multipliers f (default: {' '.join(map(str, study.EXEC))})")
    ap.add_argument("--eta", type=float, nargs="+", default=None,
                    help=f"reasoning strengths (default: {' '.join(map(str, study.ETA))})")
    args = ap.parse_args(argv)
    return run_study(study.run, args, exec_scale=args.exec_scale, eta=args.eta)


if __name__ == "__main__":
    guard(main)
