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

A ``ppo`` policy (RARRL) is added to both scenarios when they have none.

    python analysis/latency_robustness.py [--variance SCENARIO] [--inflation SCENARIO] [--cv 1 2 3]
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

VARIANCE = [C.SCENARIOS / "latency_variance.yaml", C.SCENARIOS / "studies" / "latency_variance_tight.yaml"]
INFLATION = C.SCENARIOS / "latency_inflation.yaml"
CV = [1.0, 1.5, 2.0, 2.5, 3.0]
CV_QUICK = [1.0, 3.0]


def cv_conditions(scales) -> list[dict]:
    return [{"name": f"cv_x{s:g}", "set": {"llm.latency.cv_scale": float(s), "robot.cv_scale": float(s)}}
            for s in scales]


def _scales(opts: C.StudyOpts) -> list[float]:
    return list(opts.extra.get("cv") or (CV_QUICK if opts.quick else CV))


def prepared(opts: C.StudyOpts):
    conds = cv_conditions(_scales(opts))
    variance = []
    for path in opts.extra.get("variance") or VARIANCE:
        var = C.with_sampled(C.ensure_policies(C.load(path), [{"kind": "ppo"}]))
        var = C.modify(var, lambda d: d.__setitem__("conditions", conds))
        variance.append(C.prepare(var, opts))
    inf = C.with_sampled(C.ensure_policies(C.load(opts.extra.get("inflation") or INFLATION), [{"kind": "ppo"}]))
    inf = C.prepare(inf, opts)
    return variance, inf


def plan(opts: C.StudyOpts) -> list:
    variance, inf = prepared(opts)
    return variance + [inf]


