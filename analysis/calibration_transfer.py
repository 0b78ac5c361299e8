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

    python analysis/calibration_transfer.py [--abstract A.yaml] [--runtime R.yaml]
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

ABSTRACT = C.SCENARIOS / "studies" / "calibration_abstract.yaml"
RUNTIME = C.SCENARIOS / "runtime_delivery.yaml"
#: The paper's appendix measurements (300 GPT-4o-mini calls in ALFRED).
LATENCY_MEAN, LATENCY_STD, TOKENS_PER_CALL = 0.82, 0.27, 380.0
RARRL = ["rarrl_abstract", "rarrl_calibrated", "rarrl_runtime"]
WORLDS = {"A": "abstract (before calibration)", "C": "calibrated", "R": "runtime"}
#: The paper's appendix: gap below 3 points after calibration; token error 11.3% -> 4.6%.
PAPER = {"gap_after_pp": 3.0, "tok_err_before": 11.3, "tok_err_after": 4.6}


def calibrate(abstract, runtime, mean_s: float, std_s: float, tokens_per_call: float):
    """World C: A's cost model rescaled to the measurements (see the module docstring)."""
    from rarrl_des.sim.tokens import DEFAULT_UNIT_RANGES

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

    return C.modify(abstract, fn), {"tokens_per_unit": tpu, "mean_units_level2": mean_units,
                                    "budget_tokens": budget}


def _trainer(scn, label: str, opts: C.StudyOpts):
    """``scn`` with one learned policy, RARRL, to train on its world."""
    scn = C.set_policies(scn, [{"kind": "ppo", "name": label}])
    return C.prepare(scn, opts)


def worlds(opts: C.StudyOpts):
    A = C.load(opts.extra.get("abstract") or ABSTRACT)
    R = C.load(opts.extra.get("runtime") or RUNTIME)
    Cw, info = calibrate(A, R, opts.extra.get("latency_mean") or LATENCY_MEAN,
                         opts.extra.get("latency_std") or LATENCY_STD,
                         opts.extra.get("tokens_per_call") or TOKENS_PER_CALL)
    return {"A": A, "C": Cw, "R": R}, info


def plan(opts: C.StudyOpts) -> list:
    w, _ = worlds(opts)
    return [_trainer(w[k], lab, opts) for k, lab in zip("ACR", RARRL, strict=True)]


