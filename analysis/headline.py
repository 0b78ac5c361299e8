"""The headline questions about learning when to think, from multi-seed run directories.

Reads ``episodes.parquet`` of the runs named below (each made by ``rarrl-des run ...
--train-seeds 5``; docs/results-learning.md, "Headline questions", gives every command),
answers each question per training seed with a t-test over the seeds, adjusts the family with
Holm, and prints a Markdown table (also written to ``--md`` and as CSV to ``--csv``):

    python analysis/headline.py --delivery runs/h/delivery --shock runs/h/shock ...

Any run left out drops its questions. The table is ``rarrl_des.studies.headline.family``.
"""

import argparse
import json
from pathlib import Path

import pandas as pd
from _cli import guard

from rarrl_des._io import atomic_write_text
from rarrl_des.errors import UserError
from rarrl_des.studies import headline

HELP = {
    "delivery": "runtime_delivery: the baselines and RARRL trained at nominal latency",
    "delivery_sampled": "the same checkpoints evaluated sampled (policy ppo_sampled)",
    "delivery_rand": "RARRL trained under training.randomize (policy ppo_rand)",
    "delivery_retuned": "the stage rule tuned at 3x inflation (condition slow_3x)",
    "shock": "budget_shock with conditions no_shock, shock and sham_shock",
    "inspection": "runtime_inspection: the baselines, ppo and ppo_sampled",
    "inspection_retuned": "the inspection stage rule tuned at 3x (condition slow_3x)",
}


def _markdown(df: pd.DataFrame) -> str:
    lines = ["| # | question | mean difference | per training seed | test | p | p (Holm) |",
             "|---|---|---|---|---|---|---|"]
    for i, r in df.iterrows():
        p = "—" if pd.isna(r.p) else f"{r.p:.2g}"
        ph = "—" if pd.isna(r.p_holm) else f"{r.p_holm:.2g}"
        test = r.get("test") if isinstance(r.get("test"), str) else "t over training seeds"
        lines.append(f"| Q{i + 1} | {r.question} | {r.mean_diff:+.3f} | {r.per_seed} | {test} "
                     f"| {p} | {ph} |")
    return "\n".join(lines)


def _curve(runs: list[Path], prefix: Path) -> None:
    from rarrl_des.report import plot_lines
    from rarrl_des.scenario import load_scenario

    frames = []
    for d in runs:
        scn = load_scenario(d / "scenario.resolved.yaml")
        base = scn.llm.latency.inflation
        x = {c.name: float(c.set.get("llm.latency.inflation", base)) for c in scn.conditions}
        ep = pd.read_parquet(d / "episodes.parquet")
        frames.append(ep.assign(inflation=ep["condition"].map(x)))
    ep = pd.concat(frames, ignore_index=True).drop_duplicates(
        ["policy", "condition", "train_seed", "seed", "episode", "robot"])
    df = headline.inflation_curve(ep)
    for m, label, scale in (("tsr", "TSR (%)", 100), ("ri", "THINKs per episode", 1),
                            ("deadline", "deadline misses (%)", 100)):
        plot_lines(df, "inflation", m, "policy", f"{prefix}_{m}.png",
                   "LLM latency inflation (x nominal)", label, yerr=f"{m}_se", yscale=scale,
                   title=f"{label} as the provider gets slower (baselines tuned at 1x; "
                         "error bars: SE over episodes)")


def _frontier(runs: list[Path], prefix: Path) -> str:
    from rarrl_des.report import plot_tsr_vs_tokens

    rows = []
    for d in runs:
        s = pd.read_csv(d / "summary.csv")
        rows.append(s[s["condition"] == s["condition"].iloc[0]])
    df = pd.concat(rows, ignore_index=True).drop_duplicates("policy")
    plot_tsr_vs_tokens(df, f"{prefix}_frontier.png",
                       title="C_max (cppo_x*) against the token price (ppo_lam*)")
    lines = ["| policy | TSR (%) [95% CI] | tokens | RI | training seeds |", "|---|---|---|---|---|"]
    for _, r in df.iterrows():
        ci = (f" [{100 * r.tsr_ci_low:.1f}, {100 * r.tsr_ci_high:.1f}]"
              if "tsr_ci_low" in r and pd.notna(r.tsr_ci_low) else "")
        n = int(r.n_train_seeds) if "n_train_seeds" in r and pd.notna(r.n_train_seeds) else "—"
        lines.append(f"| {r.policy} | {100 * r.tsr:.1f}{ci} | {r.tokens:,.0f} | {r.ri:.2f} | {n} |")
    return "\n".join(lines)


