"""Learned orchestration vs the baselines, over several training seeds, on held-out test seeds.

The table is ``rarrl_des.studies.learning_results``; this is its command line. Writes
``<scenario>_learning_results.csv`` into ``--out`` and the Markdown table to stdout (and
``--md``):

    python analysis/learning_results.py scenarios/runtime_delivery.yaml --train-seeds 5
"""

import argparse
from pathlib import Path

from _cli import guard

from rarrl_des.studies import learning_results as study


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--train-seeds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=60_000)
    ap.add_argument("--episodes", type=int, default=None, help="test episodes per seed")
    ap.add_argument("--out", type=Path, default=Path("runs/learning"))
    ap.add_argument("--md", type=Path, default=None, help="also write the Markdown table here")
    args = ap.parse_args(argv)
    print(study.run(Path(args.scenario), train_seeds=args.train_seeds, steps=args.steps,
                    episodes=args.episodes, out=args.out, md=args.md))
    return 0


if __name__ == "__main__":
    guard(main)