def run(opts: C.StudyOpts) -> Path:
    t0 = time.perf_counter()
    out = opts.out
    variance, inf = prepared(opts)
    scales = _scales(opts)
    from rarrl_des.report.figures import plot_lines

    # 1. variance sweeps
    sections, figs, runs = [], [], []
    for var in variance:
        rel_v = f"runs/{var.name}"
        res_v = C.run(var, out / rel_v, opts)
        runs.append((rel_v, var))
        stats = C.per_seed(res_v.episodes)
        cmap = {f"cv_x{s:g}": s for s in scales}
        stats.insert(2, "cv_scale", stats["condition"].map(cmap))
        dl = C.per_seed(res_v.episodes.assign(success=res_v.episodes["deadline_hit"]),
                        metrics={"deadline_hit": "success"})
        stats["deadline_hit"] = dl["deadline_hit"].to_numpy()
        params = res_v.summary.drop_duplicates("policy").set_index("policy")["params"].to_dict()
        stats["policy_name"] = stats["policy"].map(C.paper_name)
        wide_rows = []
        for pol, g in stats.groupby("policy", sort=False):
            g = g.sort_values("cv_scale")
            row = {"Method": C.paper_name(pol) + (f" ({params[pol]})" if params.get(pol) else "")}
            for _, r in g.iterrows():
                row[f"TSR (%) at CV x{r['cv_scale']:g}"] = C.pm(r["tsr"], r["tsr_std"], scale=100)
            first, last = g.iloc[0], g.iloc[-1]
            row[f"ΔTSR x{first['cv_scale']:g}→x{last['cv_scale']:g} (pp)"] = C.num(
                last["tsr"] - first["tsr"], scale=100, signed=True)
            row[f"RI x{first['cv_scale']:g} → x{last['cv_scale']:g}"] = (
                f"{C.num(first['ri'], decimals=2)} → {C.num(last['ri'], decimals=2)}")
            row[f"deadline misses x{first['cv_scale']:g} → x{last['cv_scale']:g} (%)"] = (
                f"{C.num(first['deadline_hit'], scale=100)} → {C.num(last['deadline_hit'], scale=100)}")
            wide_rows.append(row)
        n_seeds = int(stats["n_seeds"].iloc[0])
        deadline = var.task.deadline_s
        sections.append(C.write_table(
            stats, out, f"{var.name}", shown=pd.DataFrame(wide_rows),
            title=f"Latency variance ({var.name}, deadline {deadline:g} s): TSR as the CV of LLM and "
                  "action latency grows" if deadline else f"Latency variance ({var.name})",
            legend=(f"Mean ± std over {n_seeds} test seeds ({var.evaluation.episodes} episodes each). "
                    "CV x s: `llm.latency.cv_scale = robot.cv_scale = s` at constant means. RI: THINKs "
                    "per episode; deadline misses: episodes ended by the wall-clock deadline. Baselines "
                    "tuned and RARRL trained at x1 only.")))
        fn = f"{var.name}_tsr.png"
        plot_lines(stats, "cv_scale", "tsr", "policy_name", out / fn,
                   "latency spread: CV multiplier of LLM and action durations (x nominal)",
                   "task success rate, TSR (%)", yerr="tsr_std", yscale=100.0, hue_label="method",
                   title=f"TSR under growing latency variance ({var.name}; error bars: std over seeds)")
        figs.append((fn, f"{var.name}: TSR (%) against the latency CV multiplier, per method"))
        fn = f"{var.name}_ri.png"
        plot_lines(stats, "cv_scale", "ri", "policy_name", out / fn,
                   "latency spread: CV multiplier of LLM and action durations (x nominal)",
                   "reasoning invocations per episode (RI)", yerr="ri_std", hue_label="method",
                   title=f"Reasoning under growing latency variance ({var.name}; error bars: std over seeds)")
        figs.append((fn, f"{var.name}: THINKs per episode against the latency CV multiplier"))

    # 2. inflation
    rel_i = f"runs/{inf.name}"
    res_i = C.run(inf, out / rel_i, opts)
    runs.append((rel_i, inf))
    conds = list(dict.fromkeys(res_i.summary["condition"]))
    nominal = conds[0]
    s = res_i.summary.set_index(["policy", "condition"])
    rows, shown = [], []
    for pol in dict.fromkeys(res_i.summary["policy"]):
        a = s.loc[(pol, nominal)]
        for cond in conds[1:]:
            b = s.loc[(pol, cond)]
            dt = C.paired_diff(res_i.episodes, "success", {"policy": pol, "condition": nominal},
                               {"policy": pol, "condition": cond})
            dr = C.paired_diff(res_i.episodes, "ri", {"policy": pol, "condition": nominal},
                               {"policy": pol, "condition": cond})
            rows.append(dict(policy=pol, params=a["params"], nominal=nominal, condition=cond,
                             tsr_nominal=a["tsr"], tsr_nominal_std=a["tsr_std"],
                             tsr=b["tsr"], tsr_std=b["tsr_std"], tsr_change=dt["diff"],
                             tsr_change_se=dt["diff_se"], tsr_change_p=dt["p"],
                             ri_nominal=a["ri"], ri=b["ri"], ri_change=dr["diff"], ri_change_p=dr["p"],
                             rf_nominal=a["rf"], rf=b["rf"], time_nominal=a["time_s"], time=b["time_s"],
                             deadline_nominal=None, n_episodes=int(b["n_episodes"])))
            mark = "" if not np.isfinite(dt["p"]) else ("**" if dt["p"] < 0.01 else "*" if dt["p"] < 0.05 else "")
            rel_ri = (b["ri"] / a["ri"] - 1.0) if a["ri"] > 0 else np.nan
            shown.append({
                "Method": C.paper_name(pol) + (f" ({a['params']})" if a["params"] else ""),
                "condition": cond,
                f"TSR {nominal} (%)": C.pm(a["tsr"], a["tsr_std"], scale=100),
                f"TSR {cond} (%)": C.pm(b["tsr"], b["tsr_std"], scale=100),
                "ΔTSR (pp)": C.pm(dt["diff"], dt["diff_se"], scale=100, mark=mark),
                f"RI {nominal} → {cond}": f"{C.num(a['ri'], decimals=2)} → {C.num(b['ri'], decimals=2)}",
                "ΔRI (%)": C.num(rel_ri, scale=100, signed=True),
                f"Time {nominal} → {cond} (s)": f"{C.num(a['time_s'])} → {C.num(b['time_s'])}",
            })
    inf_df = pd.DataFrame(rows).drop(columns=["deadline_nominal"])
    n = int(inf_df["n_episodes"].iloc[0])
    sections.append(C.write_table(
        inf_df, out, "latency_inflation", shown=pd.DataFrame(shown),
        title=f"Latency inflation ({inf.name}): each condition against {nominal}",
        legend=(f"TSR ± std over test seeds; ΔTSR: condition minus nominal on the same {n} episodes "
                "(paired, ± SE; `*` p < 0.05, `**` p < 0.01). RI: THINKs per episode; ΔRI relative. "
                "Paper appendix: under 1.5x inflation TSR falls by less than 2.5 points while the "
                "policy reduces its reasoning frequency.")))
    from rarrl_des.report.figures import plot_metric_bars

    si = res_i.summary.copy()
    si["policy"] = si["policy"].map(C.paper_name)
    fn = "latency_inflation_tsr.png"
    plot_metric_bars(si, "tsr", out / fn, "TSR (%)", err="tsr_std",
                     title="TSR at nominal and inflated LLM latency (error bars: std over seeds)")
    figs.append((fn, "TSR (%) per method at 1.0x and 1.5x LLM latency"))
    fn = "latency_inflation_ri.png"
    plot_metric_bars(si, "ri", out / fn, "reasoning invocations per episode (RI)",
                     title="THINKs per episode at nominal and inflated LLM latency (error bars: SE)")
    figs.append((fn, "THINKs per episode at 1.0x and 1.5x LLM latency"))

    extra = []
    if opts.extra.get("variance"):
        extra += ["--variance"] + [str(C._rel(v)) for v in opts.extra["variance"]]
    if opts.extra.get("inflation"):
        extra += ["--inflation", str(C._rel(opts.extra["inflation"]))]
    if opts.extra.get("cv"):
        extra += ["--cv"] + [f"{s:g}" for s in opts.extra["cv"]]
    cmd = C.command_line("latency_robustness.py", opts, (), extra)
    C.write_study_report(out, "Robustness to latency uncertainty and inflation",
                         "Paper Figure \"Robustness to latency uncertainty\" and the appendix's shift "
                         "robustness: as latency gets more variable, or 1.5x slower, how much success "
                         "does each strategy lose, and does it reason less?",
                         cmd, sections, figs, runs, elapsed_s=C.elapsed(t0),
                         notes=[f"Variance conditions: CV x {', '.join(f'{s:g}' for s in scales)} "
                                "(replacing the scenario's own conditions)."])
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    C.add_common_args(ap, None, "runs/latency_robustness")
    ap.add_argument("--variance", type=Path, nargs="+", default=None,
                    help="scenario(s) of the variance sweep (default: "
                         + " ".join(str(C._rel(v)) for v in VARIANCE) + ")")
    ap.add_argument("--inflation", type=Path, default=None,
                    help=f"scenario of the inflation comparison (default: {C._rel(INFLATION)})")
    ap.add_argument("--cv", type=float, nargs="+", default=None,
                    help=f"CV multipliers (default: {' '.join(f'{s:g}' for s in CV)})")
    args = ap.parse_args(argv)
    opts = C.opts_from_args(args, variance=args.variance, inflation=args.inflation, cv=args.cv)
    run(opts)
    print(opts.out / "report.md")
    return 0


if __name__ == "__main__":
    C.main_guard(main)
