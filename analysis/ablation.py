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

    python analysis/ablation.py [SCENARIO] [--train-seeds 3] [--out DIR] [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from analysis import common as C  # noqa: E402

DEFAULTS = [C.SCENARIOS / "budget_shock.yaml"]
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


def _train_seeds(opts: C.StudyOpts) -> list[int]:
    n = opts.extra.get("train_seeds") or (1 if opts.quick else TRAIN_SEEDS)
    return [opts.train_seed + i for i in range(int(n))]


def prepared(opts: C.StudyOpts):
    base = C.load(C.scenario_paths(opts, DEFAULTS)[0])
    seeds = _train_seeds(opts)
    pols = [{"kind": "ppo", "variant": v, "name": f"{v}_s{s}{suffix}", "train_seed": s,
             "deterministic": not suffix}
            for suffix in ("", C.SAMPLED) for v in VARIANTS for s in seeds]

    def fn(d: dict) -> None:
        d["name"] = f"{d['name']}_ablation"
        d["policies"] = pols
        d["evaluation"]["reference"] = f"full_s{seeds[0]}"

    # the train seeds are set per policy here, so the common --train-seed is not applied again
    return C.prepare(C.modify(base, fn), C.replace(opts, train_seed=0))


def plan(opts: C.StudyOpts) -> list:
    return [prepared(opts)]


def run(opts: C.StudyOpts) -> Path:
    t0 = time.perf_counter()
    out = opts.out
    scn = prepared(opts)
    rel = f"runs/{scn.name}"
    res = C.run(scn, out / rel, opts)
    s = res.summary.copy()
    s["mode"] = np.where(s["policy"].str.endswith(C.SAMPLED), "sampled", "greedy")
    base = s["policy"].map(C.base_label)
    s["variant"] = base.str.rsplit("_s", n=1).str[0]
    s["train_seed"] = base.str.rsplit("_s", n=1).str[1].astype(int)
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

            def ms(x: pd.Series) -> tuple[float, float]:
                x = x.astype(float).dropna()
                return (float(x.mean()) if len(x) else np.nan,
                        float(x.std(ddof=1)) if len(x) > 1 else np.nan)

            row = dict(mode=mode, condition=cond, variant=v, n_train_seeds=len(g))
            for name, x in (("tsr", g["tsr"]), ("ri", g["ri"]), ("rf", g["rf"]), ("tokens", g["tokens"]),
                            ("cost", cost), ("time_cost", tcost), ("time_s", g["time_s"])):
                row[name], row[f"{name}_sd"] = ms(x)
            # Test-episode spread within one training seed (pooled SE of TSR).
            row["tsr_se_episodes"] = float(np.sqrt((g["tsr_se"] ** 2).mean()) / np.sqrt(len(g)))
            # paired test against full on the same episodes, all training seeds pooled
            eps = res.episodes[res.episodes["condition"] == cond].copy()
            eps = eps[eps["policy"].str.endswith(C.SAMPLED) == (mode == "sampled")]
            ebase = eps["policy"].map(C.base_label)
            eps["variant"] = ebase.str.rsplit("_s", n=1).str[0]
            eps["ts"] = ebase.str.rsplit("_s", n=1).str[1]
            eps["robot"] = eps["robot"].astype(str) + "_" + eps["ts"]
            d = C.paired_diff(eps, "success", {"variant": "full"}, {"variant": v}) if v != "full" else {
                "diff": 0.0, "diff_se": np.nan, "p": np.nan}
            row["tsr_vs_full"], row["tsr_vs_full_se"], row["tsr_vs_full_p"] = d["diff"], d["diff_se"], d["p"]
            rows.append(row)
    df = pd.DataFrame(rows)
    sections = []
    n_ts = len(_train_seeds(opts))
    for (mode, cond), g in df.groupby(["mode", "condition"], sort=False):
        shown = []
        for _, r in g.iterrows():
            p = PAPER.get(r["variant"])
            mark = "" if not np.isfinite(r["tsr_vs_full_p"]) else (
                "**" if r["tsr_vs_full_p"] < 0.01 else "*" if r["tsr_vs_full_p"] < 0.05 else "")
            shown.append({
                "Variant": NAMES[r["variant"]],
                "TSR (%)": C.pm(r["tsr"], r["tsr_sd"], scale=100),
                "Δ TSR vs full (pp)": "—" if r["variant"] == "full" else C.pm(
                    r["tsr_vs_full"], r["tsr_vs_full_se"], scale=100, mark=mark),
                "RI": C.pm(r["ri"], r["ri_sd"], decimals=2),
                "Cost (tokens / full)": C.pm(r["cost"], r["cost_sd"], decimals=2),
                "Time / full": C.pm(r["time_cost"], r["time_cost_sd"], decimals=2),
                "Tokens": C.num(r["tokens"], decimals=0),
                "paper TSR / RI / Cost": "—" if p is None else f"{p[0]:.1f} / {p[1]:.1f} / {p[2]:.2f}",
            })
        sections.append(C.write_table(
            g.reset_index(drop=True), out, f"ablation_{cond}" + ("_sampled" if mode == "sampled" else ""),
            shown=pd.DataFrame(shown),
            title=f"Ablations ({scn.name}, condition `{cond}`, {mode} evaluation)",
            legend=(f"Mean over {n_ts} training seed(s), ± std over training seeds; each evaluated on "
                    f"{scn.evaluation.seeds} test seeds x {scn.evaluation.episodes} episodes. "
                    "Δ TSR vs full: paired difference on the same test episodes, training seeds pooled "
                    "(± SE; `*` p < 0.05, `**` p < 0.01). Cost: tokens per episode / the full "
                    "variant's (same training seed). `paper`: the paper's Table \"Ablation study\".")))
    C.write_csv(df, out / "ablation.csv")

    # Figure: TSR and normalized cost per variant and condition.
    fig, axes = C.new_figure(11.0, 4.6, ncols=2)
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
        ax.set_xticks(x)
        ax.set_xticklabels([SHORT[v] for v in VARIANTS], fontsize=8)
        ax.set_xlabel("variant")
        ax.grid(axis="y", alpha=0.3)
        ax.legend(title="condition, evaluation", fontsize=7, title_fontsize=8)
    axes[0][0].set_title("TSR (error bars: std over training seeds)", fontsize=10)
    axes[0][1].set_title("normalized token cost (error bars: std over training seeds)", fontsize=10)
    fn = "ablation.png"
    C.save_figure(fig, out / fn)
    extra = []
    if opts.extra.get("train_seeds"):
        extra += ["--train-seeds", str(opts.extra["train_seeds"])]
    cmd = C.command_line("ablation.py", opts, opts.scenarios, extra)
    C.write_study_report(out, "Ablations", "Paper Table \"Ablation study\": which parts of the "
                         "orchestration policy matter (budget state, history, roles, level choice)?",
                         cmd, sections, [(fn, "TSR and normalized cost per ablation variant")],
                         [(rel, scn)], elapsed_s=C.elapsed(t0))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    C.add_common_args(ap, DEFAULTS, "runs/ablation")
    ap.add_argument("--train-seeds", type=int, default=None,
                    help=f"training seeds per variant (default: {TRAIN_SEEDS}; --quick: 1)")
    args = ap.parse_args(argv)
    opts = C.opts_from_args(args, train_seeds=args.train_seeds)
    run(opts)
    print(opts.out / "report.md")
    return 0


if __name__ == "__main__":
    C.main_guard(main)
