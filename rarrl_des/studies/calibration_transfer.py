"""Calibration and transfer (paper appendix "Calibration and Distribution Shift Analysis").

Three worlds of the same task (same executor, reward and observation):

- **A, abstract** (default ``scenarios/studies/calibration_abstract.yaml``): reasoning cost in
  abstract units at an uncalibrated 40 tokens per unit, a 50-100 unit budget and a guessed LLM
  latency. This is the mis-specified model a policy is first trained on.
- **C, calibrated**: A with its cost model rescaled to runtime measurements, no other change:
  the LLM latency becomes a lognormal with the measured mean and standard deviation
  (``--latency-mean``, ``--latency-std``; default the paper's 0.82 s and 0.27 s); cost units
  are mapped linearly to tokens, ``tokens_per_unit = measured tokens per 512-token call
  (default 380) / mean units of a level-2 call``, so that a call costs what it costs at
  runtime, and the episode budget becomes the runtime world's, in tokens; so the expected
  per-episode budget matches the runtime statistics.
- **R, runtime** (default ``scenarios/runtime_delivery.yaml``): the calibrated wall-clock world
  (token model with prompts and capped completions, lognormal latency fitted to mean and p95).

RARRL is trained once in each world (``rarrl_abstract``, ``rarrl_calibrated``,
``rarrl_runtime``: the last is the runtime table's policy, from the same cache) and every
policy is evaluated in every world without fine-tuning (``checkpoint:`` entries; the
observation is the same in all three). The baselines' parameters are tuned once, in A, on
validation seeds, and deployed unchanged in C and R.

Reported: the transfer gap ``TSR_model - TSR_R`` of each policy for model A (before
calibration) and C (after), the token-prediction error ``|tokens_model - tokens_R| / tokens_R``
before and after, and the runtime TSR of the three RARRL policies (the cost of training on a
mis-specified model).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..metrics import per_seed
from ..report import format_num, format_pm, write_table
from ..report.figures.style import label_bars, new_grid, save
from ..report.labels import SAMPLED, base_label, paper_name
from ..rl.cache import checkpoint_for, ensure_trained, train_seeds_of
from ..scenario import Scenario, load_scenario
from ..sim.tokens import DEFAULT_UNIT_RANGES
from . import study as S

ABSTRACT = S.SCENARIOS / "studies" / "calibration_abstract.yaml"
RUNTIME = S.SCENARIOS / "runtime_delivery.yaml"
#: The paper's appendix measurements (300 GPT-4o-mini calls in ALFRED).
LATENCY_MEAN, LATENCY_STD, TOKENS_PER_CALL = 0.82, 0.27, 380.0
RARRL = ["rarrl_abstract", "rarrl_calibrated", "rarrl_runtime"]
WORLDS = {"A": "abstract (before calibration)", "C": "calibrated", "R": "runtime"}
#: The paper's appendix: gap below 3 points after calibration; token error 11.3% -> 4.6%.
PAPER = {"gap_after_pp": 3.0, "tok_err_before": 11.3, "tok_err_after": 4.6}


def calibrate(abstract: Scenario, runtime: Scenario, mean_s: float, std_s: float,
              tokens_per_call: float) -> tuple[Scenario, dict[str, Any]]:
    """World C: A's cost model rescaled to the measurements (see the module docstring)."""
    ranges = abstract.llm.tokens.unit_ranges or DEFAULT_UNIT_RANGES
    lvl2 = {int(k): v for k, v in ranges.items()}[512]
    mean_units = float(np.mean([(lo + hi) / 2 for lo, hi in (tuple(v) for v in lvl2.values())]))
    tpu = tokens_per_call / mean_units
    budget = runtime.budget.model_dump(mode="json")["tokens"]

    def fn(d: dict) -> None:
        d["name"] = "calibration_calibrated"
        d["description"] = (f"{abstract.name} calibrated: lognormal LLM latency with mean {mean_s:g} s "
                            f"and std {std_s:g} s; {tpu:.2f} tokens per unit ({tokens_per_call:g} "
                            f"tokens per level-2 call of {mean_units:g} units on average); the runtime "
                            f"budget of {budget} tokens.")
        d["llm"]["latency"] = {"dist": "lognormal", "mean_s": mean_s, "std_s": std_s}
        d["llm"]["tokens"]["tokens_per_unit"] = tpu
        d["budget"]["tokens"] = budget

    return S.modify(abstract, fn), {"tokens_per_unit": tpu, "mean_units_level2": mean_units,
                                    "budget_tokens": budget}


