"""Performance ceiling (paper Figure "Performance ceiling analysis").

A grid of execution strength x reasoning strength on one scenario (default: the abstract
task decomposition), each cell a scenario of its own: baselines (the heuristic and the stage
rule among them) are tuned and RARRL is trained in every cell, on that cell's world.

- **Execution strength.** Every failure probability the latent difficulty scales (model.md 6:
  wrong choices and execution failures; in delivery navigation, perception and grasp
  failures) is multiplied by a factor ``f``, by scaling the difficulty range: ``d ~ U[0.5 f,
  1.75 f]``. Execution strength is ``1 / f``: ``f = 1.5`` is a weak executor, 1 the nominal
  one, 0.5 a strong one. Unscaled parameters (``p_irreversible``, ``p_break``, ``p_block``)
  are unchanged.
- **Reasoning strength.** ``eta = reasoning.eta_planner = reasoning.eta_verifier``: the
  fraction of an addressed failure a level-2 call removes in a fully uncertain situation.
- **Ceiling.** The TSR of Full Reasoning (both roles at level 2 before every step) with an
  unlimited budget, in the same cell: thinking only ever lowers failure probabilities and the
  horizon counts actions, not time, so no orchestration can beat it in expectation. It is run
  as a second condition, ``unlimited_budget`` (``budget.tokens = 1e9``); only Full Reasoning's
  TSR is read from it.

Each point: mean TSR over test seeds ± std over seeds (per-seed TSR).
"""

from __future__ import annotations

import time
from pathlib import Path

import pandas as pd

from ..metrics import paired_diff, per_seed
from ..report import (
    format_num,
    format_pm,
    plot_heatmap,
    policy_colors,
    significance_mark,
    write_table,
)
from ..report.figures.style import new_grid, save
from ..scenario import Scenario, load_scenario
from . import study as S

DEFAULTS = [S.SCENARIOS / "abstract_decomposition.yaml"]
EXEC = [1.5, 1.0, 0.5]
ETA = [0.3, 0.6, 0.9]
EXEC_QUICK = [1.5, 0.5]
ETA_QUICK = [0.3, 0.9]
UNLIMITED = "unlimited_budget"
POLICIES = [{"kind": "never"}, {"kind": "always"},
            {"kind": "heuristic", "threshold": [0.2, 0.4, 0.6, 0.8]}, {"kind": "stage_rule"},
            {"kind": "ppo"}]
#: (policy, condition, column key) of the TSR columns of a cell's row.
CELL_TSR = (("never", "budgeted", "never"), ("always", "budgeted", "always"),
            ("heuristic", "budgeted", "heuristic"), ("stage_rule", "budgeted", "stage_rule"),
            ("ppo", "budgeted", "rarrl"),
            ("ppo_sampled", "budgeted", "rarrl_sampled"), ("always", UNLIMITED, "ceiling"))


def exec_label(f: float) -> str:
    return {1.0: "nominal"}.get(f, "weak" if f > 1 else "strong") + f" (failures x{f:g})"


def _grid(opts: S.StudyOpts) -> tuple[list[float], list[float]]:
    ex = opts.extra.get("exec_scale") or (EXEC_QUICK if opts.quick else EXEC)
    eta = opts.extra.get("eta") or (ETA_QUICK if opts.quick else ETA)
    return [float(x) for x in ex], [float(x) for x in eta]


def cell(base: Scenario, f: float, eta: float, opts: S.StudyOpts) -> Scenario:
    def fn(d: dict) -> None:
        diff = d["task"]["difficulty"]
        diff["low"], diff["high"] = diff["low"] * f, diff["high"] * f
        d["reasoning"]["eta_planner"] = eta
        d["reasoning"]["eta_verifier"] = eta
        d["name"] = f"ceiling_exec{f:g}_eta{eta:g}"
        d["description"] = (f"{base.name} with every scaled failure probability x{f:g} "
                            f"(difficulty range x{f:g}) and eta_planner = eta_verifier = {eta:g}.")
        keep = [p for p in d["policies"] if p["kind"] in {q["kind"] for q in POLICIES}]
        kinds = {p["kind"] for p in keep}
        d["policies"] = keep + [p for p in POLICIES if p["kind"] not in kinds]
        d["conditions"] = [{"name": "budgeted"}, {"name": UNLIMITED, "set": {"budget.tokens": 1.0e9}}]
        d["evaluation"]["reference"] = None

    scn = S.with_sampled(S.modify(base, fn))
    return S.prepare(scn, opts)


