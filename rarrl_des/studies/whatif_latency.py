"""What-if: how much LLM latency can a fleet tolerate? TSR and episode time over the mean LLM
latency (``llm.latency.mean_s``) x endpoint concurrency (``llm.concurrency``) x fleet size
(``fleet.robots``), per policy, as heat maps and a CSV of every cell.

For each fleet size one ``rarrl_des.sweep`` grid (``llm.latency.mean_s`` x ``llm.concurrency``)
is written to ``<out>/sweeps/robots_<n>.yaml`` and run with ``run_sweep`` into
``<out>/sweeps/robots_<n>/`` (resumable: a re-run skips finished cells). Every cell is the base
scenario with ``fleet.robots = n``, the cell's mean latency (the spread kept at the scenario
family's p95/mean ratio: ``llm.latency.p95_s`` and ``std_s`` are cleared) and concurrency,
evaluated on the cell's own test seeds (common random numbers across cells and policies);
tunable baselines are tuned on each cell's validation seeds (what an operator who re-tunes
would get).

RARRL (``ppo``) is trained once per fleet size, on the base scenario's own latency and
concurrency (train seeds), and the same checkpoint is *deployed* in every cell of that size:
the heat maps show how a policy trained at one operating point degrades away from it.
``--no-ppo`` leaves it out.

Outputs, in ``--out`` (default ``runs/whatif_latency``)::

    whatif_latency.csv            every cell x policy: swept values + the run summary
    tolerance.csv / .md           per fleet size, concurrency and policy: TSR at the lowest
                                  latency, the largest mean latency at which thinking still pays
                                  (TSR >= No Reasoning's) and up to which TSR stays within 5
                                  points of the policy's TSR at the lowest latency
    heatmaps/tsr__r<n>__<policy>.png, time__r<n>__<policy>.png, gain__r<n>__<policy>.png
    change/tsr_change__r<n>__c<c>.png  who adapts? TSR per mean latency and its change from the
                                  lowest (per fleet size and concurrency)
    report.md                     the question, the command, the seeds, tables and figures
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import pandas as pd
import yaml

from .._io import atomic_write_text
from ..errors import SweepError, UserError
from ..report import format_num, plot_condition_change, plot_heatmap, write_csv, write_table
from ..report.labels import paper_name
from ..rl.cache import ensure_trained
from ..scenario import Scenario, load_scenario, parse_override
from ..sweep import run_sweep
from . import study as S

DEFAULT = S.SCENARIOS / "fleet_contention.yaml"
MEANS = [0.25, 0.5, 0.82, 1.25, 2.0, 3.0]
MEANS_QUICK = [0.4, 0.82, 1.6, 3.2]
CONCURRENCY = [1, 2, 4]
CONCURRENCY_QUICK = [1, 2]
ROBOTS = [2, 4, 8, 16]
ROBOTS_QUICK = [4, 8, 16]
#: The policies of every cell (tunable ones are tuned on each cell's validation seeds).
BASELINES = [
    {"kind": "never"},
    {"kind": "always"},
    {"kind": "fixed", "k": [3, 5]},
    {"kind": "heuristic", "threshold": [0.2, 0.4, 0.6, 0.8]},
]
BASELINES_QUICK = [
    {"kind": "never"},
    {"kind": "always"},
    {"kind": "heuristic", "threshold": [0.2, 0.4, 0.6, 0.8]},
]
#: "within 5 points of its TSR at the lowest latency": the tolerance of the tolerance table.
TOLERANCE_PP = 0.05
GRID = ("mean_latency_s", "concurrency", "mean LLM latency (s)", "endpoint concurrency (slots)")


def _axes(opts: S.StudyOpts) -> tuple[list[float], list[int], list[int]]:
    x = opts.extra
    means = list(x.get("means") or (MEANS_QUICK if opts.quick else MEANS))
    conc = list(x.get("concurrency") or (CONCURRENCY_QUICK if opts.quick else CONCURRENCY))
    robots = list(x.get("robots") or (ROBOTS_QUICK if opts.quick else ROBOTS))
    return [float(m) for m in means], [int(c) for c in conc], [int(r) for r in robots]


def _scenario_path(opts: S.StudyOpts) -> Path:
    paths = S.scenario_paths(opts, [DEFAULT])
    if len(paths) != 1:
        raise UserError("whatif_latency takes one scenario file")
    return Path(paths[0]).resolve()


def training_scenarios(opts: S.StudyOpts) -> dict[int, Scenario]:
    """Per fleet size, the base scenario with only a ``ppo`` entry (what ``plan`` trains)."""
    if opts.extra.get("no_ppo"):
        return {}
    base = load_scenario(_scenario_path(opts))
    steps = S.train_steps(opts)
    ppo: dict[str, object] = {"kind": "ppo", "name": "RARRL", "train_seed": opts.train_seed}
    if steps is not None:
        ppo["train_steps"] = steps
    out = {}
    for n in _axes(opts)[2]:
        scn = S.set_policies(base, [ppo])
        out[n] = S.apply_overrides(scn, list(opts.overrides) + [f"fleet.robots={n}"])
    return out


def plan(opts: S.StudyOpts) -> list[Scenario]:
    return list(training_scenarios(opts).values())


def write_sweep_files(opts: S.StudyOpts, checkpoints: dict[int, Path]) -> dict[int, Path]:
    """One sweep file per fleet size (grid: mean latency x concurrency)."""
    means, conc, robots = _axes(opts)
    base = _scenario_path(opts)
    folder = opts.out / "sweeps"
    folder.mkdir(parents=True, exist_ok=True)
    baselines = BASELINES_QUICK if opts.quick else BASELINES
    paths = {}
    for n in robots:
        pols = [dict(p) for p in baselines]
        if n in checkpoints:
            pols.append({"kind": "ppo", "name": "RARRL", "checkpoint": str(checkpoints[n])})
        sets: dict[str, object] = {
            **dict(parse_override(i) for i in opts.overrides),
            "policies": pols,
            "fleet.robots": n,
            "llm.latency.p95_s": None,  # spread at the paper's p95/mean ratio, whatever the mean
            "llm.latency.std_s": None,
            "evaluation.reference": "never",
            **S.evaluation_size(opts),
        }
        spec = {
            "name": f"whatif_latency_r{n}",
            "description": f"{base.stem} with {n} robots: mean LLM latency x endpoint concurrency",
            "base": str(base),
            "set": sets,
            "grid": {"llm.latency.mean_s": means, "llm.concurrency": conc},
        }
        p = folder / f"robots_{n}.yaml"
        atomic_write_text(p, yaml.safe_dump(spec, sort_keys=False))
        paths[n] = p
    return paths


def _train(opts: S.StudyOpts) -> dict[int, Path]:
    scns = training_scenarios(opts)
    if not scns:
        return {}
    S.pretrain(scns.values(), workers=opts.workers, log=opts.say)
    return {n: ensure_trained(scn)["RARRL"] for n, scn in scns.items()}


def _sweeps(opts: S.StudyOpts, sweep_files: dict[int, Path]) -> pd.DataFrame:
    """Run (or resume) every fleet size's sweep; every cell x policy as one frame."""
    means, conc, _robots = _axes(opts)
    out = opts.out
    backend = opts.extra.get("backend") or ("process" if opts.workers > 1 else "serial")
    frames = []
    for n, path in sweep_files.items():
        opts.say(f"  sweep robots={n}: {len(means)} x {len(conc)} cells -> {S.rel(out / 'sweeps' / path.stem)}")
        kw = dict(backend=backend, workers=opts.workers if backend != "serial" else None,
                  plots=False, log=opts.say, progress=opts.progress)
        try:  # resumable: finished cells of the same sweep are kept
            f = run_sweep(path, out / "sweeps" / path.stem, overwrite=False, **kw)
        except SweepError as e:  # another definition in that folder: replace it
            opts.say(f"  {e}: replacing it")
            f = run_sweep(path, out / "sweeps" / path.stem, overwrite=True, **kw)
        f = f.copy()
        f.insert(0, "robots", n)
        frames.append(f)
    frame = pd.concat(frames, ignore_index=True)
    frame = frame.rename(columns={"llm.latency.mean_s": "mean_latency_s", "llm.concurrency": "concurrency"})
    frame["policy_name"] = frame["policy"].map(paper_name)
    if "fleet.robots" in frame.columns:
        frame = frame.drop(columns=["fleet.robots"])
    return frame


