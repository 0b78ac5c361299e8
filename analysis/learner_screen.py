"""Learner settings screened on validation episodes only (``rarrl_des.studies.learner_screen``;
docs/results-learning.md, "The learner, diagnosed"):

    python analysis/learner_screen.py SCENARIO --out DIR --entry "{kind: ppo, train_steps: auto}" \\
        [--entry ...] [--seeds 0 1 2] [--episodes 200]

Plays No Reasoning, Full Reasoning and the tuned stage rule, then trains each entry for each
seed and plays its last and best-validation weights, all on the same validation episodes (the
test split is never read); one JSON line per row, also in DIR/screen.jsonl.
"""

import argparse
from pathlib import Path

from _cli import guard

from rarrl_des.studies.learner_screen import screen


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", type=Path)
    ap.add_argument("--entry", action="append", default=[], help="a learned entry, YAML flow style")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0], help="training seeds")
    ap.add_argument("--episodes", type=int, default=200, help="per validation seed (2 seeds)")
    ap.add_argument("--out", type=Path, required=True, help="training folders and screen.jsonl")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    screen(args.scenario, args.entry, args.seeds, args.episodes, args.out)
    return 0


if __name__ == "__main__":
    guard(main)