def measured(opts: S.StudyOpts) -> dict[str, float]:
    """The runtime measurements world C is calibrated to (options, else the paper's)."""
    x = opts.extra
    return {"latency_mean": x.get("latency_mean") or LATENCY_MEAN,
            "latency_std": x.get("latency_std") or LATENCY_STD,
            "tokens_per_call": x.get("tokens_per_call") or TOKENS_PER_CALL}


def worlds(opts: S.StudyOpts) -> tuple[dict[str, Scenario], dict[str, Any]]:
    A = load_scenario(opts.extra.get("abstract") or ABSTRACT)
    # R at its nominal condition only: the transfer is between worlds, not providers
    R = S.modify(load_scenario(opts.extra.get("runtime") or RUNTIME),
                 lambda d: d.update(conditions=[]))
    m = measured(opts)
    Cw, info = calibrate(A, R, m["latency_mean"], m["latency_std"], m["tokens_per_call"])
    return {"A": A, "C": Cw, "R": R}, info


def _trainer(scn: Scenario, label: str, opts: S.StudyOpts) -> Scenario:
    """``scn`` with one learned policy, RARRL, to train on its world."""
    scn = S.set_policies(scn, [{"kind": "ppo", "name": label}])
    return S.prepare(scn, opts)


def plan(opts: S.StudyOpts) -> list[Scenario]:
    w, _ = worlds(opts)
    return [_trainer(w[k], lab, opts) for k, lab in zip("ACR", RARRL, strict=True)]


def _checkpoints(opts: S.StudyOpts) -> dict[str, list[str]]:
    """Train (or find) the three RARRL policies; by label, their checkpoints, one per training
    seed."""
    trainers = plan(opts)
    S.pretrain(trainers, workers=opts.workers, log=opts.say)
    ckpt = {}
    for tr in trainers:
        ensure_trained(tr)
        p = tr.policies[0]
        ckpt[p.label] = [str(checkpoint_for(p, tr, train_seed=s).resolve())
                         for s in train_seeds_of(p)]
    return ckpt


def evaluate_worlds(w: dict[str, Scenario], ckpt: dict[str, list[str]], opts: S.StudyOpts
                    ) -> tuple[list[Scenario], dict[str, S.Results]]:
    """Every policy in A, C and R on the same test episodes (baselines tuned in A only)."""
    base_policies = [p.model_dump(mode="json") for p in w["A"].policies if not p.is_learned]
    learned = [{"kind": "ppo", "name": lab + suffix, "checkpoint": ckpt[lab],
                "train_seed": opts.train_seed, "deterministic": not suffix}
               for suffix in ("", SAMPLED) for lab in RARRL]
    runs, res = [], {}
    tuned: dict[str, dict] = {}
    ev = w["A"].evaluation.model_dump(mode="json")
    for key in "ACR":
        pols = []
        for p in base_policies:
            p = dict(p)
            for k, v in tuned.get(p.get("name") or p["kind"], {}).items():
                p[k] = v  # deploy the parameters tuned in A unchanged
            pols.append(p)
        scn = S.set_policies(w[key], pols + learned, reference=None)

        def fn(d: dict, key: str = key) -> None:
            d["name"] = f"transfer_{key}_{w[key].name}"
            d["evaluation"] = {**ev, "reference": None}  # the same test episodes in every world

        scn = S.prepare(S.modify(scn, fn), opts)
        res[key] = S.run(scn, opts)
        runs.append(scn)
        if key == "A":
            tuned = res[key].tuned
    return runs, res


# -- tables and figure ---------------------------------------------------------------------


def transfer_table(res: dict[str, S.Results]) -> pd.DataFrame:
    """One row per policy: its TSR, tokens and RI in each world, gaps and token errors."""
    per = {k: per_seed(res[k].episodes).set_index("policy") for k in "ACR"}
    rows = []
    for pol in per["R"].index:
        row = {"policy": pol, "params": res["A"].summary.set_index("policy")["params"].get(pol, "")}
        for k in "ACR":
            row[f"tsr_{k}"], row[f"tsr_{k}_std"] = per[k].loc[pol, "tsr"], per[k].loc[pol, "tsr_std"]
            row[f"tokens_{k}"] = per[k].loc[pol, "tokens"]
            row[f"ri_{k}"] = per[k].loc[pol, "ri"]
        for k in "AC":
            row[f"gap_{k}"] = row[f"tsr_{k}"] - row["tsr_R"]
            row[f"tok_err_{k}"] = (abs(row[f"tokens_{k}"] - row["tokens_R"]) / row["tokens_R"]
                                   if row["tokens_R"] > 0 else np.nan)
        rows.append(row)
    return pd.DataFrame(rows)