def _heatmaps(frame: pd.DataFrame, robots: list[int], out: Path) -> list[tuple[str, str]]:
    """Per fleet size and policy: TSR, episode time and (but No Reasoning) TSR gain over No
    Reasoning. Adds the ``tsr_gain`` column to ``frame``."""
    (out / "heatmaps").mkdir(exist_ok=True)
    figures: list[tuple[str, str]] = []
    never = frame[frame["policy"] == "never"].set_index(["robots", "mean_latency_s", "concurrency"])["tsr"]
    frame["tsr_gain"] = [r.tsr - never.get((r.robots, r.mean_latency_s, r.concurrency), math.nan)
                         for r in frame.itertuples()]
    for n in robots:
        for pol in dict.fromkeys(frame["policy"]):
            sub = frame[(frame["robots"] == n) & (frame["policy"] == pol)]
            if sub.empty:
                continue
            name, slug = paper_name(pol), pol.lower().replace(" ", "_")
            fn = f"heatmaps/tsr__r{n}__{slug}.png"
            plot_heatmap(sub, *GRID[:2], "tsr", out / fn, *GRID[2:], f"TSR (%): {name}, {n} robots",
                         fmt="{:.0f}", scale=100.0, cbar_label="task success rate (%)")
            figures.append((fn, f"TSR (%) of {name} with {n} robots over mean latency x concurrency"))
            fn = f"heatmaps/time__r{n}__{slug}.png"
            plot_heatmap(sub, *GRID[:2], "time_s", out / fn, *GRID[2:],
                         f"episode time (s): {name}, {n} robots", fmt="{:.1f}", cmap="magma",
                         cbar_label="time per episode (s)")
            figures.append((fn, f"Episode time (s) of {name} with {n} robots"))
            if pol != "never":
                fn = f"heatmaps/gain__r{n}__{slug}.png"
                plot_heatmap(sub, *GRID[:2], "tsr_gain", out / fn, *GRID[2:],
                             f"TSR gain over No Reasoning (pp): {name}, {n} robots",
                             fmt="{:+.0f}", scale=100.0, center=0.0, cmap="RdBu",
                             cbar_label="TSR minus No Reasoning's (pp)")
                figures.append((fn, f"Where thinking pays: TSR of {name} minus No Reasoning's, {n} robots"))
    return figures


