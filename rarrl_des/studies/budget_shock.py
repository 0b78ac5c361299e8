"""Robustness to a budget shock (paper Table "Robustness to budget shock").

The scenario's first condition is the nominal one (no shock); every condition with
``budget.shocks`` is a shock condition. The study adds, for the first shock condition, a
*sham* condition: the same shock windows with ``fraction: 0``. It cuts nothing, so the
episodes are those of the nominal condition, but the shock time is drawn and recorded, so the
reasoning rate before and after the shock time can be compared with the real shock on the
same episodes (a policy may think less late in an episode anyway; the sham says how much).

Table: TSR and RI (THINKs per episode) without and with the shock, and the within-episode
reasoning rate (THINKs per step) before and after the shock time, sham and real. Paper rows:
Heuristic and RARRL; every policy of the scenario is reported.
"""

from __future__ import annotations

import copy
import time
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import UserError
from ..metrics import paired_diff
from ..report import (
    format_num,
    format_pm,
    plot_condition_change,
    plot_metric_bars,
    policy_colors,
    significance_mark,
    write_table,
)
from ..report.figures.style import beside, legend_room, new_grid, save
from ..report.labels import paper_key, paper_name
from ..scenario import Scenario
from . import study as S

DEFAULTS = [S.SCENARIOS / "budget_shock.yaml"]
SHAM = "sham_shock"
ROWS = ["heuristic", "ppo", "ppo_sampled"]  # the paper's rows first

#: The paper's Table "Robustness to budget shock" (TSR %, RI before and after).
PAPER = {"Heuristic": (78.5, 14.2, 61.8, 15.1), "RARRL": (87.6, 11.3, 74.9, 7.6)}
LEGEND = ("TSR ± std over test seeds. RI: THINKs per episode. ΔTSR: shock minus no shock "
          "on the same episodes (paired, ± SE; `*` p < 0.05, `**` p < 0.01). Think rate: "
          "THINKs per decision step started before / after the shock time; *sham* is the "
          "same shock time with nothing cut (the counterfactual on the same episodes). THINKs "
          "refused: THINK decisions the budget could not cover, executed as ACT (learned "
          "policies are masked and never choose them). "
          "`paper`: the paper's table, whose \"before\" and \"after\" we read as without "
          "and with the shock (success is a property of the whole episode).")


def shock_conditions(scn: Scenario) -> tuple[str, list[str]]:
    """The nominal condition and the shock conditions of ``scn``."""
    names = [c.name for c in scn.conditions]
    shocked = [c.name for c in scn.conditions if c.name != SHAM
               and any(k.startswith("budget.shocks") for k in c.set)]
    if not names or not shocked:
        raise UserError(f"{scn.source}: the budget-shock study needs a nominal condition and a "
                        "condition that sets budget.shocks")
    return names[0], shocked


def with_sham(scn: Scenario) -> Scenario:
    _nominal, shocked = shock_conditions(scn)
    first = next(c for c in scn.conditions if c.name == shocked[0])
    sham_set = {}
    for k, v in first.set.items():
        if k == "budget.shocks":
            v = [dict(copy.deepcopy(s), fraction=0.0) for s in v]
        elif k.startswith("budget.shocks") and k.endswith("fraction"):
            v = 0.0
        sham_set[k] = v

    def fn(d: dict) -> None:
        if SHAM not in [c["name"] for c in d["conditions"]]:
            d["conditions"].append({"name": SHAM, "set": sham_set})

    return S.modify(scn, fn)


def prepared(opts: S.StudyOpts) -> list[Scenario]:
    wanted = [{"kind": "heuristic"}, {"kind": "ppo"}]
    return [S.prepare(with_sham(S.with_learned(path, wanted)), opts)
            for path in S.scenario_paths(opts, DEFAULTS)]


def plan(opts: S.StudyOpts) -> list[Scenario]:
    return prepared(opts)