def write_transfer(df: pd.DataFrame, ev: Any, out: Path) -> str:
    shown = pd.DataFrame([{
        "Policy": paper_name(r["policy"]) + (f" ({r['params']})" if r["params"] else ""),
        "TSR A (%)": format_pm(r["tsr_A"], r["tsr_A_std"], scale=100),
        "TSR C (%)": format_pm(r["tsr_C"], r["tsr_C_std"], scale=100),
        "TSR R (%)": format_pm(r["tsr_R"], r["tsr_R_std"], scale=100),
        "gap A−R (pp)": format_num(r["gap_A"], scale=100, signed=True),
        "gap C−R (pp)": format_num(r["gap_C"], scale=100, signed=True),
        "Tok A / C / R": f"{format_num(r['tokens_A'], decimals=0)} / {format_num(r['tokens_C'], decimals=0)} / "
                         f"{format_num(r['tokens_R'], decimals=0)}",
        "token error A (%)": format_num(r["tok_err_A"], scale=100),
        "token error C (%)": format_num(r["tok_err_C"], scale=100),
    } for _, r in df.iterrows()])
    return write_table(
        df, out, "calibration_transfer", shown=shown,
        title="Transfer: every policy in the abstract (A), calibrated (C) and runtime (R) worlds",
        legend=(f"TSR ± std over {ev.seeds} test seeds x {ev.episodes} episodes. Gap: TSR in the "
                "model world minus TSR at runtime (how far the model's prediction is off). Token "
                "error: |tokens in the model world − tokens at runtime| / tokens at runtime. Baseline "
                "parameters tuned in A and deployed unchanged. rarrl_X: RARRL trained in world X, "
                "its training seeds pooled (no fine-tuning anywhere)."))


def summary_numbers(df: pd.DataFrame, A: Scenario, info: dict[str, Any]) -> dict[str, Any]:
    """Averaged over the policies that think, and the RARRL policies at runtime."""
    thinking = df[df["tokens_R"] > 0]
    summ = {
        "tokens_per_unit_A": float(A.llm.tokens.tokens_per_unit),
        "tokens_per_unit_C": info["tokens_per_unit"],
        "budget_A": A.budget.model_dump(mode="json")["tokens"],
        "budget_C": info["budget_tokens"],
        "mean_abs_gap_A_pp": float(100 * df["gap_A"].abs().mean()),
        "mean_abs_gap_C_pp": float(100 * df["gap_C"].abs().mean()),
        "mean_token_error_A_pct": float(100 * thinking["tok_err_A"].mean()),
        "mean_token_error_C_pct": float(100 * thinking["tok_err_C"].mean()),
    }
    for lab in RARRL + [x + SAMPLED for x in RARRL]:
        summ[f"{lab}_tsr_R"] = float(df[df["policy"] == lab].iloc[0]["tsr_R"])
    return summ


def _summary_shown(df: pd.DataFrame) -> pd.DataFrame:
    own = {"rarrl_abstract": "A", "rarrl_calibrated": "C"}
    srows = []
    for lab, k in [(lab + sfx, k) for sfx in ("", SAMPLED) for lab, k in own.items()]:
        r = df[df["policy"] == lab].iloc[0]
        native = base_label(lab).replace("abstract", "runtime").replace("calibrated", "runtime") + (
            SAMPLED if lab.endswith(SAMPLED) else "")
        srows.append({
            "policy": lab, "trained in": WORLDS[k],
            "TSR in its training world (%)": format_pm(r[f"tsr_{k}"], r[f"tsr_{k}_std"], scale=100),
            "TSR at runtime (%)": format_pm(r["tsr_R"], r["tsr_R_std"], scale=100),
            "transfer gap (pp)": format_num(r[f"gap_{k}"], scale=100, signed=True),
            "token prediction error (%)": format_num(r[f"tok_err_{k}"], scale=100),
            "runtime TSR vs rarrl_runtime, same evaluation (pp)": format_num(
                r["tsr_R"] - df[df["policy"] == native].iloc[0]["tsr_R"], scale=100, signed=True),
        })
    return pd.DataFrame(srows)


