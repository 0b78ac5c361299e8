"""Does learning beat the best simple rule? Every learned row of a set of runs against the
tuned stage rule and against the best baseline of its run and condition, over training seeds.

The stage rule is the bar fixed in advance (issue 12); "best baseline" is the non-learned
policy with the highest test TSR in the same run and condition, chosen after the fact, so
beating it is the harder test. Each comparison is paired on the same test episodes
(``metrics.training_seeds.improvement_over``), on TSR and on return (the primary endpoint:
the objective both the tuned rule and the learner optimise): the mean paired difference with
its crossed 95% interval over training seeds and shared episodes, the probability of
improvement over ``(train_seed, seed)`` blocks and the crossed paired test; the p-values are
Holm-adjusted within each family (endpoint x selection) over every row that has one.

Besides the pool of its training seeds, every learned row trained with several seeds gets a
row of the one seed a user would deploy: the seed whose training-time validation return was
best (``selection = best_validation``; picked on validation seeds only).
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
#: The families of the Holm correction: (p column, endpoint).
FAMILIES = ("p_rule", "p_rule_return", "p_best", "p_best_return")


def _learned_labels(run: Path, episodes: pd.DataFrame) -> set[str]:
    """Policies that were trained (a training seed in the episodes, or a learned entry of
    ``run.json``: a checkpoint loaded by a ``checkpoint:`` entry plays with seed 0)."""
    labels = set(episodes.loc[episodes["train_seed"] >= 0, "policy"])
    meta = run / "run.json"
    if meta.is_file():
        labels |= {e["policy"] for e in json.loads(meta.read_text()).get("learned", [])}
    return labels


def validation_return(checkpoint: Path) -> float:
    """The training-time validation return of the weights ``checkpoint`` holds: its
    sidecar's ``selection`` (``policy_best.json``), else the last validation of its
    ``train_log.csv`` (``policy.pt`` is the last update's weights); NaN when neither is
    readable (a checkpoint outside the cache)."""
    try:
        meta = json.loads(checkpoint.with_suffix(".json").read_text())
        if meta.get("selection"):
            return float(meta["selection"]["val_return"])
        log = pd.read_csv(checkpoint.parent / "train_log.csv")
        vals = log["val_return"].dropna()
        return float(vals.iloc[-1]) if len(vals) else math.nan
    except (OSError, ValueError, KeyError):
        return math.nan


def best_on_validation(run: Path, policy: str) -> int | None:
    """The training seed of ``policy`` in ``run`` whose validation return was best (ties:
    the lowest seed); None with fewer than two seeds or no validation return readable."""
    meta = run / "run.json"
    if not meta.is_file():
        return None
    recs = [r for r in json.loads(meta.read_text()).get("learned", []) if r["policy"] == policy]
    vals = {int(r["train_seed"]): validation_return(Path(r["checkpoint"])) for r in recs}
    vals = {k: v for k, v in vals.items() if not math.isnan(v)}
    if len(vals) < 2 or len(vals) < len(recs):
        return None
    return min(vals, key=lambda k: (-vals[k], k))


def _row(run: Path, study: str, cond: str, pol: str, g: pd.DataFrame, selection: str,
         base: dict[str, pd.DataFrame], best: str) -> dict[str, object]:
    """One learned row's statistics and its comparisons with the rule and the best baseline."""
    row: dict[str, object] = {"study": study, "run": run.name, "condition": cond, "policy": pol,
                              "selection": selection,
                              "train_seeds": " ".join(str(t) for t in sorted(set(g["train_seed"]))),
                              "tsr": float(g["success"].mean()),
                              "return": float(g["return_"].mean()),
                              "tokens": float(g["tokens"].mean()), **seed_statistics(g)}
    for tag, ref in (("rule", RULE), ("best", best)):
        if ref not in base:
            continue
        imp = improvement_over(g, base[ref])
        row.update({f"{tag}_policy": ref, f"{tag}_tsr": float(base[ref]["success"].mean()),
                    f"{tag}_return": float(base[ref]["return_"].mean()),
                    f"poi_{tag}": imp["prob_improvement"]})
        for m, suffix in (("tsr", ""), ("return", "_return")):
            row.update({f"diff_{tag}{suffix}": imp[f"{m}_diff"],
                        f"diff_{tag}{suffix}_train_std": imp[f"{m}_diff_train_std"],
                        f"diff_{tag}{suffix}_ci_low": imp[f"{m}_diff_ci_low"],
                        f"diff_{tag}{suffix}_ci_high": imp[f"{m}_diff_ci_high"],
                        f"p_{tag}{suffix}": imp[f"p_{m}"]})
    return row


def compare_run(run: Path, study: str = "") -> list[dict[str, object]]:
    """One row per (condition, learned policy) of one run directory: the pool of its training
    seeds, and (several seeds) the seed best on validation."""
    ep = pd.read_parquet(run / "episodes.parquet")
    learned = _learned_labels(run, ep)
    chosen = {p: best_on_validation(run, p) for p in learned}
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
            rows.append(_row(run, study, str(cond), pol, g, "pool", base, best))
            seed = chosen.get(pol)
            if seed is not None and g["train_seed"].nunique() > 1:
                rows.append(_row(run, study, str(cond), pol, g[g["train_seed"] == seed],
                                 "best_validation", base, best))
    return rows


def compare(runs: Sequence[tuple[str, Path]], greedy: bool = False) -> pd.DataFrame:
    """Rows of every ``(study, run directory)`` (``greedy``: without the sampled evaluations),
    with Holm-adjusted p-values (``p_rule_holm``, ``p_rule_return_holm``, ``p_best_holm``,
    ``p_best_return_holm``), each family over the rows of one ``selection`` that have a
    p-value."""
    df = pd.DataFrame([r for study, run in runs for r in compare_run(run, study)
                       if not (greedy and str(r["policy"]).endswith(SAMPLED))])
    for col in FAMILIES:
        if col in df:
            df[f"{col}_holm"] = math.nan
            for _sel, idx in df.groupby("selection", sort=False).groups.items():
                df.loc[idx, f"{col}_holm"] = holm(df.loc[idx, col].to_numpy(dtype=float))
    return df


def reproduction_runs(out_dir: Path) -> list[tuple[str, Path]]:
    """The run directories of a ``reproduce`` folder: ``<study>/runs/<run>/``."""
    return [(d.parent.parent.name, d) for d in sorted(out_dir.glob("*/runs/*"))
            if (d / "episodes.parquet").is_file()]


def _pp(x: float | None, signed: bool = True) -> str:
    return format_num(x, scale=100, signed=signed)


def _p(x: float | None) -> str:
    return MISSING if x is None or math.isnan(x) else f"{float(x):.2g}"


def _ci(d: dict, col: str, scale: float, signed: bool, dec: int = 1) -> str:
    v = d.get(col)
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return MISSING
    lo, hi = (format_num(d.get(f"{col}_{k}"), scale=scale, decimals=dec, signed=signed)
              for k in ("ci_low", "ci_high"))
    return f"{format_num(v, scale=scale, decimals=dec, signed=signed)} [{lo}, {hi}]"


def markdown(df: pd.DataFrame) -> str:
    """The table as Markdown: TSR and return with their crossed intervals, then the paired
    differences from the stage rule and the best baseline with their intervals and Holm p."""
    head = ("| study | run | condition | policy | selection | seeds | TSR (%) [95% CI] "
            "| return [95% CI] | vs stage rule, TSR (pp) [95% CI] | p (Holm) "
            "| vs stage rule, return [95% CI] | p (Holm) | P(better) | best baseline "
            "| vs best, TSR (pp) [95% CI] | p (Holm) | vs best, return [95% CI] | p (Holm) |")
    lines = [head, "|" + "---|" * 18]
    for d in df.to_dict("records"):
        has_rule = isinstance(d.get("rule_policy"), str)
        rule = _ci(d, "diff_rule", 100, True) if has_rule else MISSING
        rule_r = _ci(d, "diff_rule_return", 1, True, 3) if has_rule else MISSING
        best = f"{d.get('best_policy')} {_pp(d.get('best_tsr'), False)}"
        tsr, ret = _ci(d, "tsr", 100, False), _ci(d, "return", 1, False, 3)
        lines.append(f"| {d['study']} | {d['run']} | {d['condition']} | {d['policy']} | "
                     f"{d['selection']} | {d['train_seeds']} | {tsr} | {ret} | {rule} | "
                     f"{_p(d.get('p_rule_holm'))} | {rule_r} | {_p(d.get('p_rule_return_holm'))} | "
                     f"{_p(d.get('poi_rule'))} | {best} | {_ci(d, 'diff_best', 100, True)} | "
                     f"{_p(d.get('p_best_holm'))} | {_ci(d, 'diff_best_return', 1, True, 3)} | "
                     f"{_p(d.get('p_best_return_holm'))} |")
    return "\n".join(lines) + "\n"
