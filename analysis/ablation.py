"""Ablations of the orchestration policy (paper Table "Ablation study").

The study is ``rarrl_des.studies.ablation``; this is its command line:

    python analysis/ablation.py [SCENARIO] [--train-seeds 3] [--out DIR] [--quick]
"""

from _cli import guard, parser, run_study

from rarrl_des.studies import ablation as study


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, study.DEFAULTS, "runs/ablation")
    ap.add_argument("--train-seeds", type=int, default=None,
                    help=f"training seeds per variant (default: {study.TRAIN_SEEDS}; --quick: 1)")
    args = ap.parse_args(argv)
    return run_study(study.run, args, train_seeds=args.train_seeds)


if __name__ == "__main__":
    guard(main)
