"""What-if: the same robot task on each measured LLM provider (scenarios/providers/): TSR,
time, LLM time and tokens per provider and policy; RARRL trained at the nominal latency and
trained on the provider (docs/whatif.md).

The study is ``rarrl_des.studies.whatif_providers``; this is its command line:

    python analysis/whatif_providers.py [SCENARIO] [--quick] [--no-ppo] [--providers A B ...]
"""

from _cli import guard, parser, run_study

from rarrl_des.studies import whatif_providers as study


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, [study.DEFAULT], "runs/whatif_providers")
    ap.add_argument("--no-ppo", action="store_true", help="baselines only (no RARRL training)")
    ap.add_argument("--providers", nargs="+", default=None,
                    help="provider blocks by name (default: all 15; quick: "
                         f"{' '.join(study.QUICK_PROVIDERS)})")
    args = ap.parse_args(argv)
    return run_study(study.run, args, no_ppo=args.no_ppo, providers=args.providers)


if __name__ == "__main__":
    guard(main)
