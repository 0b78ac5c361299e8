"""Does the learned policy adapt when to think? The adaptation experiment (issue 25).

On each scenario (latency_inflation, runtime_navigation) the same test episodes are played
at every inflation of ``FACTORS`` (``llm.latency.inflation``; conditions ``x1`` ...) by:

- learned (PPO, every training seed): specialists trained at 1x, 2x and 3x (``spec_<f>x``:
  trained on the scenario with that inflation as its nominal world, loaded by checkpoint);
  the generalist trained on the mix ``MIX`` (inflation 1-3, ``RANDOMIZE_POINTS`` worlds, each
  training episode draws one; the scenario's own ``training.randomize`` is replaced); the
  privileged generalist (``variant: privileged``: observes the true inflation from step 0) and
  the blind one (``variant: blind``: no latency and load features), on the same mix;
- rules (every table of the stage rule, ``search: exhaustive``): ``rule_at_<cond>`` tuned on
  the validation seeds of each condition alone (the oracle in its own condition; ``rule_at_x1``
  is "tuned at 1x"), ``rule_mix`` tuned on the mix, and the ``switched_rule`` (two tables and
  a latency threshold, tuned on the mix);
- No and Full Reasoning, for scale.

Per condition: mean return and TSR with 95% intervals crossed over training seeds and test
episodes (``metrics.training_seeds.stratified_bootstrap_ci``), P(think) per stage (exact
replays, ``think_by_stage``), the intervention (``intervention.feed_latency``: the generalists
playing the lowest inflation fed the highest's latency features, and back) and the
pre-registered verdict (``adaptation_verdict``).
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..experiment.plan import make_plan
from ..experiment.run import tune
from ..metrics.training_seeds import stratified_bootstrap_ci
from ..rl.cache import learned_policy, train_seeds_of
from ..rl.spec import cached_checkpoint, spec_for
from ..scenario import Scenario, load_scenario
from ..sim.tasks import TASKS
from . import study as S
from .adaptation_report import sections_of
from .adaptation_verdict import decisive_stage, verdict
from .intervention import feed_latency
from .think_by_stage import think_by_stage

SCENARIOS = [S.SCENARIOS / "latency_inflation.yaml", S.SCENARIOS / "runtime_navigation.yaml"]
FACTORS, FACTORS_QUICK = [1.0, 1.5, 2.0, 3.0], [1.0, 3.0]
SPECIALISTS, SPECIALISTS_QUICK = [1.0, 2.0, 3.0], [1.0, 3.0]
INFLATION = "llm.latency.inflation"
MIX = {INFLATION: [1.0, 3.0]}
#: Keys every learned entry gets (the learner of issue 24 goes here; empty: the schema's).
LEARNER: dict[str, Any] = {}
#: Validation episodes of every rule's tuning (per seed; 2 seeds): enough that the table
#: chosen is also best on test within noise (``oracle_check`` in the table says whether).
VALIDATION = dict(validation_seeds=2, validation_episodes=300)
#: The quick run's rule candidates (3^stages tables) and switch thresholds.
QUICK_ACTIONS = ["ACT", "THINK(verifier,1)", "THINK(planner+verifier,2)"]
#: Test episodes per seed replayed for P(think) per stage, and the intervention's size.
THINK_EPISODES, INTERVENTION_EPISODES = 40, 200
GENERALISTS = ("generalist", "privileged", "blind")
#: Training seeds of every learned entry in the full run (``--train-seeds``; quick: 1).
TRAIN_SEEDS = 5


def cond_name(f: float) -> str:
    return f"x{f:g}"


def _sizes(opts: S.StudyOpts) -> tuple[list[float], list[float]]:
    if opts.quick:
        return FACTORS_QUICK, SPECIALISTS_QUICK
    return list(opts.extra.get("factors") or FACTORS), SPECIALISTS


def base(path: Path, opts: S.StudyOpts, policies: list[dict], factors: list[float], *,
         at: float | None = None) -> Scenario:
    """The study's form of a scenario: the mix as its training.randomize, ``policies``, and
    one condition per factor (``at``: the scenario with that inflation as its only world)."""
    def fn(d: dict) -> None:
        d["training"] = {"randomize": MIX}
        d["policies"] = policies
        d["evaluation"]["reference"] = None
        if at is None:
            d["conditions"] = [{"name": cond_name(f), "set": {INFLATION: f}} for f in factors]
        else:
            d["llm"]["latency"]["inflation"] = at
            d["conditions"] = [{"name": cond_name(at)}]
            d["name"] = f"{d['name']}_at_{cond_name(at)}"
        if not opts.quick:
            d["evaluation"].update(VALIDATION)

    return S.prepare(S.modify(load_scenario(path), fn), opts)


def _rule(**kw: Any) -> dict[str, Any]:
    return {"kind": "stage_rule", "search": "exhaustive", **kw}


def _quick_rule(opts: S.StudyOpts, entry: dict[str, Any]) -> dict[str, Any]:
    return {**entry, "actions": QUICK_ACTIONS} if opts.quick else entry


def specialist(path: Path, opts: S.StudyOpts, f: float) -> Scenario:
    """The scenario a specialist trains on: inflation ``f`` as its nominal world."""
    entry = {"kind": "ppo", "name": f"spec_{f:g}x", "randomize": {}, **LEARNER}
    return base(path, opts, [entry], [f], at=f)


def checkpoints(scn: Scenario) -> list[str]:
    """The cached checkpoints of a one-entry scenario's training seeds."""
    p = scn.policies[0]
    return [str(cached_checkpoint(scn, replace(spec_for(p, scn), seed=s)))
            for s in train_seeds_of(p)]