def _change_figures(frame: pd.DataFrame, out: Path) -> list[tuple[str, str]]:
    """Who adapts? Per fleet size and concurrency: each policy's TSR at every mean latency and
    its change from the lowest; a sweep keeps no episodes, so the interval is the unpaired one
    over test seeds (``report.figures.change.summary_changes``: conservative)."""
    (out / "change").mkdir(exist_ok=True)
    figures: list[tuple[str, str]] = []
    for (n, c), g in frame.groupby(["robots", "concurrency"], sort=True):
        g = g.sort_values("mean_latency_s", kind="stable")
        fn = f"change/tsr_change__r{n}__c{c}.png"
        plot_condition_change(g.assign(condition=[f"{m:g} s" for m in g["mean_latency_s"]]),
                              None, out / fn, labels=paper_name)
        figures.append((fn, f"Who adapts? {n} robots, {c} slot{'s' if c != 1 else ''}: TSR (%) "
                            "per mean LLM latency (axis not from 0) and its change from the "
                            "lowest latency (95% CI over test seeds, unpaired)"))
    return figures


def _upto(ok: list[float], index: pd.Index) -> float:
    """The largest latency such that every latency up to it qualifies (NaN: not the first)."""
    last = math.nan
    for m in index:
        if m in ok:
            last = m
        else:
            break
    return last


def tolerance_table(frame: pd.DataFrame) -> pd.DataFrame:
    """Per (robots, concurrency, policy): how far the mean latency can grow."""
    rows = []
    for (n, c), g in frame.groupby(["robots", "concurrency"], sort=True):
        never = g[g["policy"] == "never"].set_index("mean_latency_s")["tsr"]
        for pol, gp in g.groupby("policy", sort=False):
            s = gp.set_index("mean_latency_s").sort_index()
            tsr = s["tsr"]
            pays = [m for m in tsr.index if m in never.index and tsr[m] >= never[m]]
            first = float(tsr.iloc[0])
            within = [m for m in tsr.index if tsr[m] >= first - TOLERANCE_PP]
            if pol != "never" and tsr.index[0] in never.index and first < never[tsr.index[0]]:
                within = []  # worse than No Reasoning already at the lowest latency
            rows.append({
                "robots": n, "concurrency": c, "policy": pol,
                "tsr_at_min_latency": float(tsr.iloc[0]), "tsr_at_max_latency": float(tsr.iloc[-1]),
                "best_tsr": float(tsr.max()),
                "max_latency_thinking_pays_s": _upto(pays, tsr.index) if pol != "never" else math.nan,
                "max_latency_within_5pp_s": _upto(within, tsr.index),  # of its TSR at the lowest latency
                "time_at_min_latency_s": float(s["time_s"].iloc[0]),
                "time_at_max_latency_s": float(s["time_s"].iloc[-1]),
            })
    return pd.DataFrame(rows)