def _shock_row(res: S.Results, s: pd.DataFrame, down: pd.Series, pol: str, nominal: str,
               cond: str) -> dict:
    a, b, sh = s.loc[(pol, nominal)], s.loc[(pol, cond)], s.loc[(pol, SHAM)]
    d_tsr = paired_diff(res.episodes, "success", {"policy": pol, "condition": nominal},
                        {"policy": pol, "condition": cond})
    d_ri = paired_diff(res.episodes, "ri", {"policy": pol, "condition": nominal},
                       {"policy": pol, "condition": cond})
    return dict(
        policy=pol, shock_condition=cond, params=a["params"],
        tsr_no_shock=a["tsr"], tsr_no_shock_std=a["tsr_std"],
        tsr_shock=b["tsr"], tsr_shock_std=b["tsr_std"],
        tsr_change=d_tsr["diff"], tsr_change_se=d_tsr["diff_se"], tsr_change_p=d_tsr["p"],
        ri_no_shock=a["ri"], ri_shock=b["ri"], ri_change=d_ri["diff"], ri_change_p=d_ri["p"],
        tokens_no_shock=a["tokens"], tokens_shock=b["tokens"],
        sham_rate_before=sh.get("rate_before_shock", np.nan),
        sham_rate_after=sh.get("rate_after_shock", np.nan),
        shock_rate_before=b.get("rate_before_shock", np.nan),
        shock_rate_after=b.get("rate_after_shock", np.nan),
        sham_ri_after=sh.get("ri_after_shock", np.nan),
        shock_ri_after=b.get("ri_after_shock", np.nan),
        shocked_episodes=b.get("shocked_episodes", np.nan),
        downgraded_no_shock=float(down.get((pol, nominal), np.nan)),
        downgraded_shock=float(down.get((pol, cond), np.nan)),
        n_episodes=int(b["n_episodes"]),
    )


def shock_table(res: S.Results, scn: Scenario) -> pd.DataFrame:
    """One row per policy and shock condition: without against with the shock, and the
    think rates before and after the shock time (sham and real)."""
    nominal, shocked = shock_conditions(scn)
    s = res.summary.set_index(["policy", "condition"])
    down = res.episodes.groupby(["policy", "condition"])["downgraded"].mean()
    rows = [_shock_row(res, s, down, pol, nominal, cond)
            for pol in dict.fromkeys(res.summary["policy"]) for cond in shocked]
    df = pd.DataFrame(rows)
    order = {p: i for i, p in enumerate(ROWS)}
    return df.sort_values("policy", key=lambda c: c.map(lambda p: order.get(p, 99)),
                          kind="stable").reset_index(drop=True)


def _shown(df: pd.DataFrame) -> pd.DataFrame:
    shown = []
    for _, r in df.iterrows():
        p = PAPER.get(paper_key(r["policy"]))
        shown.append({
            "Method": paper_name(r["policy"]) + (f" ({r['params']})" if r["params"] else ""),
            "TSR no shock (%)": format_pm(r["tsr_no_shock"], r["tsr_no_shock_std"], scale=100),
            "RI no shock": format_num(r["ri_no_shock"], decimals=2),
            "TSR shock (%)": format_pm(r["tsr_shock"], r["tsr_shock_std"], scale=100),
            "RI shock": format_num(r["ri_shock"], decimals=2),
            "ΔTSR (pp)": format_pm(r["tsr_change"], r["tsr_change_se"], scale=100,
                                   mark=significance_mark(r["tsr_change_p"])),
            "think rate before / after shock time, sham (%)":
                f"{format_num(r['sham_rate_before'], scale=100)} / {format_num(r['sham_rate_after'], scale=100)}",
            "think rate before / after shock time, shock (%)":
                f"{format_num(r['shock_rate_before'], scale=100)} / {format_num(r['shock_rate_after'], scale=100)}",
            "THINKs refused (budget) / ep, no shock → shock":
                f"{format_num(r['downgraded_no_shock'], decimals=2)} → {format_num(r['downgraded_shock'], decimals=2)}",
            "paper TSR / RI before": "—" if p is None else f"{p[0]:.1f} / {p[1]:.1f}",
            "paper TSR / RI after": "—" if p is None else f"{p[2]:.1f} / {p[3]:.1f}",
        })
    return pd.DataFrame(shown)