def oracle_tables(path: Path, opts: S.StudyOpts, factors: list[float]) -> dict[float, dict]:
    """Every condition's exhaustively tuned stage table, on that condition's validation seeds."""
    out = {}
    for f in factors:
        scn = base(path, opts, [_quick_rule(opts, _rule(name="rule"))], [f], at=f)
        opts.say(f"  tuning the stage rule at {cond_name(f)} ({scn.name})")
        out[f] = tune(make_plan(scn, workers=opts.workers))["rule"]
    return out


def evaluation_scenario(path: Path, opts: S.StudyOpts, tables: dict[float, dict],
                        spec_ckpts: dict[float, list[str]], factors: list[float]) -> Scenario:
    """The scenario every policy is evaluated in (see the module docstring)."""
    pols: list[dict[str, Any]] = [{"kind": "never"}, {"kind": "always"}]
    pols += [{"kind": "stage_rule", "name": f"rule_at_{cond_name(f)}", "table": t}
             for f, t in tables.items()]
    pols.append(_quick_rule(opts, _rule(name="rule_mix", tune_on="mix")))
    pols.append(_quick_rule(opts, {"kind": "switched_rule", "search": "exhaustive",
                                   **({"threshold": [1.5]} if opts.quick else {})}))
    for f, files in spec_ckpts.items():
        pols.append({"kind": "ppo", "name": f"spec_{f:g}x", "checkpoint": files, **LEARNER})
    pols += [{"kind": "ppo", "name": "spec_1x", "randomize": {}, **LEARNER},
             {"kind": "ppo", "name": "generalist", **LEARNER},
             {"kind": "ppo", "name": "privileged", "variant": "privileged", **LEARNER},
             {"kind": "ppo", "name": "blind", "variant": "blind", **LEARNER}]
    return base(path, opts, pols, factors)


def prepared(opts: S.StudyOpts) -> list[tuple[Path, list[Scenario]]]:
    """Per scenario file: the specialists' training scenarios (not 1x: trained in place)."""
    _, specs = _sizes(opts)
    return [(p, [specialist(p, opts, f) for f in specs if f != 1.0])
            for p in S.scenario_paths(opts, SCENARIOS[:1] if opts.quick else SCENARIOS)]


