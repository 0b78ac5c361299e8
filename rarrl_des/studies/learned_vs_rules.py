"""Does learning beat the best simple rule? Every learned row of a set of runs against the
tuned stage rule and against the best baseline of its run and condition, over training seeds.

The stage rule is the bar fixed in advance (issue 12); "best baseline" is the non-learned
policy with the highest test TSR in the same run and condition, chosen after the fact, so
beating it is the harder test. Each comparison is paired on the same test episodes
(``metrics.training_seeds.improvement_over``): the mean over training seeds of the paired TSR
difference, its spread, the probability of improvement over ``(train_seed, seed)`` blocks and
a t-test over training seeds; the p-values are Holm-adjusted over every row that has one.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from ..metrics.training_seeds import holm, improvement_over, seed_statistics
from ..report.labels import SAMPLED
from ..report.tables import MISSING, format_num

RULE = "stage_rule"


def _learned_labels(run: Path, episodes: pd.DataFrame) -> set[str]:
    """Policies that were trained (a training seed in the episodes, or a learned entry of
    ``run.json``: a checkpoint loaded by a ``checkpoint:`` entry plays with seed 0)."""
    labels = set(episodes.loc[episodes["train_seed"] >= 0, "policy"])
    meta = run / "run.json"
    if meta.is_file():
        labels |= {e["policy"] for e in json.loads(meta.read_text()).get("learned", [])}
    return labels


def compare_run(run: Path, study: str = "") -> list[dict[str, object]]:
    """One row per (condition, learned policy) of one run directory."""
    ep = pd.read_parquet(run / "episodes.parquet")
    learned = _learned_labels(run, ep)
    rows: list[dict[str, object]] = []
    for cond, ec in ep.groupby("condition", sort=False):
        by_policy = dict(tuple(ec.groupby("policy", sort=False)))
        base = {p: g for p, g in by_policy.items() if p not in learned}
        if not base:
            continue
        tsr = {p: float(g["success"].mean()) for p, g in base.items()}
        best = max(tsr, key=lambda p: tsr[p])
        for pol in (p for p in by_policy if p in learned):
            g = by_policy[pol]
            row: dict[str, object] = {"study": study, "run": run.name, "condition": cond,
                                      "policy": pol, "tsr": float(g["success"].mean()),
                                      "tokens": float(g["tokens"].mean()), **seed_statistics(g)}
            for tag, ref in (("rule", RULE), ("best", best)):
                if ref not in base:
                    continue
                imp = improvement_over(g, base[ref])
                row.update({f"{tag}_policy": ref, f"{tag}_tsr": tsr[ref],
                            f"diff_{tag}": imp["tsr_diff"],
                            f"diff_{tag}_train_std": imp["tsr_diff_train_std"],
                            f"poi_{tag}": imp["prob_improvement"],
                            f"p_{tag}": imp["p_train_seeds"]})
            rows.append(row)
    return rows


def compare(runs: Sequence[tuple[str, Path]], greedy: bool = False) -> pd.DataFrame:
    """Rows of every ``(study, run directory)`` (``greedy``: without the sampled evaluations),
    with Holm-adjusted p-values ``p_rule_holm`` and ``p_best_holm`` over the rows of the table
    that have a p-value."""
    df = pd.DataFrame([r for study, run in runs for r in compare_run(run, study)
                       if not (greedy and str(r["policy"]).endswith(SAMPLED))])
    for col in ("p_rule", "p_best"):
        if col in df:
            df[f"{col}_holm"] = holm(df[col].to_numpy(dtype=float))
    return df


def reproduction_runs(out_dir: Path) -> list[tuple[str, Path]]:
    """The run directories of a ``reproduce`` folder: ``<study>/runs/<run>/``."""
    return [(d.parent.parent.name, d) for d in sorted(out_dir.glob("*/runs/*"))
            if (d / "episodes.parquet").is_file()]


def _pp(x: float | None, signed: bool = True) -> str:
    return format_num(x, scale=100, signed=signed)


def _p(x: float | None) -> str:
    return MISSING if x is None or math.isnan(x) else f"{float(x):.2g}"


def markdown(df: pd.DataFrame) -> str:
    """The table as Markdown: TSR with its training-seed interval, then the differences."""
    head = ("| study | run | condition | policy | seeds | TSR (%) [95% CI] | vs stage rule (pp) "
            "| P(better) | p (Holm) | best baseline | vs best (pp) | p (Holm) |")
    lines = [head, "|" + "---|" * 12]
    for r in df.itertuples(index=False):
        d = r._asdict()
        ci = f"{_pp(d['tsr'], False)} [{_pp(d['tsr_ci_low'], False)}, {_pp(d['tsr_ci_high'], False)}]"
        rule = (f"{_pp(d.get('diff_rule'))} ± {_pp(d.get('diff_rule_train_std'), False)}"
                if isinstance(d.get("rule_policy"), str) else "—")
        best = f"{d.get('best_policy')} {_pp(d.get('best_tsr'), False)}"
        vs_best = f"{_pp(d.get('diff_best'))} ± {_pp(d.get('diff_best_train_std'), False)}"
        lines.append(f"| {d['study']} | {d['run']} | {d['condition']} | {d['policy']} | "
                     f"{int(d['n_train_seeds'])} | {ci} | {rule} | "
                     f"{_p(d.get('poi_rule'))} | {_p(d.get('p_rule_holm'))} | {best} | "
                     f"{vs_best} | {_p(d.get('p_best_holm'))} |")
    return "\n".join(lines) + "\n"
