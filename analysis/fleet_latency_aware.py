"""Latency-aware orchestration under endpoint contention (DESIGN.md 3.8 extension).

The study is ``rarrl_des.studies.fleet_latency_aware`` (docs/fleets.md); this is its command
line:

    python analysis/fleet_latency_aware.py [SCENARIO] [--quick] [--settings 8:2 16:1] \
        [--train-seeds 0 1] [--train-steps N] [--inflation 2] [--mix 1 2]
"""

from _cli import guard, parser, run_study

from rarrl_des.studies import fleet_latency_aware as study


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, [study.DEFAULT], "runs/fleet_latency_aware", train_seeds=False)
    ap.add_argument("--settings", nargs="+", default=None, metavar="ROBOTS:SLOTS",
                    help=f"contention settings (default: {' '.join(study.SETTINGS)}; "
                         f"quick: {' '.join(study.SETTINGS_QUICK)})")
    ap.add_argument("--train-seeds", type=int, nargs="+", default=None,
                    help="train seeds of both RARRL variants (default: 0 1; quick: 0)")
    ap.add_argument("--inflation", type=float, default=None,
                    help=f"latency inflation of the shifted test condition (default {study.INFLATION:g}; 1: none)")
    ap.add_argument("--mix", type=float, nargs="*", default=None,
                    help="latency inflations of the mixture training (default: 1 and --inflation; "
                         "give no value to skip it)")
    args = ap.parse_args(argv)
    return run_study(study.run, args, settings=args.settings, train_seeds=args.train_seeds,
                     inflation=args.inflation, mix=args.mix)


if __name__ == "__main__":
    guard(main)