def run(opts: C.StudyOpts) -> Path:
    t0 = time.perf_counter()
    out = opts.out
    w, info = worlds(opts)
    from rarrl_des.rl.cache import checkpoint_for, ensure_trained

    trainers = [_trainer(w[k], lab, opts) for k, lab in zip("ACR", RARRL, strict=True)]
    C.pretrain(trainers, workers=opts.workers, log=opts.say)
    ckpt = {}
    for tr in trainers:
        ensure_trained(tr)
        ckpt[tr.policies[0].label] = str(checkpoint_for(tr.policies[0], tr).resolve())

    base_policies = [p.model_dump(mode="json") for p in w["A"].policies if not p.is_learned]
    learned = [{"kind": "ppo", "name": lab + suffix, "checkpoint": ckpt[lab], "deterministic": not suffix}
               for suffix in ("", C.SAMPLED) for lab in RARRL]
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
        scn = C.set_policies(w[key], pols + learned, reference=None)

        def fn(d: dict, key: str = key) -> None:
            d["name"] = f"transfer_{key}_{w[key].name}"
            d["evaluation"] = {**ev, "reference": None}  # the same test episodes in every world

        scn = C.modify(scn, fn)
        scn = C.prepare(scn, opts)
        rel = f"runs/{scn.name}"
        r = C.run(scn, out / rel, opts)
        runs.append((rel, scn))
        res[key] = r
        if key == "A":
            tuned = r.tuned
    per = {k: C.per_seed(res[k].episodes).set_index("policy") for k in "ACR"}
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
    df = pd.DataFrame(rows)
    shown = []
    for _, r in df.iterrows():
        shown.append({
            "Policy": C.paper_name(r["policy"]) + (f" ({r['params']})" if r["params"] else ""),
            "TSR A (%)": C.pm(r["tsr_A"], r["tsr_A_std"], scale=100),
            "TSR C (%)": C.pm(r["tsr_C"], r["tsr_C_std"], scale=100),
            "TSR R (%)": C.pm(r["tsr_R"], r["tsr_R_std"], scale=100),
            "gap A−R (pp)": C.num(r["gap_A"], scale=100, signed=True),
            "gap C−R (pp)": C.num(r["gap_C"], scale=100, signed=True),
            "Tok A / C / R": f"{C.num(r['tokens_A'], decimals=0)} / {C.num(r['tokens_C'], decimals=0)} / "
                             f"{C.num(r['tokens_R'], decimals=0)}",
            "token error A (%)": C.num(r["tok_err_A"], scale=100),
            "token error C (%)": C.num(r["tok_err_C"], scale=100),
        })
    n = runs[0][1].evaluation
    sections = [C.write_table(
        df, out, "calibration_transfer", shown=pd.DataFrame(shown),
        title="Transfer: every policy in the abstract (A), calibrated (C) and runtime (R) worlds",
        legend=(f"TSR ± std over {n.seeds} test seeds x {n.episodes} episodes. Gap: TSR in the "
                "model world minus TSR at runtime (how far the model's prediction is off). Token "
                "error: |tokens in the model world − tokens at runtime| / tokens at runtime. Baseline "
                "parameters tuned in A and deployed unchanged. rarrl_X: RARRL trained in world X "
                "(no fine-tuning anywhere).") )]
    # Summary: averaged over the policies that think, and the RARRL policies at runtime.
    thinking = df[df["tokens_R"] > 0]
    summ = {
        "tokens_per_unit_A": float(w["A"].llm.tokens.tokens_per_unit),
        "tokens_per_unit_C": info["tokens_per_unit"],
        "budget_A": w["A"].budget.model_dump(mode="json")["tokens"],
        "budget_C": info["budget_tokens"],
        "mean_abs_gap_A_pp": float(100 * df["gap_A"].abs().mean()),
        "mean_abs_gap_C_pp": float(100 * df["gap_C"].abs().mean()),
        "mean_token_error_A_pct": float(100 * thinking["tok_err_A"].mean()),
        "mean_token_error_C_pct": float(100 * thinking["tok_err_C"].mean()),
    }
    for lab in RARRL + [x + C.SAMPLED for x in RARRL]:
        r = df[df["policy"] == lab].iloc[0]
        summ[f"{lab}_tsr_R"] = float(r["tsr_R"])
    own = {"rarrl_abstract": "A", "rarrl_calibrated": "C"}
    srows = []
    for lab, k in [(lab + sfx, k) for sfx in ("", C.SAMPLED) for lab, k in own.items()]:
        r = df[df["policy"] == lab].iloc[0]
        native = C.base_label(lab).replace("abstract", "runtime").replace("calibrated", "runtime") + (
            C.SAMPLED if lab.endswith(C.SAMPLED) else "")
        srows.append({
            "policy": lab, "trained in": WORLDS[k],
            "TSR in its training world (%)": C.pm(r[f"tsr_{k}"], r[f"tsr_{k}_std"], scale=100),
            "TSR at runtime (%)": C.pm(r["tsr_R"], r["tsr_R_std"], scale=100),
            "transfer gap (pp)": C.num(r[f"gap_{k}"], scale=100, signed=True),
            "token prediction error (%)": C.num(r[f"tok_err_{k}"], scale=100),
            "runtime TSR vs rarrl_runtime, same evaluation (pp)": C.num(
                r["tsr_R"] - df[df["policy"] == native].iloc[0]["tsr_R"], scale=100, signed=True),
        })
    sections.append(C.write_table(
        pd.DataFrame([summ]), out, "calibration_summary", shown=pd.DataFrame(srows),
        title="Before (trained in A) and after (trained in C) calibration",
        legend=(f"World C: {info['tokens_per_unit']:.2f} tokens per unit (A: "
                f"{w['A'].llm.tokens.tokens_per_unit:g}), budget {info['budget_tokens']} tokens "
                f"(A: {summ['budget_A']}), lognormal latency mean "
                f"{opts.extra.get('latency_mean') or LATENCY_MEAN:g} s, std "
                f"{opts.extra.get('latency_std') or LATENCY_STD:g} s. Over all policies that think, "
                f"the token prediction error is {summ['mean_token_error_A_pct']:.1f}% in A and "
                f"{summ['mean_token_error_C_pct']:.1f}% in C; the mean |TSR gap| is "
                f"{summ['mean_abs_gap_A_pp']:.1f} pp in A and {summ['mean_abs_gap_C_pp']:.1f} pp in C. "
                f"Paper: gap < {PAPER['gap_after_pp']:g} pp after calibration; token error "
                f"{PAPER['tok_err_before']}% → {PAPER['tok_err_after']}%.")))
    C.write_json(out / "calibration.json", {**summ, **info})

    # Figure: TSR of each policy in A, C, R; and tokens.
    fig, axes = C.new_figure(12.0, 4.6, ncols=2)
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
        ax.set_xticks(x)
        ax.set_xticklabels([C.paper_name(p) for p in df["policy"]], rotation=25, ha="right", fontsize=8)
        ax.set_ylabel(lab)
        ax.set_xlabel("policy")
        ax.grid(axis="y", alpha=0.3)
        ax.legend(title="world", fontsize=7.5, title_fontsize=8)
    axes[0][0].set_title("TSR per world (error bars: std over seeds)", fontsize=10)
    axes[0][1].set_title("tokens per episode per world", fontsize=10)
    fn = "calibration_transfer.png"
    C.save_figure(fig, out / fn)
    extra = []
    for flag, key in (("--abstract", "abstract"), ("--runtime", "runtime")):
        if opts.extra.get(key):
            extra += [flag, str(C._rel(opts.extra[key]))]
    for flag, key in (("--latency-mean", "latency_mean"), ("--latency-std", "latency_std"),
                      ("--tokens-per-call", "tokens_per_call")):
        if opts.extra.get(key):
            extra += [flag, f"{opts.extra[key]:g}"]
    cmd = C.command_line("calibration_transfer.py", opts, (), extra)
    C.write_study_report(
        out, "Calibration and transfer", "Paper appendix \"Calibration and Distribution Shift "
        "Analysis\": a policy trained on an abstract cost model, before and after calibrating the "
        "model to runtime measurements, deployed without fine-tuning in the wall-clock world.",
        cmd, sections, [(fn, "TSR and tokens of every policy in the abstract, calibrated and runtime worlds")],
        runs, elapsed_s=C.elapsed(t0),
        notes=[f"Calibrated world C: {info['tokens_per_unit']:.3f} tokens per unit "
               f"(= {opts.extra.get('tokens_per_call') or TOKENS_PER_CALL:g} tokens per 512-token call / "
               f"{info['mean_units_level2']:g} units per level-2 call), budget {info['budget_tokens']} "
               "tokens (the runtime world's), lognormal latency from the measured mean and std.",
               "RARRL checkpoints: " + "; ".join(f"{k}: `{v}`" for k, v in ckpt.items())])
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    C.add_common_args(ap, None, "runs/calibration_transfer")
    ap.add_argument("--abstract", type=Path, default=None, help=f"world A (default: {C._rel(ABSTRACT)})")
    ap.add_argument("--runtime", type=Path, default=None, help=f"world R (default: {C._rel(RUNTIME)})")
    ap.add_argument("--latency-mean", type=float, default=None, help=f"measured mean latency, s (default {LATENCY_MEAN})")
    ap.add_argument("--latency-std", type=float, default=None, help=f"measured latency std, s (default {LATENCY_STD})")
    ap.add_argument("--tokens-per-call", type=float, default=None,
                    help=f"measured tokens per 512-token call (default {TOKENS_PER_CALL:g})")
    args = ap.parse_args(argv)
    opts = C.opts_from_args(args, abstract=args.abstract, runtime=args.runtime,
                            latency_mean=args.latency_mean, latency_std=args.latency_std,
                            tokens_per_call=args.tokens_per_call)
    run(opts)
    print(opts.out / "report.md")
    return 0


if __name__ == "__main__":
    C.main_guard(main)