def plan(opts: S.StudyOpts) -> list[Scenario]:
    """The trainings: the specialists' scenarios (the evaluation scenario's own entries train
    when it runs)."""
    return [s for _, specs in prepared(opts) for s in specs]


def _interval(values: pd.DataFrame, col: str) -> tuple[float, float, float]:
    groups = [g[col].to_numpy(dtype=float) for _, g in values.groupby("train_seed")]
    lo, hi = stratified_bootstrap_ci(groups)
    return float(values[col].mean()), lo, hi


def performance(episodes: pd.DataFrame) -> pd.DataFrame:
    """Per policy and condition: mean return and TSR, each with its crossed 95% interval."""
    rows = []
    for (pol, cond), g in episodes.groupby(["policy", "condition"], sort=False):
        r, rlo, rhi = _interval(g, "return_")
        t, tlo, thi = _interval(g.assign(success=g["success"].astype(float)), "success")
        rows.append(dict(policy=pol, condition=cond, return_=r, return_lo=rlo, return_hi=rhi,
                         tsr=t, tsr_lo=tlo, tsr_hi=thi, n_train_seeds=g["train_seed"].nunique(),
                         n_episodes=len(g)))
    return pd.DataFrame(rows)


def think_rates(run_dir: Path, policies: list[str], episodes: int) -> pd.DataFrame:
    """P(think) per policy, condition and stage: the share of THINK decisions, mean over
    training seeds (exact replays of the first ``episodes`` test episodes of every seed)."""
    rows = []
    for pol in policies:
        c = think_by_stage(run_dir, pol, episodes=episodes)
        c = c.assign(think=(c["action"] != "ACT") * c["n"])
        g = c.groupby(["train_seed", "condition", "stage"])[["think", "n"]].sum()
        share = (g["think"] / g["n"]).groupby(["condition", "stage"]).mean()
        rows += [dict(policy=pol, condition=k[0], stage=k[1], p_think=float(v))
                 for k, v in share.items()]
    return pd.DataFrame(rows)


def interventions(scn: Scenario, low: str, high: str, episodes: int) -> pd.DataFrame:
    """The generalists that observe latency, each training seed, fed ``high``'s latency
    features while playing ``low`` and back (the first test seed's first ``episodes``)."""
    plan_ = make_plan(scn, workers=1)
    ev, rows = scn.evaluation, []
    for label in ("generalist", "privileged"):
        pp = plan_.policy(label)
        for ts in train_seeds_of(pp.cfg):
            pol = learned_policy(pp.cfg, scn, path=plan_.checkpoints[(label, ts)],
                                 feature_names=plan_.feature_names(pp))
            for play, fed in ((low, high), (high, low)):
                df = feed_latency(pol, pp.variant, plan_.conditions[play], plan_.conditions[fed],
                                  seeds=[ev.base_seed], episodes=episodes)
                rows.append(df.assign(policy=label, train_seed=ts, play=play, fed=fed,
                                      factor=df.attrs["factor"]))
    return pd.concat(rows, ignore_index=True)


def stage_move(iv: pd.DataFrame, policy: str, stage: str) -> float | None:
    """The intervention's move at ``stage``: the mean over both directions of the absolute
    mean (over training seeds) change of P(think) there."""
    g = iv[(iv["policy"] == policy) & (iv["stage"] == stage)]
    if g.empty:
        return None
    per_dir = g.groupby(["play", "fed"])["move"].mean()
    return float(np.mean(np.abs(per_dir.to_numpy())))


