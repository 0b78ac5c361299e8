"""Learned orchestration vs the baselines, over several training seeds, on held-out test seeds.

For each training seed, RARRL (PPO) is trained on the scenario's nominal world (train seeds),
then every policy is evaluated on the same test episodes (common random numbers). Writes
``learning_results.csv`` (one row per training seed x policy x condition) and a Markdown
table to stdout or ``--md``.

    python analysis/learning_results.py scenarios/runtime_delivery.yaml --train-seeds 5
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from rarrl_des.experiment import run_scenario
from rarrl_des.scenario import load_scenario


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--train-seeds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=60_000)
    ap.add_argument("--episodes", type=int, default=None, help="test episodes per seed")
    ap.add_argument("--out", type=Path, default=Path("runs/learning"))
    ap.add_argument("--md", type=Path, default=None, help="also write the Markdown table here")
    args = ap.parse_args(argv)

    frames = []
    for ts in range(args.train_seeds):
        scn = load_scenario(args.scenario, [
            f"policies[{i}].train_seed={ts}" for i, p in
            enumerate(load_scenario(args.scenario).policies) if p.is_learned
        ] + [f"policies[{i}].train_steps={args.steps}" for i, p in
             enumerate(load_scenario(args.scenario).policies) if p.is_learned])
        res = run_scenario(scn, episodes=args.episodes)
        s = res.summary.copy()
        s["train_seed"] = ts
        frames.append(s)
        print(f"training seed {ts} done", file=sys.stderr, flush=True)
    df = pd.concat(frames, ignore_index=True)
    args.out.mkdir(parents=True, exist_ok=True)
    name = Path(args.scenario).stem
    df.to_csv(args.out / f"{name}_learning_results.csv", index=False)

    rows = []
    for (cond, pol), g in df.groupby(["condition", "policy"], sort=False):
        row = {"condition": cond, "policy": pol}
        for m in ("tsr", "tokens", "llm_time_s", "time_s", "ri"):
            row[m] = g[m].mean()
            row[f"{m}_sd"] = g[m].std(ddof=1) if len(g) > 1 else np.nan
        if "rate_before_shock" in g:
            row["rate_before_shock"] = g["rate_before_shock"].mean()
            row["rate_after_shock"] = g["rate_after_shock"].mean()
        rows.append(row)
    agg = pd.DataFrame(rows)
    lines = ["| condition | policy | TSR (%) | tokens | LLM time (s) | time (s) | RI |"
             + (" think rate before / after shock (%) |" if "rate_before_shock" in agg else ""),
             "|---|---|---|---|---|---|---|" + ("---|" if "rate_before_shock" in agg else "")]
    for _, r in agg.iterrows():
        line = (f"| {r.condition} | {r.policy} | {100 * r.tsr:.1f} ± {100 * r.tsr_sd:.1f} | "
                f"{r.tokens:.0f} ± {r.tokens_sd:.0f} | {r.llm_time_s:.2f} | {r.time_s:.2f} | {r.ri:.2f} |")
        if "rate_before_shock" in agg:
            b, a = r.get("rate_before_shock"), r.get("rate_after_shock")
            line += (f" {100 * b:.1f} / {100 * a:.1f} |" if pd.notna(b) else " — |")
        lines.append(line)
    md = "\n".join(lines)
    print(md)
    if args.md:
        args.md.write_text(md + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
