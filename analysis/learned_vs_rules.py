"""Does learning beat the best simple rule? Every learned row against the tuned stage rule and
the best baseline of its run, over training seeds (``rarrl_des.studies.learned_vs_rules``):

    python analysis/learned_vs_rules.py runs/reproduce-full        # a reproduce folder
    python analysis/learned_vs_rules.py RUN_DIR [RUN_DIR ...] [--csv out.csv] [--greedy]

Prints a Markdown table: TSR and return (the primary endpoint) with their crossed 95%
intervals over training seeds and the shared test episodes, the paired differences from the
stage rule and from the best baseline with their intervals, the probability of improvement,
and the crossed paired tests, Holm-adjusted per family (TSR / return x rule / best baseline,
pooled rows and best-on-validation rows apart). Each learned row of several training seeds
also gets the row of its seed best on validation (docs/metrics.md, "Training seeds").
"""

import argparse
from pathlib import Path

from _cli import guard

from rarrl_des._io import atomic_write_text
from rarrl_des.errors import UserError
from rarrl_des.studies.learned_vs_rules import compare, markdown, reproduction_runs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("paths", type=Path, nargs="+",
                    help="run directories (with episodes.parquet), or one reproduce folder")
    ap.add_argument("--greedy", action="store_true", help="leave out the sampled evaluations")
    ap.add_argument("--csv", type=Path, help="also write the table as CSV here")
    args = ap.parse_args(argv)
    runs = []
    for p in args.paths:
        if (p / "episodes.parquet").is_file():
            runs.append((p.parent.parent.name if p.parent.name == "runs" else "", p))
        else:
            runs += reproduction_runs(p)
    if not runs:
        raise UserError(f"{args.paths[0]}: no run directories (episodes.parquet) here")
    df = compare(runs, greedy=args.greedy)
    print(markdown(df), end="")
    if args.csv:
        atomic_write_text(args.csv, df.to_csv(index=False))
    return 0


if __name__ == "__main__":
    guard(main)