def verdicts(perf: pd.DataFrame, think: pd.DataFrame, iv: pd.DataFrame, scn: Scenario,
             factors: list[float], specs: list[float]) -> list[dict[str, Any]]:
    """The pre-registered verdict of each generalist (the criteria are the generalist's; the
    privileged and blind ones are judged by the same, for comparison)."""
    low, high = cond_name(factors[0]), cond_name(factors[-1])
    spec_low, spec_high = f"spec_{specs[0]:g}x", f"spec_{specs[-1]:g}x"
    stages = list(TASKS[scn.task.kind].STAGES)
    stage = decisive_stage(think, stages, spec_low, spec_high, low, high)
    return [dict(policy=g, **verdict(perf, think, stage_move(iv, g, stage), low=low, high=high,
                                     stage=stage, generalist=g, spec_low=spec_low,
                                     spec_high=spec_high)) for g in GENERALISTS]


def run_one(path: Path, specs_scns: list[Scenario], opts: S.StudyOpts) -> dict[str, Any]:
    """One scenario's experiment: tune the oracles, train, evaluate, replay, intervene."""
    factors, specs = _sizes(opts)
    tables = oracle_tables(path, opts, factors)
    S.pretrain(specs_scns, workers=opts.workers, log=opts.say)
    spec_ckpts = {f: checkpoints(s) for f, s in zip([f for f in specs if f != 1.0], specs_scns,
                                                   strict=True)}
    scn = evaluation_scenario(path, opts, tables, spec_ckpts, factors)
    res = S.run(scn, opts)
    perf = performance(res.episodes)
    learned_or_rules = [p.label for p in scn.policies if p.kind not in ("never", "always")]
    think = think_rates(opts.out / S.run_rel(scn), learned_or_rules,
                        min(THINK_EPISODES, scn.evaluation.episodes))
    iv = interventions(scn, cond_name(factors[0]), cond_name(factors[-1]),
                       min(INTERVENTION_EPISODES, scn.evaluation.episodes))
    return dict(scenario=scn, results=res, perf=perf, think=think, iv=iv, tables=tables,
                verdicts=verdicts(perf, think, iv, scn, factors, specs), factors=factors)


def run(opts: S.StudyOpts) -> Path:
    t0 = time.perf_counter()
    sections, figs, scns, notes = [], [], [], []
    for path, specs_scns in prepared(opts):
        out = run_one(path, specs_scns, opts)
        sec, fig = sections_of(out, opts.out)
        sections += sec
        figs += fig
        scns.append(out["scenario"])
        ev = out["scenario"].evaluation
        notes.append(f"rule_at_<c> ({out['scenario'].name}): each tuned on condition c alone, "
                     f"validation seeds {ev.base_seed}..{ev.base_seed + ev.validation_seeds - 1}"
                     f" x {ev.validation_episodes} episodes, then written into the run")
        notes += [f"{s.policies[0].label} ({out['scenario'].name}): trained on {s.name} "
                  f"({INFLATION} {s.llm.latency.inflation:g}), training seeds "
                  f"{', '.join(str(t) for t in train_seeds_of(s.policies[0]))}, loaded by "
                  "checkpoint" for s in specs_scns]
    cmd = S.command_line("adaptation.py", opts, opts.scenarios, {"--factors": "factors"})
    return S.write_study_report(
        opts.out, "Does the learned policy adapt when to think?",
        "On the same test episodes at each latency inflation: specialists, generalists "
        "(randomised, privileged, blind), the rules (tuned at 1x, on the mix, per condition: "
        "the oracle, and the switched rule); P(think) per stage, the intervention on the "
        "latency features, and the pre-registered verdict (docs/results-adaptation.md).",
        cmd, sections, figs, scns, t0=t0,
        notes=[f"Mix: {INFLATION} {MIX[INFLATION][0]:g}-{MIX[INFLATION][1]:g} "
               "(training.randomize, 5 worlds); rules search every table of their actions.",
               *notes, _commit_note()])


def _commit_note() -> str:
    v = S.code_version()
    if "commit" not in v:
        return f"Code: {v['path']} (not a git checkout)"
    return (f"Code: commit {v['commit']}, {v['modified_tracked_files']} modified tracked "
            "file(s)")
