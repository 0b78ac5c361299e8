"""Runtime evaluation with calibrated latency (paper Table "ALFRED runtime").

Navigation, inspection and delivery with the calibrated GPT-4o-mini latency model: Full
Reasoning, Heuristic, Constrained PPO and RARRL (every other policy of the scenario is run
too and kept in the CSV); TSR, Time, LLM-Time, Tok as mean ± SE over episodes (the paper: 50
episodes per task, ours: 10 test seeds x 100 episodes, sized by docs/metrics.md's power
calculation for 3-point paired differences), with paired t-tests against
Constrained PPO (``evaluation.reference``), marked * (p<0.05) and ** (p<0.01).
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import pandas as pd

from ..report import format_pm, plot_metric_bars, significance_mark, write_csv, write_table
from ..report.labels import paper_key, paper_name
from ..scenario import Scenario
from . import study as S

DEFAULTS = [S.SCENARIOS / f"runtime_{t}.yaml" for t in ("navigation", "inspection", "delivery")]
TASK_NAMES = {"navigation": "Navigation", "inspection": "Inspection", "delivery": "Delivery (Pick-Place)"}
REFERENCE = "constrained_ppo"
ROWS = ["always", "heuristic", "constrained_ppo", "constrained_ppo_sampled", "ppo", "ppo_sampled"]  # the paper's rows
#: Default size: 1,000 test episodes per condition (the runtime scenarios' own; the paper's 50
#: per task cannot resolve a 3-point paired difference: docs/metrics.md, "How many episodes").
SEEDS, EPISODES = 10, 100

#: The paper's Table "ALFRED runtime" (mean ± SE over 50 episodes; marks vs Constrained PPO).
PAPER = {
    "navigation": {
        "Full Reasoning": ("84.0±1.8", "42.3±2.1", "31.5±1.9", "4100±180"),
        "Heuristic": ("72.4±2.1", "27.6±1.6", "15.8±1.2", "1700±140"),
        "Constrained PPO": ("79.3±1.9", "30.8±1.7", "18.4±1.3", "1950±150"),
        "RARRL": ("82.7±1.7*", "25.1±1.4**", "12.3±1.0**", "980±90**"),
    },
    "inspection": {
        "Full Reasoning": ("78.5±2.0", "48.7±2.4", "36.8±2.1", "4300±200"),
        "Heuristic": ("66.3±2.4", "31.4±1.8", "18.1±1.3", "1850±150"),
        "Constrained PPO": ("73.1±2.2", "34.6±1.9", "20.7±1.4", "2150±160"),
        "RARRL": ("76.4±1.9*", "29.8±1.6**", "14.1±1.1**", "1100±100**"),
    },
    "delivery": {
        "Full Reasoning": ("71.2±2.3", "55.1±2.7", "40.4±2.4", "4500±220"),
        "Heuristic": ("60.5±2.6", "36.9±2.0", "21.7±1.5", "2100±170"),
        "Constrained PPO": ("65.8±2.5", "39.2±2.1", "23.9±1.6", "2400±180"),
        "RARRL": ("69.5±2.1*", "33.7±1.8**", "16.8±1.3**", "1350±120**"),
    },
}
LEGEND = ("`*` p < 0.05, `**` p < 0.01: paired t-test "
          "on common random numbers against Constrained PPO (ref). Rows below the "
          "paper's four are extra baselines of the scenario. `paper`: the paper's Table "
          "\"ALFRED runtime\" (real GPT-4o-mini in AI2-THOR; ours: the calibrated model). "
          "Learned policies: greedy (most probable action) and sampled.")


def prepared(opts: S.StudyOpts) -> list[Scenario]:
    out = []
    for path in S.scenario_paths(opts, DEFAULTS):
        scn = S.with_learned(path, [{"kind": "constrained_ppo"}, {"kind": "ppo"}])
        sized = opts
        if not opts.quick:  # the powered size unless asked otherwise
            sized = replace(opts, seeds=SEEDS if opts.seeds is None else opts.seeds,
                            episodes=EPISODES if opts.episodes is None else opts.episodes)
        out.append(S.prepare(scn, sized, evaluation={"reference": REFERENCE}))
    return out


def plan(opts: S.StudyOpts) -> list[Scenario]:
    return prepared(opts)


def _cell(r: pd.Series, m: str, scale: float = 1.0, decimals: int = 1) -> str:
    return format_pm(r[m], r[f"{m}_se"], scale=scale, decimals=decimals,
                     mark="" if r["policy"] == r["reference"] else significance_mark(r.get(f"p_{m}")))


def _shown(s: pd.DataFrame, paper: dict) -> pd.DataFrame:
    order = [p for p in ROWS if p in set(s["policy"])] + [p for p in s["policy"] if p not in ROWS]
    shown = []
    for pol in order:
        r = s[s["policy"] == pol].iloc[0]
        p = paper.get(paper_key(pol), ("—",) * 4)
        shown.append({
            "Method": paper_name(pol) + (f" ({r['params']})" if r["params"] else "")
            + (" (ref)" if pol == r["reference"] else ""),
            "TSR (%)": _cell(r, "tsr", 100),
            "Time (s)": _cell(r, "time_s"),
            "LLM-Time (s)": _cell(r, "llm_time_s"),
            "Tok": _cell(r, "tokens", decimals=0),
            "RI": format_pm(r["ri"], r["ri_se"], decimals=2),
            "paper TSR": p[0], "paper Time": p[1], "paper LLM-Time": p[2], "paper Tok": p[3],
        })
    return pd.DataFrame(shown)


def _figures(df: pd.DataFrame, out: Path) -> list[tuple[str, str]]:
    """TSR, LLM time and tokens per task and policy in each task's first condition (bars, SE,
    marks vs Constrained PPO). The bars' groups are tasks: they go in the ``condition``
    column ``plot_metric_bars`` groups by, and the axis says "task"."""
    fig_df = df[df["policy"].isin(ROWS)].copy()
    fig_df["condition"] = fig_df["task"].map(lambda t: TASK_NAMES.get(t, t))
    fig_df["policy"] = fig_df["policy"].map(paper_name)
    figs = []
    for m, lab in (("tsr", "TSR (%)"), ("llm_time_s", "LLM time per episode (s)"),
                   ("tokens", "tokens per episode")):
        fn = f"runtime_{m}.png"
        plot_metric_bars(fig_df, m, out / fn, lab, xlabel="task",
                         title=f"Runtime tasks: {lab} (error bars: SE over episodes; * p<0.05, "
                               f"** p<0.01 vs Constrained PPO)")
        figs.append((fn, f"{lab} per task and method"))
    return figs


def _condition_tables(s: pd.DataFrame, scn: Scenario, out: Path) -> list[str]:
    """One table per condition of the scenario (the first is the paper's; the others, e.g.
    ``slow_3x``, keep the policies trained and tuned in the nominal world)."""
    sections = []
    conditions = list(dict.fromkeys(s["condition"]))
    for i, cond in enumerate(conditions):
        sub = s[s["condition"] == cond]
        n = int(sub["n_episodes"].iloc[0])
        name = f"runtime_{scn.task.kind}" + ("" if i == 0 else f"_{cond}")
        label = TASK_NAMES.get(scn.task.kind, scn.task.kind)
        sections.append(write_table(
            sub, out, name, shown=_shown(sub, PAPER.get(scn.task.kind, {}) if i == 0 else {}),
            title=f"{label} ({scn.name}, condition {cond})",
            legend=f"Mean ± SE over {n} test episodes. " + LEGEND))
    return sections


def run(opts: S.StudyOpts) -> Path:
    t0 = time.perf_counter()
    out = opts.out
    scns = prepared(opts)
    frames, sections = [], []
    for scn, res in S.run_each(scns, opts):
        s = res.summary.copy()
        s.insert(0, "task", scn.task.kind)
        frames.append(s)
        sections += _condition_tables(s, scn, out)
    df = pd.concat(frames, ignore_index=True)
    write_csv(df, out / "runtime_table.csv")
    first = df.groupby("task", sort=False)["condition"].transform("first")
    figs = _figures(df[df["condition"] == first], out)
    cmd = S.command_line("runtime_table.py", opts, opts.scenarios)
    return S.write_study_report(
        out, "Runtime evaluation with calibrated latency",
        "Paper Table \"ALFRED runtime\": with the calibrated LLM latency in the "
        "loop, how much success does each strategy buy per second and per token?",
        cmd, sections, figs, scns, t0=t0)
