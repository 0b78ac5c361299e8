"""Ablations of the orchestration policy (paper Table "Ablation study").

RARRL (``ppo``) in six variants, each trained on the scenario's nominal world with the same
budget of steps: ``full``; ``no_budget`` (without the budget state b_t); ``no_history``
(without the history h_t); ``planner_only``; ``verifier_only``; ``fixed_level`` (level 2
only: no choice of c). The scenario's own policies are replaced by these. Each variant is
trained with ``--train-seeds`` training seeds (default 3) and evaluated on the same test
episodes; the table reports the mean over training seeds (± std over training seeds) of TSR,
RI (THINKs per episode) and the normalized cost: tokens per episode relative to ``full``
(and wall-clock time relative to ``full``). Every condition of the scenario is reported
(default: ``budget_shock.yaml``, without and with the shock; the paper's ablation numbers
match its budget-shock "before" row, so we read its table as the no-shock setting).
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from ..metrics import paired_diff
from ..report import format_num, format_pm, significance_mark, write_csv, write_table
from ..report.figures.style import label_bars, new_grid, save
from ..report.labels import SAMPLED, base_label
from ..scenario import Scenario, load_scenario
from . import study as S

DEFAULTS = [S.SCENARIOS / "budget_shock.yaml"]
VARIANTS = ["full", "no_budget", "no_history", "planner_only", "verifier_only", "fixed_level"]
NAMES = {"full": "Full (Ours)", "no_budget": "w/o Budget State (-b_t)",
         "no_history": "w/o History (-h_t)", "planner_only": "Planner-only (no verifier)",
         "verifier_only": "Verifier-only (no planner)", "fixed_level": "Fixed Budget (no c)"}
SHORT = {"full": "full", "no_budget": "−b_t", "no_history": "−h_t", "planner_only": "planner\nonly",
         "verifier_only": "verifier\nonly", "fixed_level": "fixed c"}
TRAIN_SEEDS = 3
#: The paper's Table "Ablation study": TSR (%), RI, Cost (normalized).
PAPER = {"full": (87.6, 11.3, 1.00), "no_budget": (80.9, 15.8, 1.18), "no_history": (78.7, 13.9, 1.12),
         "planner_only": (83.1, 12.5, 1.06), "verifier_only": (79.4, 12.1, 1.05),
         "fixed_level": (82.6, 13.7, 1.10)}


def _train_seeds(opts: S.StudyOpts) -> list[int]:
    n = opts.train_seeds or (1 if opts.quick else TRAIN_SEEDS)
    return [opts.train_seed + i for i in range(int(n))]


def prepared(opts: S.StudyOpts) -> Scenario:
    base = load_scenario(S.scenario_paths(opts, DEFAULTS)[0])
    seeds = _train_seeds(opts)
    pols = [{"kind": "ppo", "variant": v, "name": f"{v}_s{s}{suffix}", "train_seed": s,
             "deterministic": not suffix}
            for suffix in ("", SAMPLED) for v in VARIANTS for s in seeds]

    def fn(d: dict) -> None:
        d["name"] = f"{d['name']}_ablation"
        d["policies"] = pols
        d["evaluation"]["reference"] = f"full_s{seeds[0]}"

    # the train seeds are set per policy here, so the common --train-seed is not applied again
    return S.prepare(S.modify(base, fn), replace(opts, train_seed=0, train_seeds=None))


def plan(opts: S.StudyOpts) -> list[Scenario]:
    return [prepared(opts)]


def _mean_sd(x: pd.Series) -> tuple[float, float]:
    """Mean and std over training seeds (NaN where there are too few)."""
    x = x.astype(float).dropna()
    return (float(x.mean()) if len(x) else np.nan, float(x.std(ddof=1)) if len(x) > 1 else np.nan)


def _split_label(labels: pd.Series) -> tuple[pd.Series, pd.Series]:
    """``<variant>_s<train seed>[_sampled]`` -> (variant, train seed as text)."""
    parts = labels.map(base_label).str.rsplit("_s", n=1)
    return parts.str[0], parts.str[1]


def _vs_full(res: S.Results, cond: str, mode: str, v: str) -> dict[str, float]:
    """TSR of variant ``v`` minus full's on the same episodes, training seeds pooled."""
    if v == "full":
        return {"diff": 0.0, "diff_se": np.nan, "p": np.nan}
    eps = res.episodes[res.episodes["condition"] == cond].copy()
    eps = eps[eps["policy"].str.endswith(SAMPLED) == (mode == "sampled")]
    eps["variant"], eps["ts"] = _split_label(eps["policy"])
    eps["robot"] = eps["robot"].astype(str) + "_" + eps["ts"]
    return paired_diff(eps, "success", {"variant": "full"}, {"variant": v})