def _tolerance(frame: pd.DataFrame, opts: S.StudyOpts) -> str:
    means, conc, robots = _axes(opts)
    tol = tolerance_table(frame)
    lo, hi = min(means), max(means)
    shown = pd.DataFrame({
        "robots": tol["robots"], "slots": tol["concurrency"],
        "Method": tol["policy"].map(paper_name),
        f"TSR at {lo:g} s (%)": [format_num(x, scale=100) for x in tol["tsr_at_min_latency"]],
        f"TSR at {hi:g} s (%)": [format_num(x, scale=100) for x in tol["tsr_at_max_latency"]],
        "thinking pays up to (s)": [format_num(x, decimals=2) for x in tol["max_latency_thinking_pays_s"]],
        "TSR within 5 pp up to (s)": [format_num(x, decimals=2) for x in tol["max_latency_within_5pp_s"]],
        f"time at {lo:g} → {hi:g} s (s)": [
            f"{format_num(a)} → {format_num(b)}"
            for a, b in zip(tol["time_at_min_latency_s"], tol["time_at_max_latency_s"], strict=True)],
    })
    ev = load_scenario(_scenario_path(opts)).evaluation
    sz = S.evaluation_size(opts)
    n_seeds = sz.get("evaluation.seeds", ev.seeds)
    n_eps = sz.get("evaluation.episodes", ev.episodes)
    return write_table(
        tol, opts.out, "tolerance", shown=shown,
        title="How much mean LLM latency each strategy tolerates",
        legend=(f"Grid: mean latency {', '.join(f'{m:g}' for m in means)} s (p95/mean kept at "
                f"1.34/0.82) x {', '.join(map(str, conc))} slots x {', '.join(map(str, robots))} "
                f"robots; {n_seeds} test seeds x {n_eps} episodes per cell (x robots). "
                "'thinking pays up to': the largest grid latency up to which the method's TSR is "
                "at least No Reasoning's at every grid point; 'TSR within 5 pp': up to which "
                "its TSR stays within 5 points of its TSR at the lowest latency (— : below No "
                "Reasoning already there). RARRL: one checkpoint per fleet size, trained at the scenario's own "
                "latency and concurrency, deployed unchanged in every cell."))


def run(opts: S.StudyOpts) -> Path:
    t0 = time.perf_counter()
    out = opts.out
    out.mkdir(parents=True, exist_ok=True)
    means, conc, robots = _axes(opts)
    checkpoints = _train(opts)
    sweep_files = write_sweep_files(opts, checkpoints)
    frame = _sweeps(opts, sweep_files)
    write_csv(frame, out / "whatif_latency.csv")
    figures = _heatmaps(frame, robots, out) + _change_figures(frame, out)
    sections = [_tolerance(frame, opts)]
    notes = [f"base scenario: `{S.rel(_scenario_path(opts))}`; per fleet size, a sweep file "
             f"`sweeps/robots_<n>.yaml` and its folder `sweeps/robots_<n>/` (sweep.csv, sweep.md)"]
    if checkpoints:
        notes.append("RARRL checkpoints: " + "; ".join(f"{n} robots: `{p}`" for n, p in checkpoints.items()))
    if opts.quick:
        notes.append("--quick: smoke-test sizes; RARRL is barely trained, numbers are not meaningful")
    cmd = S.command_line("whatif_latency.py", opts, [_scenario_path(opts)], {
        "--means": "means", "--concurrency": "concurrency", "--robots": "robots", "--no-ppo": "no_ppo",
        "--backend": "backend"})
    # A report of sweeps (no run directories): the common report with the sweeps as notes.
    report = S.write_study_report(
        out, "What-if: LLM latency x concurrency x fleet size",
        "How much LLM latency can a fleet tolerate before thinking stops paying, and how much do "
        "extra endpoint slots buy back? TSR and episode time per strategy over mean latency x "
        "concurrency x fleet size.",
        cmd, sections, figures, runs=[], notes=notes, t0=t0)
    S.write_json(out / "study.json", {"means": means, "concurrency": conc, "robots": robots,
                                      "checkpoints": {str(k): str(v) for k, v in checkpoints.items()},
                                      "sweeps": {str(k): str(v) for k, v in sweep_files.items()}})
    return report