def prepared(opts: S.StudyOpts) -> list[tuple[float, float, Scenario]]:
    base = load_scenario(S.scenario_paths(opts, DEFAULTS)[0])
    ex, etas = _grid(opts)
    return [(f, eta, cell(base, f, eta, opts)) for f in ex for eta in etas]


def plan(opts: S.StudyOpts) -> list[Scenario]:
    return [s for _f, _e, s in prepared(opts)]


def cell_row(f: float, eta: float, scn: Scenario, res: S.Results) -> dict:
    """One cell: the TSR of each method, RARRL against the heuristic and the stage rule, the
    gaps to the ceiling."""
    st = per_seed(res.episodes).set_index(["policy", "condition"])
    ep = res.episodes
    row = dict(exec_scale=f, exec_strength=1.0 / f, eta=eta, scenario=scn.name)
    for pol, key in (("ppo", "rarrl"), ("ppo_sampled", "rarrl_sampled")):
        for base in ("heuristic", "stage_rule"):
            d = paired_diff(ep, "success", {"policy": base, "condition": "budgeted"},
                            {"policy": pol, "condition": "budgeted"})
            row[f"{key}_minus_{base}"] = d["diff"]
            row[f"{key}_minus_{base}_se"] = d["diff_se"]
            row[f"{key}_minus_{base}_p"] = d["p"]
    for pol, cond, key in CELL_TSR:
        r = st.loc[(pol, cond)]
        row[f"tsr_{key}"], row[f"tsr_{key}_std"] = r["tsr"], r["tsr_std"]
        row[f"tokens_{key}"] = r["tokens"]
        row[f"ri_{key}"] = r["ri"]
    row["gap_rarrl"] = row["tsr_ceiling"] - row["tsr_rarrl"]
    row["gap_rarrl_sampled"] = row["tsr_ceiling"] - row["tsr_rarrl_sampled"]
    row["gap_heuristic"] = row["tsr_ceiling"] - row["tsr_heuristic"]
    row["heuristic_params"] = res.tuned.get("heuristic", {})
    row["stage_rule_params"] = res.summary.set_index("policy")["params"].get("stage_rule", "")
    return row


def _shown(df: pd.DataFrame) -> pd.DataFrame:
    def tsr(r: pd.Series, key: str) -> str:
        return format_pm(r[f"tsr_{key}"], r[f"tsr_{key}_std"], scale=100)

    def minus(r: pd.Series, key: str, base: str = "heuristic") -> str:
        return format_pm(r[f"{key}_minus_{base}"], r[f"{key}_minus_{base}_se"], scale=100,
                         mark=significance_mark(r[f"{key}_minus_{base}_p"]))

    return pd.DataFrame([{
        "execution": exec_label(r["exec_scale"]), "eta": f"{r['eta']:g}",
        "No Reasoning": tsr(r, "never"), "Heuristic": tsr(r, "heuristic"),
        "Stage rule": tsr(r, "stage_rule"),
        "RARRL": tsr(r, "rarrl"), "RARRL (sampled)": tsr(r, "rarrl_sampled"),
        "Full Reasoning": tsr(r, "always"), "ceiling": tsr(r, "ceiling"),
        "RARRL − Heuristic (pp)": minus(r, "rarrl"),
        "RARRL (sampled) − Heuristic (pp)": minus(r, "rarrl_sampled"),
        "RARRL − Stage rule (pp)": minus(r, "rarrl", "stage_rule"),
        "RARRL tokens": format_num(r["tokens_rarrl"], decimals=0),
        "RARRL (sampled) tokens": format_num(r["tokens_rarrl_sampled"], decimals=0),
        "Heuristic tokens": format_num(r["tokens_heuristic"], decimals=0),
    } for _, r in df.iterrows()])


