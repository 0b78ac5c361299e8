"""Robustness to latency uncertainty (paper Figure "Robustness to latency uncertainty") and to
latency inflation (paper appendix, "Shift Robustness").

1. Variance: the coefficient of variation of both the LLM service time
   (``llm.latency.cv_scale``) and the executor's action durations (``robot.cv_scale``) is
   scaled by each value of ``--cv`` at constant means; TSR (mean ± std over test seeds) and
   reasoning per episode for each method. The scenario's own conditions are replaced by one
   condition per value (the first is the nominal one: tuning and training happen there).
2. Inflation: every condition of the inflation scenario against its first (nominal) one: TSR,
   the paired change in TSR (same episodes), and the change in reasoning (the paper: TSR falls
   by less than 2.5 points at 1.5x while the policy reduces its reasoning frequency).

A ``ppo`` policy (RARRL) is added to both scenarios when they have none; it trains as the
scenario says (the shipped latency scenarios: ``training.randomize`` over inflation and CV 1-3x).
Where the scenario randomises, ``ppo_nominal`` (the same entry with ``randomize: {}``: trained
at the nominal latency only, greedy) is added too, so that the tables show what the
randomisation changes.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pandas as pd

from ..metrics import paired_diff, per_seed
from ..report import (
    format_num,
    format_pm,
    plot_condition_change,
    plot_lines,
    plot_metric_bars,
    significance_mark,
    write_table,
)
from ..report.labels import paper_name
from ..scenario import Scenario
from . import study as S

VARIANCE = [S.SCENARIOS / "latency_variance.yaml", S.SCENARIOS / "studies" / "latency_variance_tight.yaml"]
INFLATION = S.SCENARIOS / "latency_inflation.yaml"
CV = [1.0, 1.5, 2.0, 2.5, 3.0]
CV_QUICK = [1.0, 3.0]
X_LABEL = "latency spread: CV multiplier of LLM and action durations (x nominal)"


def cv_conditions(scales: list[float]) -> list[dict]:
    return [{"name": f"cv_x{s:g}", "set": {"llm.latency.cv_scale": float(s), "robot.cv_scale": float(s)}}
            for s in scales]


def _scales(opts: S.StudyOpts) -> list[float]:
    return list(opts.extra.get("cv") or (CV_QUICK if opts.quick else CV))


#: RARRL trained at the nominal latency only, beside a scenario's randomised-training RARRL.
NOMINAL_TRAINED = {"kind": "ppo", "name": "ppo_nominal", "randomize": {}}


def with_rarrl(path: Path) -> Scenario:
    """The scenario with RARRL (greedy and sampled) and, if it randomises training, RARRL
    trained at the nominal latency (greedy)."""
    scn = S.with_learned(path, [{"kind": "ppo"}])
    return S.ensure_policies(scn, [NOMINAL_TRAINED]) if scn.training.randomize else scn


def prepared(opts: S.StudyOpts) -> tuple[list[Scenario], Scenario]:
    conds = cv_conditions(_scales(opts))
    variance = []
    for path in opts.extra.get("variance") or VARIANCE:
        var = S.modify(with_rarrl(path), lambda d: d.__setitem__("conditions", conds))
        variance.append(S.prepare(var, opts))
    return variance, S.prepare(with_rarrl(opts.extra.get("inflation") or INFLATION), opts)


def plan(opts: S.StudyOpts) -> list[Scenario]:
    variance, inf = prepared(opts)
    return variance + [inf]


# -- 1. variance ----------------------------------------------------------------------------


def variance_stats(res: S.Results, scales: list[float]) -> pd.DataFrame:
    """Per policy and CV condition: the per-seed statistics and the deadline-miss rate."""
    stats = per_seed(res.episodes)
    cmap = {f"cv_x{s:g}": s for s in scales}
    stats.insert(2, "cv_scale", stats["condition"].map(cmap))
    dl = per_seed(res.episodes.assign(success=res.episodes["deadline_hit"]),
                  metrics={"deadline_hit": "success"})
    stats["deadline_hit"] = dl["deadline_hit"].to_numpy()
    stats["policy_name"] = stats["policy"].map(paper_name)
    return stats


def _variance_shown(stats: pd.DataFrame, params: dict[str, str]) -> pd.DataFrame:
    wide_rows = []
    for pol, g in stats.groupby("policy", sort=False):
        g = g.sort_values("cv_scale")
        row = {"Method": paper_name(pol) + (f" ({params[pol]})" if params.get(pol) else "")}
        for _, r in g.iterrows():
            row[f"TSR (%) at CV x{r['cv_scale']:g}"] = format_pm(r["tsr"], r["tsr_std"], scale=100)
        first, last = g.iloc[0], g.iloc[-1]
        a, b = f"x{first['cv_scale']:g}", f"x{last['cv_scale']:g}"
        row[f"ΔTSR {a}→{b} (pp)"] = format_num(last["tsr"] - first["tsr"], scale=100, signed=True)
        row[f"RI {a} → {b}"] = f"{format_num(first['ri'], decimals=2)} → {format_num(last['ri'], decimals=2)}"
        row[f"deadline misses {a} → {b} (%)"] = (
            f"{format_num(first['deadline_hit'], scale=100)} → {format_num(last['deadline_hit'], scale=100)}")
        wide_rows.append(row)
    return pd.DataFrame(wide_rows)


def _variance_figures(stats: pd.DataFrame, var: Scenario, out: Path) -> list[tuple[str, str]]:
    fn_tsr, fn_ri = f"{var.name}_tsr.png", f"{var.name}_ri.png"
    plot_lines(stats, "cv_scale", "tsr", "policy_name", out / fn_tsr, X_LABEL,
               "task success rate, TSR (%)", yerr="tsr_std", yscale=100.0, hue_label="method",
               title=f"TSR under growing latency variance ({var.name}; error bars: std over seeds)")
    plot_lines(stats, "cv_scale", "ri", "policy_name", out / fn_ri, X_LABEL,
               "reasoning invocations per episode (RI)", yerr="ri_std", hue_label="method",
               title=f"Reasoning under growing latency variance ({var.name}; error bars: std over seeds)")
    return [(fn_tsr, f"{var.name}: TSR (%) against the latency CV multiplier, per method"),
            (fn_ri, f"{var.name}: THINKs per episode against the latency CV multiplier")]


def _variance(var: Scenario, res: S.Results, scales: list[float], out: Path) -> tuple[str, list]:
    stats = variance_stats(res, scales)
    params = res.summary.drop_duplicates("policy").set_index("policy")["params"].to_dict()
    n_seeds = int(stats["n_seeds"].iloc[0])
    deadline = var.task.deadline_s
    section = write_table(
        stats, out, f"{var.name}", shown=_variance_shown(stats, params),
        title=f"Latency variance ({var.name}, deadline {deadline:g} s): TSR as the CV of LLM and "
              "action latency grows" if deadline else f"Latency variance ({var.name})",
        legend=(f"Mean ± std over {n_seeds} test seeds ({var.evaluation.episodes} episodes each). "
                "CV x s: `llm.latency.cv_scale = robot.cv_scale = s` at constant means. RI: THINKs "
                "per episode; deadline misses: episodes ended by the wall-clock deadline. Baselines "
                f"tuned at x1 only; {_trained(var)}."))
    return section, _variance_figures(stats, var, out) + [_change_figure(res, var.name, out)]


def _trained(scn: Scenario) -> str:
    """How the scenario's RARRL rows trained, for a table's legend."""
    rnd = scn.training.randomize
    if not rnd:
        return "RARRL trained at the nominal condition only"
    ranges = ", ".join(f"`{k}` {lo:g}-{hi:g}" for k, (lo, hi) in sorted(rnd.items()))
    return (f"RARRL trained with each episode's {ranges} drawn from a grid (`training.randomize`), "
            f"{NOMINAL_TRAINED['name']} at the nominal condition only")


def _change_figure(res: S.Results, name: str, out: Path) -> tuple[str, str]:
    """Who adapts? Each policy's TSR per condition and its paired change from the first."""
    fn = f"{name}_change.png"
    plot_condition_change(res.summary, res.episodes, out / fn, labels=paper_name)
    first = res.summary["condition"].iloc[0]
    return fn, (f"{name}: who adapts? TSR (%) per condition (axis not from 0) and each method's "
                f"paired change from {first} on the same episodes (95% CI)")