def _rates_figure(df: pd.DataFrame, path: Path) -> None:
    """Think rate before/after the shock time, sham vs shock, per policy."""
    fig, axes = new_grid(10.5, 4.6, ncols=2)
    cols = policy_colors(list(df["policy"]))
    cond = df["shock_condition"].iloc[0]
    for ax, which, title in ((axes[0][0], "sham", "sham shock (nothing cut)"),
                             (axes[0][1], "shock", "shock" + (f" ({cond})" if cond != "shock" else ""))):
        x = np.arange(2)
        w = 0.8 / max(1, len(df))
        for j, (_, r) in enumerate(df.iterrows()):
            bars = ax.bar(x - 0.4 + w * (j + 0.5),
                          [100 * r[f"{which}_rate_before"], 100 * r[f"{which}_rate_after"]],
                          width=w * 0.92, color=cols[r["policy"]], edgecolor="black",
                          linewidth=0.5, label=paper_name(r["policy"]))
            ax.bar_label(bars, fmt="%.0f", fontsize=7, padding=1)  # a 0 % bar is seen too
        ax.set_xticks(x)
        ax.set_xticklabels(["before the shock time", "after the shock time"])
        ax.set_ylabel("THINK decisions per step (%)")
        ax.set_title(title, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    beside(axes[0][1], title="policy")
    fig.suptitle("Within-episode reasoning rate before and after the budget shock time", fontsize=11)
    save(fig, path, rect=legend_room(fig, axes[0][1]))


def _figures(df: pd.DataFrame, res: S.Results, out: Path) -> list[tuple[str, str]]:
    fn_rates, fn_tsr = "budget_shock_rates.png", "budget_shock_tsr.png"
    fn_change = "budget_shock_change.png"
    _rates_figure(df, out / fn_rates)
    s = res.summary[res.summary["condition"] != SHAM].copy()
    s["policy"] = s["policy"].map(paper_name)
    plot_metric_bars(s, "tsr", out / fn_tsr, "TSR (%)", err="tsr_std", pct=True,
                     title="TSR without and with the budget shock (error bars: std over seeds)")
    plot_condition_change(res.summary[res.summary["condition"] != SHAM],
                          res.episodes[res.episodes["condition"] != SHAM], out / fn_change,
                          labels=paper_name)
    return [(fn_rates, "Reasoning rate (THINKs per step, %) before and after the shock time"),
            (fn_tsr, "TSR (%) per policy without and with the shock"),
            (fn_change, "Who adapts? TSR (%) without and with the shock (axis not from 0), and "
                        "each policy's paired change on the same episodes (95% CI)")]


def run(opts: S.StudyOpts) -> Path:
    t0 = time.perf_counter()
    out = opts.out
    scns = prepared(opts)
    sections, figs = [], []
    for k, (scn, res) in enumerate(S.run_each(scns, opts)):
        df = shock_table(res, scn)
        n = int(df["n_episodes"].iloc[0])
        sections.append(write_table(
            df, out, f"budget_shock_{scn.name}" if k > 0 else "budget_shock",
            shown=_shown(df), title=f"Budget shock ({scn.name}, {n} test episodes per condition)",
            legend=LEGEND))
        figs += _figures(df, res, out)
    cmd = S.command_line("budget_shock.py", opts, opts.scenarios)
    return S.write_study_report(
        out, "Robustness to a budget shock",
        "Paper Table \"Robustness to budget shock\": the remaining budget is cut "
        "mid-episode; which strategy shifts toward acting and keeps its success?",
        cmd, sections, figs, scns, t0=t0,
        notes=[f"Condition `{SHAM}`: the first shock condition with fraction 0, "
               "added by the study (same shock time, nothing cut)."])
