"""Calibration and transfer (paper appendix "Calibration and Distribution Shift Analysis").

The study is ``rarrl_des.studies.calibration_transfer``; this is its command line:

    python analysis/calibration_transfer.py [--abstract A.yaml] [--runtime R.yaml]
"""

from pathlib import Path

from _cli import guard, parser, run_study

from rarrl_des.studies import calibration_transfer as study
from rarrl_des.studies.study import rel


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, None, "runs/calibration_transfer")
    ap.add_argument("--abstract", type=Path, default=None, help=f"world A (default: {rel(study.ABSTRACT)})")
    ap.add_argument("--runtime", type=Path, default=None, help=f"world R (default: {rel(study.RUNTIME)})")
    ap.add_argument("--latency-mean", type=float, default=None,
                    help=f"measured mean latency, s (default {study.LATENCY_MEAN})")
    ap.add_argument("--latency-std", type=float, default=None,
                    help=f"measured latency std, s (default {study.LATENCY_STD})")
    ap.add_argument("--tokens-per-call", type=float, default=None,
                    help=f"measured tokens per 512-token call (default {study.TOKENS_PER_CALL:g})")
    args = ap.parse_args(argv)
    return run_study(study.run, args, abstract=args.abstract, runtime=args.runtime,
                     latency_mean=args.latency_mean, latency_std=args.latency_std,
                     tokens_per_call=args.tokens_per_call)


if __name__ == "__main__":
    guard(main)