def _tsr_figure(df: pd.DataFrame, ex: list[float], etas: list[float], path: Path) -> None:
    """One panel per execution strength, TSR against eta."""
    colors = policy_colors(["never", "always", "heuristic", "stage_rule", "ppo", "ppo_sampled"])
    fig, axes = new_grid(4.2 * len(ex), 4.4, ncols=len(ex))
    lines = [("ceiling", "ceiling (Full Reasoning, unlimited budget)", "black", "--", "s"),
             ("always", "Full Reasoning (budget)", colors["always"], ":", "v"),
             ("rarrl", "RARRL (greedy)", colors["ppo"], "-", "o"),
             ("rarrl_sampled", "RARRL (sampled)", colors["ppo_sampled"], "-", "D"),
             ("heuristic", "Heuristic", colors["heuristic"], "-", "^"),
             ("stage_rule", "Stage rule", colors["stage_rule"], "-", "P"),
             ("never", "No Reasoning", colors["never"], "-.", "x")]
    for k, f in enumerate(sorted(ex, reverse=True)):
        ax = axes[0][k]
        g = df[df["exec_scale"] == f].sort_values("eta")
        for key, lab, col, ls, mk in lines:
            ax.errorbar(g["eta"], 100 * g[f"tsr_{key}"], yerr=100 * g[f"tsr_{key}_std"], color=col,
                        ls=ls, marker=mk, capsize=3, lw=1.5, label=lab)
        ax.set_title(f"execution: {exec_label(f)}", fontsize=10)
        ax.set_xlabel("reasoning strength η (eta_planner = eta_verifier)")
        ax.set_xticks(etas)
        ax.set_ylabel("task success rate, TSR (%)")
        ax.set_ylim(0, 102)
        ax.grid(alpha=0.3)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)  # fits
    fig.suptitle("Performance ceiling: TSR by execution and reasoning strength "
                 "(error bars: std over seeds)", fontsize=11)
    save(fig, path, rect=(0, 0.12, 1, 1))


def _figures(df: pd.DataFrame, opts: S.StudyOpts, out: Path) -> list[tuple[str, str]]:
    ex, etas = _grid(opts)
    figs = [("ceiling_tsr.png", "TSR (%) against reasoning strength, one panel per execution strength")]
    _tsr_figure(df, ex, etas, out / figs[0][0])
    for key, suffix, lab in (("gap_rarrl", "", "RARRL (greedy)"),
                             ("gap_rarrl_sampled", "_sampled", "RARRL (sampled)")):
        hm = df.assign(execution=df["exec_strength"].round(3), gap=df[key])
        plot_heatmap(hm, "eta", "execution", "gap", out / f"ceiling_gap{suffix}.png",
                     "reasoning strength η", "execution strength 1/f", f"{lab}: distance to the "
                     "ceiling (TSR points)", fmt="{:.1f}", scale=100.0,
                     cbar_label=f"ceiling − {lab} TSR (pp)", cmap="magma_r")
        figs.append((f"ceiling_gap{suffix}.png", f"Ceiling minus {lab}'s TSR (points) per cell"))
    return figs


def run(opts: S.StudyOpts) -> Path:
    t0 = time.perf_counter()
    out = opts.out
    cells = prepared(opts)
    S.pretrain([s for _f, _e, s in cells], workers=opts.workers, log=opts.say)
    df = pd.DataFrame([cell_row(f, eta, scn, S.run(scn, opts)) for f, eta, scn in cells])
    n_seeds = int(cells[0][2].evaluation.seeds)
    sections = [write_table(
        df, out, "ceiling", shown=_shown(df),
        title=f"Performance ceiling on {Path(S.scenario_paths(opts, DEFAULTS)[0]).stem}: TSR (%) per cell",
        legend=(f"Mean ± std over {n_seeds} test seeds. Ceiling: Full Reasoning with an unlimited "
                "budget in the same cell. RARRL − Heuristic, − Stage rule: paired differences on the "
                "same episodes (± SE; `*` p < 0.05, `**` p < 0.01). Heuristic and stage rule tuned "
                "and RARRL trained per cell."))]
    figs = _figures(df, opts, out)
    cmd = S.command_line("ceiling.py", opts, opts.scenarios, {"--exec-scale": "exec_scale", "--eta": "eta"})
    return S.write_study_report(
        out, "Performance ceiling", "Paper Figure \"Performance ceiling analysis\": how do execution "
        "and reasoning strength bound the attainable success, and how close does orchestration get?",
        cmd, sections, figs, [s for _f, _e, s in cells], t0=t0,
        notes=["Execution strength 1/f: every difficulty-scaled failure probability times f "
               "(difficulty range times f). Reasoning strength eta for both roles.",
               "Ceiling: Full Reasoning with an unlimited budget (condition `unlimited_budget`)."])
