"""Where a policy thinks: the share of each task stage's decisions per action, per condition,
over the training seeds of a run (``rarrl_des.studies.think_by_stage``):

    python analysis/think_by_stage.py RUN_DIR --policy ppo [--condition nominal --condition slow_3x]
        [--episodes 50] [--csv out.csv]

Replays the run's test episodes exactly (its checkpoints must still be there) and prints a
Markdown table: condition, stage, action, mean share over training seeds (min-max), decisions
per seed.
"""

import argparse
from pathlib import Path

from _cli import guard

from rarrl_des._io import atomic_write_text
from rarrl_des.studies.think_by_stage import think_by_stage, think_shares


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir", type=Path, help="a run directory (with run.json)")
    ap.add_argument("--policy", required=True, help="the policy's name in the run")
    ap.add_argument("--condition", action="append", help="a condition (repeatable; default all)")
    ap.add_argument("--episodes", type=int, help="the first N episodes of each test seed")
    ap.add_argument("--csv", type=Path, help="also write the shares as CSV here")
    args = ap.parse_args(argv)
    counts = think_by_stage(args.run_dir, args.policy, conditions=args.condition,
                            episodes=args.episodes)
    df = think_shares(counts)
    lines = ["| condition | stage | action | share of the stage's decisions | (min-max over "
             "training seeds) | decisions per seed |", "|---|---|---|---|---|---|"]
    for r in df.itertuples():
        lines.append(f"| {r.condition} | {r.stage} | {r.action} | {r.share:.1%} | "
                     f"{r.share_min:.1%}-{r.share_max:.1%} | {r.decisions_per_seed:.1f} |")
    print("\n".join(lines))
    if args.csv:
        atomic_write_text(args.csv, df.to_csv(index=False))
    return 0


if __name__ == "__main__":
    guard(main)
