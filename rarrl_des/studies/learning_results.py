"""Learned orchestration vs the baselines, over several training seeds, on held-out test seeds.

For each training seed, RARRL (PPO) is trained on the scenario's nominal world (train seeds),
then every policy is evaluated on the same test episodes (common random numbers). Writes
``<scenario>_learning_results.csv`` (one row per training seed x policy x condition) and
returns a Markdown table (means ± std over training seeds).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd

from .._io import atomic_write_text
from ..api import run_scenario
from ..report import write_csv
from ..scenario import load_scenario

METRICS = ("tsr", "tokens", "llm_time_s", "time_s", "ri")


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def per_training_seed(scenario: Path, train_seeds: int, steps: int, episodes: int | None,
                      log: Callable[[str], None] = _stderr) -> pd.DataFrame:
    """The run summary of each training seed ``0..train_seeds-1`` (column ``train_seed``)."""
    learned = [i for i, p in enumerate(load_scenario(scenario).policies) if p.is_learned]
    frames = []
    for ts in range(train_seeds):
        scn = load_scenario(scenario, [f"policies[{i}].train_seed={ts}" for i in learned]
                            + [f"policies[{i}].train_steps={steps}" for i in learned])
        s = run_scenario(scn, episodes=episodes).summary.copy()
        s["train_seed"] = ts
        frames.append(s)
        log(f"training seed {ts} done")
    return pd.concat(frames, ignore_index=True)


def markdown(df: pd.DataFrame) -> str:
    """Per condition and policy: means ± std over training seeds."""
    rows = []
    for (cond, pol), g in df.groupby(["condition", "policy"], sort=False):
        row = {"condition": cond, "policy": pol}
        for m in METRICS:
            row[m] = g[m].mean()
            row[f"{m}_sd"] = g[m].std(ddof=1) if len(g) > 1 else np.nan
        if "rate_before_shock" in g:
            row["rate_before_shock"] = g["rate_before_shock"].mean()
            row["rate_after_shock"] = g["rate_after_shock"].mean()
        rows.append(row)
    agg = pd.DataFrame(rows)
    shock = "rate_before_shock" in agg
    lines = ["| condition | policy | TSR (%) | tokens | LLM time (s) | time (s) | RI |"
             + (" think rate before / after shock (%) |" if shock else ""),
             "|---|---|---|---|---|---|---|" + ("---|" if shock else "")]
    for _, r in agg.iterrows():
        line = (f"| {r.condition} | {r.policy} | {100 * r.tsr:.1f} ± {100 * r.tsr_sd:.1f} | "
                f"{r.tokens:.0f} ± {r.tokens_sd:.0f} | {r.llm_time_s:.2f} | {r.time_s:.2f} | {r.ri:.2f} |")
        if shock:
            b, a = r.get("rate_before_shock"), r.get("rate_after_shock")
            line += (f" {100 * b:.1f} / {100 * a:.1f} |" if pd.notna(b) else " — |")
        lines.append(line)
    return "\n".join(lines)


def run(scenario: Path, *, train_seeds: int = 5, steps: int = 60_000, episodes: int | None = None,
        out: Path = Path("runs/learning"), md: Path | None = None) -> str:
    """Train and evaluate per training seed; write the CSV into ``out`` (and the Markdown to
    ``md``); returns the Markdown table."""
    df = per_training_seed(Path(scenario), train_seeds, steps, episodes)
    Path(out).mkdir(parents=True, exist_ok=True)
    write_csv(df, Path(out) / f"{Path(scenario).stem}_learning_results.csv")
    text = markdown(df)
    if md:
        atomic_write_text(md, text + "\n")
    return text