def _selection_figures(logs: dict[int, pd.DataFrame], prefix: Path) -> None:
    """Validation return and tokens against steps, one line per training seed, and the first
    seed's learning curve with its selected point."""
    from rarrl_des.report import plot_learning_curve, plot_lines

    val = pd.concat([g.dropna(subset=["val_return"]).assign(seed=f"training seed {ts}")
                     for ts, g in sorted(logs.items())], ignore_index=True)
    for m, label in (("val_return", "validation return"), ("val_tokens", "validation tokens")):
        plot_lines(val, "global_step", m, "seed", f"{prefix}_{m}.png", "environment steps",
                   label, title=f"{label} (32 validation episodes, every 5 updates)")
    ts = min(logs)
    plot_learning_curve(logs[ts], f"{prefix}_curve_seed{ts}.png",
                        title=f"RARRL on runtime_delivery, training seed {ts}")


def _selection(run: Path, best: str, last: str, baseline: str,
               figure: Path | None = None) -> str:
    """The best-validation experiment of one run: where each training's best validation return
    was, and the paired comparisons (docs/results-learning.md, "Best-validation weights");
    with ``figure``, its figures (``_selection_figures``)."""
    learned = json.loads((run / "run.json").read_text())["learned"]
    logs = {r["train_seed"]: pd.read_csv(Path(r["checkpoint"]).parent / "train_log.csv")
            for r in learned if r["policy"] == best}
    if figure is not None:
        _selection_figures(logs, figure)
    pts = headline.selected_points(logs)
    lines = ["| training seed | best at step | val return best / last | val TSR best / last | "
             "val tokens best / last | training TSR, tokens at the end |", "|---|---|---|---|---|---|"]
    for r in pts.itertuples(index=False):
        lines.append(f"| {r.train_seed} | {r.best_step:,} of {r.last_step:,} | "
                     f"{r.best_return:+.4f} / {r.last_return:+.4f} | {100 * r.best_tsr:.1f}% / "
                     f"{100 * r.last_tsr:.1f}% | {r.best_tokens:,.0f} / {r.last_tokens:,.0f} | "
                     f"{100 * r.last_train_tsr:.1f}%, {r.last_train_tokens:,.0f} |")
    df = headline.selection_family(pd.read_parquet(run / "episodes.parquet"), best, last, baseline)
    return "\n".join(lines) + "\n\n" + _markdown(df)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for name in headline.RUNS:
        ap.add_argument(f"--{name.replace('_', '-')}", type=Path, help=HELP[name])
    ap.add_argument("--curve", type=Path, nargs="+", metavar="RUN",
                    help="runs whose conditions set llm.latency.inflation: draw TSR, THINKs "
                         "and deadline misses against the inflation (with --figure)")
    ap.add_argument("--figure", type=Path, help="the inflation figure's path prefix "
                    "(writes PREFIX_tsr.png, PREFIX_ri.png, PREFIX_deadline.png)")
    ap.add_argument("--frontier", type=Path, nargs="+", metavar="RUN",
                    help="runs whose summaries give one frontier point per policy (their "
                         "first condition): print them and draw TSR against tokens "
                         "(to --figure PREFIX_frontier.png)")
    ap.add_argument("--selection", type=Path, metavar="RUN",
                    help="a run with the same trainings played with select: best_validation "
                         "and last (--selection-policies): where each training's best "
                         "validation return was, and the paired differences (with --figure: "
                         "PREFIX_val_return.png, PREFIX_val_tokens.png, PREFIX_curve_seed0.png)")
    ap.add_argument("--selection-policies", nargs=3, default=["rarrl_best", "rarrl_last",
                    "stage_rule"], metavar=("BEST", "LAST", "BASELINE"),
                    help="the --selection run's policies (default: rarrl_best rarrl_last "
                         "stage_rule)")
    ap.add_argument("--md", type=Path, help="also write the Markdown table here")
    ap.add_argument("--csv", type=Path, help="write the table as CSV here")
    args = ap.parse_args(argv)
    frames = {}
    for name in headline.RUNS:
        d = getattr(args, name)
        if d is None:
            continue
        f = d / "episodes.parquet"
        if not f.is_file():
            raise UserError(f"{f}: no such file (--{name.replace('_', '-')} names a run directory)")
        frames[name] = pd.read_parquet(f)
    if (args.curve or args.frontier) and args.figure is None:
        raise UserError("--curve and --frontier need --figure PREFIX")
    if args.curve:
        _curve(args.curve, args.figure)
    if args.frontier:
        print(_frontier(args.frontier, args.figure))
    if args.selection:
        text = _selection(args.selection, *args.selection_policies, figure=args.figure)
        print(text)
        if args.md:
            atomic_write_text(args.md, text + "\n")
    if (args.curve or args.frontier or args.selection) and not frames:
        return 0
    if not frames:
        raise UserError("name at least one run directory (--delivery, --shock, ...)")
    try:
        df = headline.family(headline.merged_episodes(frames))
    except (KeyError, ValueError) as e:
        raise UserError(str(e).strip("'\"")) from None
    text = _markdown(df)
    print(text)
    if args.md:
        atomic_write_text(args.md, text + "\n")
    if args.csv:
        atomic_write_text(args.csv, df.to_csv(index=False))
    return 0


if __name__ == "__main__":
    guard(main)
