"""What-if: how much LLM latency can a fleet tolerate? TSR and episode time over the mean LLM
latency x endpoint concurrency x fleet size, per policy (docs/whatif.md).

The study is ``rarrl_des.studies.whatif_latency``; this is its command line:

    python analysis/whatif_latency.py [SCENARIO] [--quick] [--means 0.4 0.82 2] \
        [--concurrency 1 2] [--robots 4 8 16] [--backend process --workers 2] [--no-ppo]
"""

from _cli import guard, parser, run_study

from rarrl_des.studies import whatif_latency as study


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, [study.DEFAULT], "runs/whatif_latency")
    ap.add_argument("--means", type=float, nargs="+", default=None,
                    help=f"mean LLM latencies in s (default: {' '.join(f'{m:g}' for m in study.MEANS)}; "
                         f"quick: {' '.join(f'{m:g}' for m in study.MEANS_QUICK)})")
    ap.add_argument("--concurrency", type=int, nargs="+", default=None,
                    help=f"endpoint slots (default: {' '.join(map(str, study.CONCURRENCY))})")
    ap.add_argument("--robots", type=int, nargs="+", default=None,
                    help=f"fleet sizes (default: {' '.join(map(str, study.ROBOTS))})")
    ap.add_argument("--backend", choices=["serial", "process", "ray"], default=None,
                    help="sweep backend (default: process with --workers > 1, else serial)")
    ap.add_argument("--no-ppo", action="store_true", help="baselines only (no RARRL training)")
    args = ap.parse_args(argv)
    return run_study(study.run, args, means=args.means, concurrency=args.concurrency,
                     robots=args.robots, backend=args.backend, no_ppo=args.no_ppo)


if __name__ == "__main__":
    guard(main)