# -- 2. inflation ---------------------------------------------------------------------------


def _inflation_rows(res: S.Results) -> tuple[list[dict], list[dict], str]:
    conds = list(dict.fromkeys(res.summary["condition"]))
    nominal = conds[0]
    s = res.summary.set_index(["policy", "condition"])
    rows, shown = [], []
    for pol in dict.fromkeys(res.summary["policy"]):
        a = s.loc[(pol, nominal)]
        for cond in conds[1:]:
            b = s.loc[(pol, cond)]
            dt = paired_diff(res.episodes, "success", {"policy": pol, "condition": nominal},
                             {"policy": pol, "condition": cond})
            dr = paired_diff(res.episodes, "ri", {"policy": pol, "condition": nominal},
                             {"policy": pol, "condition": cond})
            rows.append(dict(policy=pol, params=a["params"], nominal=nominal, condition=cond,
                             tsr_nominal=a["tsr"], tsr_nominal_std=a["tsr_std"],
                             tsr=b["tsr"], tsr_std=b["tsr_std"], tsr_change=dt["diff"],
                             tsr_change_se=dt["diff_se"], tsr_change_p=dt["p"],
                             ri_nominal=a["ri"], ri=b["ri"], ri_change=dr["diff"], ri_change_p=dr["p"],
                             rf_nominal=a["rf"], rf=b["rf"], time_nominal=a["time_s"], time=b["time_s"],
                             n_episodes=int(b["n_episodes"])))
            rel_ri = (b["ri"] / a["ri"] - 1.0) if a["ri"] > 0 else np.nan
            shown.append({
                "Method": paper_name(pol) + (f" ({a['params']})" if a["params"] else ""),
                "condition": cond,
                f"TSR {nominal} (%)": format_pm(a["tsr"], a["tsr_std"], scale=100),
                "TSR in the condition (%)": format_pm(b["tsr"], b["tsr_std"], scale=100),
                "ΔTSR (pp)": format_pm(dt["diff"], dt["diff_se"], scale=100, mark=significance_mark(dt["p"])),
                f"RI {nominal} → condition": f"{format_num(a['ri'], decimals=2)} → {format_num(b['ri'], decimals=2)}",
                "ΔRI (%)": format_num(rel_ri, scale=100, signed=True),
                f"Time {nominal} → condition (s)": f"{format_num(a['time_s'])} → {format_num(b['time_s'])}",
            })
    return rows, shown, nominal