def variant_rows(res: S.Results) -> list[dict]:
    """Per evaluation mode, condition and variant: means over training seeds."""
    s = res.summary.copy()
    s["mode"] = np.where(s["policy"].str.endswith(SAMPLED), "sampled", "greedy")
    s["variant"], seed = _split_label(s["policy"])
    s["train_seed"] = seed.astype(int)
    rows = []
    for (mode, cond), gc in s.groupby(["mode", "condition"], sort=False):
        full = gc[gc["variant"] == "full"].set_index("train_seed")
        for v in VARIANTS:
            g = gc[gc["variant"] == v].set_index("train_seed")
            if g.empty:
                continue
            # normalized cost per training seed against the full policy of the same seed
            cost = g["tokens"] / full["tokens"].reindex(g.index).replace(0, np.nan)
            tcost = g["time_s"] / full["time_s"].reindex(g.index)
            row = dict(mode=mode, condition=cond, variant=v, n_train_seeds=len(g))
            for name, x in (("tsr", g["tsr"]), ("ri", g["ri"]), ("rf", g["rf"]), ("tokens", g["tokens"]),
                            ("cost", cost), ("time_cost", tcost), ("time_s", g["time_s"])):
                row[name], row[f"{name}_sd"] = _mean_sd(x)
            # Test-episode spread within one training seed (pooled SE of TSR).
            row["tsr_se_episodes"] = float(np.sqrt((g["tsr_se"] ** 2).mean()) / np.sqrt(len(g)))
            d = _vs_full(res, cond, mode, v)
            row["tsr_vs_full"], row["tsr_vs_full_se"], row["tsr_vs_full_p"] = d["diff"], d["diff_se"], d["p"]
            rows.append(row)
    return rows


def _shown(g: pd.DataFrame) -> pd.DataFrame:
    shown = []
    for _, r in g.iterrows():
        p = PAPER.get(r["variant"])
        shown.append({
            "Variant": NAMES[r["variant"]],
            "TSR (%)": format_pm(r["tsr"], r["tsr_sd"], scale=100),
            "Δ TSR vs full (pp)": "—" if r["variant"] == "full" else format_pm(
                r["tsr_vs_full"], r["tsr_vs_full_se"], scale=100, mark=significance_mark(r["tsr_vs_full_p"])),
            "RI": format_pm(r["ri"], r["ri_sd"], decimals=2),
            "Cost (tokens / full)": format_pm(r["cost"], r["cost_sd"], decimals=2),
            "Time / full": format_pm(r["time_cost"], r["time_cost_sd"], decimals=2),
            "Tokens": format_num(r["tokens"], decimals=0),
            "paper TSR / RI / Cost": "—" if p is None else f"{p[0]:.1f} / {p[1]:.1f} / {p[2]:.2f}",
        })
    return pd.DataFrame(shown)


def _figure(df: pd.DataFrame, path: Path) -> None:
    """TSR and normalized cost per variant and condition."""
    fig, axes = new_grid(11.0, 4.6, ncols=2)
    combos = list(dict.fromkeys(zip(df["mode"], df["condition"], strict=True)))
    w = 0.8 / max(1, len(combos))
    x = np.arange(len(VARIANTS))
    for k, (mode, cond) in enumerate(combos):
        g = df[(df["condition"] == cond) & (df["mode"] == mode)].set_index("variant").reindex(VARIANTS)
        for ax, m, lab, scale in ((axes[0][0], "tsr", "TSR (%)", 100.0),
                                  (axes[0][1], "cost", "tokens per episode / full", 1.0)):
            ax.bar(x - 0.4 + w * (k + 0.5), scale * g[m], width=w * 0.92,
                   yerr=scale * g[f"{m}_sd"].fillna(0), capsize=3, label=f"{cond}, {mode}",
                   edgecolor="black", linewidth=0.5, hatch="//" if mode == "sampled" else None)
            ax.set_ylabel(lab)
    for ax in axes[0]:
        label_bars(ax, x, [SHORT[v] for v in VARIANTS], "variant", "condition, evaluation", 7)
    axes[0][0].set_title("TSR (error bars: std over training seeds)", fontsize=10)
    axes[0][1].set_title("normalized token cost (error bars: std over training seeds)", fontsize=10)
    save(fig, path)


def run(opts: S.StudyOpts) -> Path:
    t0 = time.perf_counter()
    out = opts.out
    scn = prepared(opts)
    df = pd.DataFrame(variant_rows(S.run(scn, opts)))
    sections = []
    n_ts = len(_train_seeds(opts))
    for (mode, cond), g in df.groupby(["mode", "condition"], sort=False):
        sections.append(write_table(
            g.reset_index(drop=True), out, f"ablation_{cond}" + ("_sampled" if mode == "sampled" else ""),
            shown=_shown(g), title=f"Ablations ({scn.name}, condition `{cond}`, {mode} evaluation)",
            legend=(f"Mean over {n_ts} training seed(s), ± std over training seeds; each evaluated on "
                    f"{scn.evaluation.seeds} test seeds x {scn.evaluation.episodes} episodes. "
                    "Δ TSR vs full: paired difference on the same test episodes, training seeds pooled "
                    "(± SE; `*` p < 0.05, `**` p < 0.01). Cost: tokens per episode / the full "
                    "variant's (same training seed). `paper`: the paper's Table \"Ablation study\".")))
    write_csv(df, out / "ablation.csv")
    fn = "ablation.png"
    _figure(df, out / fn)
    cmd = S.command_line("ablation.py", opts, opts.scenarios)
    return S.write_study_report(
        out, "Ablations", "Paper Table \"Ablation study\": which parts of the "
        "orchestration policy matter (budget state, history, roles, level choice)?",
        cmd, sections, [(fn, "TSR and normalized cost per ablation variant")],
        [scn], t0=t0)
