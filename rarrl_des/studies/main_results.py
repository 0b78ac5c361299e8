"""Main results on the abstract tasks (paper Table "Main results").

Task Decomposition and Structured Navigation: No Reasoning, Full Reasoning, Fixed (k=3),
Heuristic and RARRL (a ``ppo`` policy is added when the scenario has none); TSR, EL, RE, RF
(the paper's RF = invocations per episode, our ``ri``) and Tok, as mean ± std over test seeds
(per-seed means; the paper: 5 seeds, 200 test episodes each).
"""

from __future__ import annotations

import time
from pathlib import Path

import pandas as pd

from ..metrics import per_seed
from ..report import format_pm, policy_colors, write_csv, write_table
from ..report.figures.style import new_grid, save
from ..report.figures.summary import place_labels
from ..report.labels import paper_key, paper_name
from ..scenario import Scenario
from . import study as S

DEFAULTS = [S.SCENARIOS / "abstract_decomposition.yaml", S.SCENARIOS / "abstract_navigation.yaml"]
TASK_NAMES = {"decomposition": "Task Decomposition", "structured_navigation": "Structured Navigation"}

#: The paper's Table "Main results" (mean over 5 seeds; TSR ± std): per method, the values of
#: ``PAPER_COLUMNS`` for Task Decomposition, then for Structured Navigation.
PAPER_COLUMNS = ("tsr", "tsr_std", "el", "re", "rf", "tok")
_PAPER_ROWS = {
    "No Reasoning": ((45.2, 2.1, 12.3, 0.92, 0.0, 0), (52.1, 1.8, 15.4, 1.05, 0.0, 0)),
    "Full Reasoning": ((85.4, 1.5, 45.6, 0.75, 50.0, 4200), (88.3, 1.3, 48.2, 0.78, 50.0, 4100)),
    "Fixed": ((68.7, 1.9, 28.4, 0.85, 16.7, 1450), (72.5, 2.0, 30.1, 0.88, 16.7, 1380)),
    "Heuristic": ((72.1, 1.6, 25.7, 0.89, 13.2, 1120), (75.4, 1.4, 27.3, 0.91, 13.5, 1090)),
    "RARRL": ((82.3, 1.2, 18.5, 0.95, 7.4, 620), (84.6, 1.1, 20.2, 0.97, 6.9, 580)),
}
PAPER = {task: {name: dict(zip(PAPER_COLUMNS, rows[i], strict=True)) for name, rows in _PAPER_ROWS.items()}
         for i, task in enumerate(("decomposition", "structured_navigation"))}
ROW_ORDER = ["never", "always", "fixed", "heuristic", "ppo", "ppo_sampled"]
LEGEND = ("RF is reasoning invocations per episode "
          "(the paper's RF, our `ri`); RE = mean of success / (1 + tokens / budget); "
          "EL counts executed actions (thinking costs time, not steps: D13). "
          "RARRL: greedy evaluation (the most probable action); RARRL (sampled): the same "
          "policy with its actions sampled. "
          "`paper` columns: the paper's Table \"Main results\".")


def prepared(opts: S.StudyOpts) -> list[Scenario]:
    return [S.prepare(S.with_learned(path, [{"kind": "ppo"}]), opts)
            for path in S.scenario_paths(opts, DEFAULTS)]


def plan(opts: S.StudyOpts) -> list[Scenario]:
    return prepared(opts)


def _label(pol: str, params: str) -> str:
    name = paper_name(pol)
    return f"{name} ({params})" if params else name


def _rows(scn: Scenario, res: S.Results) -> list[dict]:
    stats = per_seed(res.episodes)
    params = res.summary.set_index("policy")["params"].to_dict()
    return [dict(task=scn.task.kind, scenario=scn.name, policy=r["policy"],
                 params=params.get(r["policy"], ""),
                 **{k: r[k] for k in stats.columns if k not in ("policy", "condition")})
            for _, r in stats.iterrows()]


def _ordered(df: pd.DataFrame) -> pd.DataFrame:
    """Scenarios in run order, policies in the paper's row order."""
    scen_order = {s: i for i, s in enumerate(dict.fromkeys(df["scenario"]))}
    df["_s"] = df["scenario"].map(scen_order)
    df["_p"] = df["policy"].map(lambda p: ROW_ORDER.index(p) if p in ROW_ORDER else len(ROW_ORDER))
    return df.sort_values(["_s", "_p"], kind="stable").drop(columns=["_s", "_p"]).reset_index(drop=True)