def write_summary(df: pd.DataFrame, A: Scenario, info: dict[str, Any], m: dict[str, float],
                  out: Path) -> str:
    """``calibration_summary`` (before and after calibration) and ``calibration.json``."""
    summ = summary_numbers(df, A, info)
    block = write_table(
        pd.DataFrame([summ]), out, "calibration_summary", shown=_summary_shown(df),
        title="Before (trained in A) and after (trained in C) calibration",
        legend=(f"World C: {info['tokens_per_unit']:.2f} tokens per unit (A: "
                f"{A.llm.tokens.tokens_per_unit:g}), budget {info['budget_tokens']} tokens "
                f"(A: {summ['budget_A']}), lognormal latency mean "
                f"{m['latency_mean']:g} s, std {m['latency_std']:g} s. Over all policies that think, "
                f"the token prediction error is {summ['mean_token_error_A_pct']:.1f}% in A and "
                f"{summ['mean_token_error_C_pct']:.1f}% in C; the mean |TSR gap| is "
                f"{summ['mean_abs_gap_A_pp']:.1f} pp in A and {summ['mean_abs_gap_C_pp']:.1f} pp in C. "
                f"Paper: gap < {PAPER['gap_after_pp']:g} pp after calibration; token error "
                f"{PAPER['tok_err_before']}% → {PAPER['tok_err_after']}%."))
    S.write_json(out / "calibration.json", {**summ, **info})
    return block


def figure(df: pd.DataFrame, path: Path) -> None:
    """TSR and tokens of each policy in A, C and R."""
    fig, axes = new_grid(12.0, 4.6, ncols=2)
    x = np.arange(len(df))
    wdt = 0.27
    cols = {"A": "#c7c7c7", "C": "#9ecae1", "R": "#3182bd"}
    for j, k in enumerate("ACR"):
        axes[0][0].bar(x - wdt + j * wdt, 100 * df[f"tsr_{k}"], width=wdt * 0.95,
                       yerr=100 * df[f"tsr_{k}_std"], capsize=2, color=cols[k], edgecolor="black",
                       linewidth=0.5, label=f"{k}: {WORLDS[k]}")
        axes[0][1].bar(x - wdt + j * wdt, df[f"tokens_{k}"], width=wdt * 0.95, color=cols[k],
                       edgecolor="black", linewidth=0.5, label=f"{k}: {WORLDS[k]}")
    for ax, lab in ((axes[0][0], "TSR (%)"), (axes[0][1], "tokens per episode")):
        ax.set_ylabel(lab)
        label_bars(ax, x, [paper_name(p) for p in df["policy"]], "policy", "world", 7.5,
                   rotation=25, ha="right")
    axes[0][0].set_title("TSR per world (error bars: std over seeds)", fontsize=10)
    axes[0][1].set_title("tokens per episode per world", fontsize=10)
    save(fig, path)


#: The study's own options, as flags of its command line.
FLAGS = {"--abstract": "abstract", "--runtime": "runtime", "--latency-mean": "latency_mean",
         "--latency-std": "latency_std", "--tokens-per-call": "tokens_per_call"}


def run(opts: S.StudyOpts) -> Path:
    t0 = time.perf_counter()
    out = opts.out
    w, info = worlds(opts)
    ckpt = _checkpoints(opts)
    runs, res = evaluate_worlds(w, ckpt, opts)
    m = measured(opts)
    df = transfer_table(res)
    sections = [write_transfer(df, runs[0].evaluation, out),
                write_summary(df, w["A"], info, m, out)]
    fn = "calibration_transfer.png"
    figure(df, out / fn)
    cmd = S.command_line("calibration_transfer.py", opts, (), FLAGS)
    return S.write_study_report(
        out, "Calibration and transfer", "Paper appendix \"Calibration and Distribution Shift "
        "Analysis\": a policy trained on an abstract cost model, before and after calibrating the "
        "model to runtime measurements, deployed without fine-tuning in the wall-clock world.",
        cmd, sections, [(fn, "TSR and tokens of every policy in the abstract, calibrated and runtime worlds")],
        runs, t0=t0,
        notes=[f"Calibrated world C: {info['tokens_per_unit']:.3f} tokens per unit "
               f"(= {m['tokens_per_call']:g} tokens per 512-token call / "
               f"{info['mean_units_level2']:g} units per level-2 call), budget {info['budget_tokens']} "
               "tokens (the runtime world's), lognormal latency from the measured mean and std.",
               "RARRL checkpoints (one per training seed): " + "; ".join(
                   f"{k}: " + ", ".join(f"`{f}`" for f in v) for k, v in ckpt.items())])
