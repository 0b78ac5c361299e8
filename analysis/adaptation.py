"""Does the learned policy adapt when to think? The adaptation experiment (issue 25).

The study is ``rarrl_des.studies.adaptation``; this is its command line:

    python analysis/adaptation.py [SCENARIO ...] [--train-seeds 5] [--factors 1 1.5 2 3] [--quick]
"""

from _cli import guard, parser, run_study

from rarrl_des.studies import adaptation as study


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, study.SCENARIOS, "runs/adaptation")
    ap.add_argument("--factors", type=float, nargs="+", default=None,
                    help="test inflations (default: "
                         + " ".join(f"{f:g}" for f in study.FACTORS) + "; --quick: 1 3)")
    ap.set_defaults(train_seeds=None)
    args = ap.parse_args(argv)
    if args.train_seeds is None and not args.quick:
        args.train_seeds = study.TRAIN_SEEDS
    return run_study(study.run, args, factors=args.factors)


if __name__ == "__main__":
    guard(main)
