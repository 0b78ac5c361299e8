"""The adaptation experiment's tables and figures (``studies.adaptation`` computes them)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd

from ..report import format_num, plot_lines, write_table
from ..report.labels import paper_name

__all__ = ["sections_of"]

#: The rows' order: learned, then rules, then the two fixed strategies.
ORDER = ("spec_", "generalist", "privileged", "blind", "rule_at_", "rule_mix", "switched_rule",
         "never", "always")


def _rank(policy: str) -> int:
    return next((i for i, p in enumerate(ORDER) if policy.startswith(p)), len(ORDER))


def _label(policy: str) -> str:
    return policy if policy.startswith(("spec_", "rule_")) or policy in (
        "generalist", "privileged", "blind") else paper_name(policy)


def _ci(x: float, lo: float, hi: float, scale: float = 1.0, decimals: int = 3) -> str:
    return (f"{format_num(x, scale=scale, decimals=decimals)} "
            f"[{format_num(lo, scale=scale, decimals=decimals)}, "
            f"{format_num(hi, scale=scale, decimals=decimals)}]")


def performance_shown(perf: pd.DataFrame, conds: list[str]) -> pd.DataFrame:
    """One row per policy: return and TSR with their intervals, per condition, and the
    oracle's own row marked in each condition."""
    rows = []
    for pol in sorted(perf["policy"].unique(), key=lambda p: (_rank(p), p)):
        row = {"policy": _label(pol)}
        for c in conds:
            r = perf[(perf["policy"] == pol) & (perf["condition"] == c)].iloc[0]
            mark = " (oracle)" if pol == f"rule_at_{c}" else ""
            row[f"return {c}"] = _ci(r["return_"], r["return_lo"], r["return_hi"]) + mark
            row[f"TSR {c} (%)"] = _ci(r["tsr"], r["tsr_lo"], r["tsr_hi"], 100, 1)
        rows.append(row)
    return pd.DataFrame(rows)


def oracle_check(perf: pd.DataFrame, conds: list[str]) -> pd.DataFrame:
    """Per condition: the oracle's test return and the best rule's on test; the oracle is
    best within noise when the best rule's mean is inside the oracle's interval or below."""
    rows = []
    rules = perf[perf["policy"].str.startswith(("rule_", "switched_rule"))]
    for c in conds:
        g = rules[rules["condition"] == c].set_index("policy")
        o = g.loc[f"rule_at_{c}"]
        best = g["return_"].idxmax()
        rows.append(dict(condition=c, oracle_return=o["return_"], oracle_hi=o["return_hi"],
                         best_rule=best, best_return=g.loc[best, "return_"],
                         within_noise=bool(g.loc[best, "return_"] <= o["return_hi"])))
    return pd.DataFrame(rows)


def think_shown(think: pd.DataFrame, conds: list[str]) -> pd.DataFrame:
    wide = think.pivot_table(index=["policy", "stage"], columns="condition", values="p_think")
    wide = wide.reindex(columns=[c for c in conds if c in wide.columns]).reset_index()
    wide = wide.iloc[sorted(range(len(wide)), key=lambda i: (_rank(wide["policy"].iloc[i]),
                                                              wide["policy"].iloc[i]))]
    out = pd.DataFrame({"policy": wide["policy"].map(_label), "stage": wide["stage"]})
    for c in conds:
        if c in wide:
            out[f"P(think) {c}"] = wide[c].map(lambda v: format_num(v, decimals=2))
    return out