def _inflation(inf: Scenario, res: S.Results, out: Path) -> tuple[str, list]:
    rows, shown, nominal = _inflation_rows(res)
    inf_df = pd.DataFrame(rows)
    n = int(inf_df["n_episodes"].iloc[0])
    section = write_table(
        inf_df, out, "latency_inflation", shown=pd.DataFrame(shown),
        title=f"Latency inflation ({inf.name}): each condition against {nominal}",
        legend=(f"TSR ± std over test seeds; ΔTSR: condition minus nominal on the same {n} episodes "
                "(paired, ± SE; `*` p < 0.05, `**` p < 0.01). RI: THINKs per episode; ΔRI relative. "
                f"Baselines tuned at {nominal} only; {_trained(inf)}. Paper appendix: under 1.5x inflation TSR falls by less than 2.5 points while the "
                "policy reduces its reasoning frequency."))
    si = res.summary.copy()
    si["policy"] = si["policy"].map(paper_name)
    fn_tsr, fn_ri = "latency_inflation_tsr.png", "latency_inflation_ri.png"
    plot_metric_bars(si, "tsr", out / fn_tsr, "TSR (%)", err="tsr_std",
                     title="TSR at nominal and inflated LLM latency (error bars: std over seeds)")
    plot_metric_bars(si, "ri", out / fn_ri, "reasoning invocations per episode (RI)",
                     title="THINKs per episode at nominal and inflated LLM latency (error bars: SE)")
    return section, [(fn_tsr, "TSR (%) per method at 1.0x and 1.5x LLM latency"),
                     (fn_ri, "THINKs per episode at 1.0x and 1.5x LLM latency"),
                     _change_figure(res, "latency_inflation", out)]


def run(opts: S.StudyOpts) -> Path:
    t0 = time.perf_counter()
    out = opts.out
    variance, inf = prepared(opts)
    scales = _scales(opts)
    sections, figs = [], []
    for scn, res in S.run_each([*variance, inf], opts):
        section, scn_figs = _inflation(scn, res, out) if scn is inf else _variance(scn, res, scales, out)
        sections.append(section)
        figs += scn_figs
    cmd = S.command_line("latency_robustness.py", opts, (),
                         {"--variance": "variance", "--inflation": "inflation", "--cv": "cv"})
    return S.write_study_report(
        out, "Robustness to latency uncertainty and inflation",
        "Paper Figure \"Robustness to latency uncertainty\" and the appendix's shift "
        "robustness: as latency gets more variable, or 1.5x slower, how much success "
        "does each strategy lose, and does it reason less?",
        cmd, sections, figs, [*variance, inf], t0=t0,
        notes=[f"Variance conditions: CV x {', '.join(f'{s:g}' for s in scales)} "
               "(replacing the scenario's own conditions)."])
