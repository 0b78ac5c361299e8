"""Ablations of the orchestration policy (paper Table "Ablation study").

The study is ``rarrl_des.studies.ablation``; this is its command line:

    python analysis/ablation.py [SCENARIO] [--train-seeds 3] [--out DIR] [--quick]
"""

from _cli import guard, parser, run_study

from rarrl_des.studies import ablation as study


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, study.DEFAULTS, "runs/ablation")
    args = ap.parse_args(argv)  # --train-seeds: per variant (default: study.TRAIN_SEEDS; --quick: 1)
    return run_study(study.run, args)


if __name__ == "__main__":
    guard(main)