def _shown(g: pd.DataFrame, paper: dict) -> pd.DataFrame:
    shown = []
    for _, r in g.iterrows():
        p = paper.get(paper_key(r["policy"]))
        shown.append({
            "Method": _label(r["policy"], r["params"]),
            "TSR (%)": format_pm(r["tsr"], r["tsr_std"], scale=100),
            "EL (steps)": format_pm(r["el"], r["el_std"]),
            "RE": format_pm(r["re"], r["re_std"], decimals=3),
            "RF (THINKs/ep)": format_pm(r["ri"], r["ri_std"], decimals=2),
            "Tok": format_pm(r["tokens"], r["tokens_std"], decimals=0),
            "Time (s)": format_pm(r["time_s"], r["time_s_std"]),
            "paper TSR": "—" if p is None else f"{p['tsr']:.1f} ± {p['tsr_std']:.1f}",
            "paper EL": "—" if p is None else f"{p['el']:.1f}",
            "paper RE": "—" if p is None else f"{p['re']:.2f}",
            "paper RF": "—" if p is None else f"{p['rf']:.1f}",
            "paper Tok": "—" if p is None else f"{p['tok']:,}",
        })
    return pd.DataFrame(shown)


def _figure(summ: pd.DataFrame, path: Path) -> None:
    colors = policy_colors(list(dict.fromkeys(summ["policy"])))
    tasks = list(dict.fromkeys(summ["condition"]))
    fig, axes = new_grid(5.6 * len(tasks), 4.8, ncols=len(tasks))
    for ax, task in zip(axes[0], tasks, strict=True):
        g = summ[summ["condition"] == task]
        for _, r in g.iterrows():
            ax.errorbar(r["tokens"], 100 * r["tsr"], xerr=r["tokens_se"], yerr=100 * r["tsr_se"],
                        fmt="o", color=colors[r["policy"]], markersize=8, markeredgecolor="black",
                        markeredgewidth=0.6, capsize=3, label=paper_name(r["policy"]))
        ax.set_xlabel("tokens per episode")
        ax.set_ylabel("task success rate, TSR (%)")
        ax.set_title(task, fontsize=10)
        ax.grid(alpha=0.3)
        ax.set_xlim(left=-100, right=1.25 * max(100.0, float(g["tokens"].max())))
        place_labels(ax, [(r["tokens"], 100 * r["tsr"], paper_name(r["policy"]))
                          for _, r in g.iterrows()], fontsize=7)  # coincident points stay legible
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
    fig.suptitle("Abstract tasks: success against token use (error bars: SE over episodes)", fontsize=11)
    save(fig, path, rect=(0, 0.07, 1, 1))


def run(opts: S.StudyOpts) -> Path:
    t0 = time.perf_counter()
    out = opts.out
    scns = prepared(opts)
    ran = list(S.run_each(scns, opts))
    df = _ordered(pd.DataFrame([row for scn, res in ran for row in _rows(scn, res)]))
    summ = pd.concat([res.summary.assign(condition=TASK_NAMES.get(scn.task.kind, scn.name))
                      for scn, res in ran], ignore_index=True)
    sections = []
    for task, g in df.groupby("task", sort=False):
        title = f"{TASK_NAMES.get(task, task)} ({g['scenario'].iloc[0]})"
        sections.append(write_table(
            g.reset_index(drop=True), out, f"main_results_{task}", shown=_shown(g, PAPER.get(task, {})),
            title=title, legend=("Mean ± std over test seeds of the per-seed means "
                                 f"({int(g['n_seeds'].iloc[0])} seeds). " + LEGEND)))
    write_csv(df, out / "main_results.csv")
    fig = "main_results_tsr_vs_tokens.png"
    _figure(summ, out / fig)
    cmd = S.command_line("main_results.py", opts, opts.scenarios)
    return S.write_study_report(
        out, "Main results on the abstract tasks",
        "Paper Table \"Main results\": how close to Full Reasoning's success does "
        "each strategy get on the abstract tasks, and at what reasoning cost?",
        cmd, sections, [(fig, "TSR (%) against tokens per episode, one panel per task")],
        scns, t0=t0)