def intervention_shown(iv: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Per policy, direction and stage: P(think) on the true and the fed features (mean over
    training seeds, with the spread of the move over them)."""
    g = iv.groupby(["policy", "play", "fed", "stage"], sort=False)
    agg = g.agg(decisions=("decisions", "sum"), p_think=("p_think", "mean"),
                p_think_fed=("p_think_fed", "mean"), move=("move", "mean"),
                move_min=("move", "min"), move_max=("move", "max"),
                think=("think", "mean"), think_fed=("think_fed", "mean"),
                factor=("factor", "first")).reset_index()
    shown = pd.DataFrame({
        "policy": agg["policy"], "plays": agg["play"], "fed the latency of": agg["fed"],
        "stage": agg["stage"], "decisions": agg["decisions"],
        "P(think) true": agg["p_think"].map(lambda v: format_num(v, decimals=3)),
        "P(think) fed": agg["p_think_fed"].map(lambda v: format_num(v, decimals=3)),
        "move [min, max over seeds]": [
            _ci(m, lo, hi) for m, lo, hi in zip(agg["move"], agg["move_min"], agg["move_max"],
                                                strict=True)],
        "thinks (true -> fed)": [f"{format_num(a, decimals=2)} -> {format_num(b, decimals=2)}"
                                 for a, b in zip(agg["think"], agg["think_fed"], strict=True)]})
    return agg, shown


def verdict_shown(verdicts: list[dict[str, Any]]) -> pd.DataFrame:
    def f(v: Any) -> str:
        return "n/a" if v is None else format_num(v, decimals=3, signed=True)

    return pd.DataFrame([{
        "policy": v["policy"], "verdict": f"**{v['verdict']}**", "stage": v["stage"],
        "return regret low / high": f"{f(v['return_regret_low'])} / {f(v['return_regret_high'])}",
        "TSR regret low / high (pp)": (f"{format_num(100 * v['tsr_regret_low'], signed=True)} / "
                                       f"{format_num(100 * v['tsr_regret_high'], signed=True)}"),
        "P(think) fall: specialists / it": (f"{f(v['specialists_fall'])} / "
                                            f"{f(v['generalist_fall'])}"),
        "intervention move": f(v["move"]),
        "(1) close / (2) follows / (3) reads": f"{v['close']} / {v['follows']} / {v['reads']}",
    } for v in verdicts])


def _figures(perf: pd.DataFrame, name: str, out: Path) -> list[tuple[str, str]]:
    df = perf.assign(inflation=perf["condition"].str.lstrip("x").astype(float),
                     policy_name=perf["policy"].map(_label))
    df = df[~df["policy"].isin(["never", "always"])]
    figs = []
    for col, ylabel, scale in (("return_", "mean test return", 1.0), ("tsr", "TSR (%)", 100.0)):
        fn = f"{name}_adaptation_{col.rstrip('_')}.png"
        plot_lines(df, "inflation", col, "policy_name", out / fn, "LLM latency inflation (x)",
                   ylabel, yscale=scale, hue_label="policy",
                   title=f"{name}: {ylabel} per inflation, same test episodes")
        figs.append((fn, f"{name}: {ylabel} against the latency inflation, one line per policy"))
    return figs


def sections_of(res: dict[str, Any], out: Path) -> tuple[list[str], list[tuple[str, str]]]:
    """The report's sections and figures of one scenario's experiment (``run_one``)."""
    scn, perf, conds = res["scenario"], res["perf"], [f"x{f:g}" for f in res["factors"]]
    name = scn.name
    n_seeds = int(perf["n_train_seeds"].max())
    sec = [write_table(
        perf, out, f"{name}_performance", shown=performance_shown(perf, conds),
        title=f"{name}: mean test return and TSR per inflation",
        legend=(f"Mean [95% interval] over the same {scn.evaluation.seeds} x "
                f"{scn.evaluation.episodes} test episodes per condition; learned rows pool "
                f"{n_seeds} training seed(s), their intervals crossed (training seeds, then "
                "episodes, resampled). `rule_at_<c>`: every stage table tuned on the validation "
                "seeds of condition c (the oracle there); `rule_mix`, `switched_rule`: tuned on "
                "the mix. Tables: " + "; ".join(
                    f"{k}: {', '.join(f'{s}={a}' for s, a in v.items())}"
                    for k, v in ((f"x{f:g}", t) for f, t in res["tables"].items()))))]
    chk = oracle_check(perf, conds)
    shown = chk.assign(**{c: chk[c].map(lambda v: format_num(v, decimals=3))
                          for c in ("oracle_return", "oracle_hi", "best_return")})
    sec.append(write_table(chk, out, f"{name}_oracle_check", shown=shown,
                           title=f"{name}: is the oracle best "
                           "on test?", legend="Best rule on test beside the oracle; "
                           "`within_noise`: its mean is at most the oracle's upper bound."))
    sec.append(write_table(res["think"], out, f"{name}_think_by_stage",
                           shown=think_shown(res["think"], conds),
                           title=f"{name}: P(think) per stage",
                           legend="Share of the decisions at each stage that THINK, mean over "
                                  "training seeds (exact replays of the first test episodes)."))
    agg, shown = intervention_shown(res["iv"])
    sec.append(write_table(agg, out, f"{name}_intervention", shown=shown,
                           title=f"{name}: the intervention on the latency features",
                           legend="Playing one world fed the other's latency features (scaled "
                                  "by the ratio of mean service times; a privileged policy also "
                                  "its inflation); move: P(think) fed minus true at the same "
                                  "decisions, mean over training seeds [min, max]."))
    v = pd.DataFrame(res["verdicts"])
    sec.append(write_table(v, out, f"{name}_verdict", shown=verdict_shown(res["verdicts"]),
                           title=f"{name}: the pre-registered verdict",
                           legend="Criteria: docs/results-adaptation.md (computed by "
                                  "rarrl_des/studies/adaptation_verdict.py). The criteria are "
                                  "the generalist's; privileged and blind judged alike."))
    return sec, _figures(perf, name, out)
