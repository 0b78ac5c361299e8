"""Latency-aware orchestration under endpoint contention (DESIGN.md 3.8 extension).

Does it help a fleet's shared policy to observe its robot's recent LLM latency and queue wait
(``observation.include_latency: true``: ``recent_llm_latency``, ``recent_llm_wait``, the means
over the robot's last ``history_k`` calls, divided by a reference latency, clipped at 10x)?

For each contention setting (``ROBOTS:SLOTS``, default 8 robots on 2 slots and 16 on 1) the
fleet scenario (default ``scenarios/fleet_contention.yaml``) is trained twice with fleet PPO
(``rarrl_des.rl.fleet``, parameter sharing), with the paper's observation (RARRL) and with the
latency-aware one (RARRL+lat), on the same train seeds and the same number of steps, and both
are evaluated, with No Reasoning, Full Reasoning and the heuristic (tuned on validation seeds
by return), on the same test episodes (common random numbers):

- ``nominal``: the training world;
- ``latency x2`` (``--inflation``): every LLM call twice as slow, policies unchanged. The
  latency-aware policy is shown twice: with the observation as the simulator builds it
  (``ref as shipped``: the latency features divided by the scenario's fixed
  ``observation.latency_ref_s``) and with the reference set explicitly to the training
  world's mean (``ref fixed``: what a deployed policy would see). Since the reference became
  a fixed scenario value the two are the same world and give identical rows, kept as a check
  (the first version divided by the *inflated* mean, which hid the inflation).

A policy only learns to use a feature that varies in training. So both variants are also
trained (``--mix``, default on: latency x1 and x``--inflation``) on a *mixture* of worlds that
differ in latency inflation (``FleetPPOTrainer`` with a list of ``WorldConfig``s; the latency
features referenced to the nominal mean so that inflation is visible) and evaluated likewise:
rows ``RARRL (mix)`` and ``RARRL+lat (mix, ref fixed)``.

Outputs in ``--out`` (default ``runs/fleet_latency_aware``): ``latency_aware.csv``/``.md``
(TSR, time, tokens, queue wait, queue wait p95, throughput, return; RARRL rows: mean ± std
over train seeds), ``latency_aware_paired.csv``/``.md`` (RARRL+lat minus RARRL on the same
episodes), ``episodes.parquet`` (every robot-episode), ``latency_aware.png``, ``report.md``.
The evaluation plays its own worlds (it sets the latency reference of the observation);
the tables and figure are ``fleet_latency_tables``'s.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..errors import UserError
from ..policies.baselines import AlwaysDecider, HeuristicDecider, NeverDecider
from ..policies.learned import run_batched
from ..rl.cache import ensure_trained
from ..rl.checkpoint import CheckpointMeta, save_checkpoint
from ..rl.fleet import FleetPPOTrainer
from ..rl.spec import cache_root, spec_for
from ..rl.train import load_policy, ppo_config
from ..scenario import Scenario, load_scenario, nominal_scenario, world_config
from ..sim.config import WorldConfig
from ..sim.rng import episode_seed_sequence
from ..sim.world import World
from . import fleet_latency_tables as T
from . import study as S

DEFAULT = S.SCENARIOS / "fleet_contention.yaml"
SETTINGS = ["8:2", "16:1"]
SETTINGS_QUICK = ["8:2"]
TRAIN_SEEDS = [0, 1]
HEURISTIC = [0.2, 0.4, 0.6, 0.8]
INFLATION = 2.0
PAPER, AWARE, MIX = T.PAPER, T.AWARE, T.MIX


@dataclasses.dataclass(frozen=True)
class Setting:
    robots: int
    slots: int

    @property
    def label(self) -> str:
        return f"{self.robots} robots / {self.slots} slot{'s' if self.slots > 1 else ''}"

    @classmethod
    def parse(cls, s: str) -> Setting:
        try:
            r, c = s.split(":")
            return cls(int(r), int(c))
        except ValueError:
            raise UserError(f"--settings {s!r}: expected ROBOTS:SLOTS, e.g. 8:2") from None


def _settings(opts: S.StudyOpts) -> list[Setting]:
    return [Setting.parse(s) for s in (opts.extra.get("settings") or (SETTINGS_QUICK if opts.quick else SETTINGS))]


def _train_seeds(opts: S.StudyOpts) -> list[int]:
    seeds = opts.extra.get("train_seeds")
    if seeds:
        return [int(s) for s in seeds]
    if opts.train_seeds:  # reproduce's count
        return [opts.train_seed + s for s in range(opts.train_seeds)]
    return [opts.train_seed] if opts.quick else [opts.train_seed + s for s in TRAIN_SEEDS]


def _inflation(opts: S.StudyOpts) -> float:
    return float(opts.extra.get("inflation") or INFLATION)


def _mix(opts: S.StudyOpts) -> list[float]:
    """Latency inflations of the mixture training (empty: none)."""
    x = opts.extra.get("mix")
    if x is None:
        infl = _inflation(opts)
        return [1.0, infl] if infl != 1.0 else []
    return [float(v) for v in x]


def _steps(opts: S.StudyOpts) -> int | None:
    if opts.train_steps is not None:
        return opts.train_steps
    return S.QUICK["train_steps"] * 2 if opts.quick else None


def training_scenarios(opts: S.StudyOpts) -> dict[tuple[Setting, bool, int], Scenario]:
    """(setting, latency-aware, train seed) -> a scenario with one ``ppo`` entry."""
    base = load_scenario(S.scenario_paths(opts, [DEFAULT])[0])
    steps = _steps(opts)
    out = {}
    for st in _settings(opts):
        for aware in (False, True):
            for seed in _train_seeds(opts):
                ppo: dict[str, object] = {"kind": "ppo", "name": AWARE if aware else PAPER,
                                          "train_seed": seed}
                if steps is not None:
                    ppo["train_steps"] = steps
                scn = S.set_policies(base, [ppo])
                scn = S.apply_overrides(scn, list(opts.overrides) + [
                    f"fleet.robots={st.robots}", f"llm.concurrency={st.slots}",
                    f"observation.include_latency={'true' if aware else 'false'}"])
                out[(st, aware, seed)] = scn
    return out


def plan(opts: S.StudyOpts) -> list[Scenario]:
    return list(training_scenarios(opts).values())


def _with_ref(cfg: WorldConfig, ref_s: float) -> WorldConfig:
    return dataclasses.replace(cfg, observation=dataclasses.replace(cfg.observation, latency_ref_s=ref_s))


def train_mixture(scn: Scenario, levels: list[float], log: Callable[[str], None] | None = None) -> Path:
    """Fleet PPO on a mixture of worlds that differ only in latency inflation (world ``i`` of
    the trainer at ``levels[i % len(levels)]``), the latency features referenced to the
    nominal world's mean (so that the inflation is visible). Cached like ``train_policy``'s
    checkpoints; returns the checkpoint path."""
    nominal = nominal_scenario(scn)
    spec = spec_for(scn.policies[0], scn)
    base = world_config(nominal)
    ref = base.observation.latency_ref_s
    cfgs = [_with_ref(base if x == 1.0 else world_config(
        S.apply_overrides(nominal, [f"llm.latency.inflation={x}"])), ref) for x in levels]
    key = hashlib.sha256(json.dumps({"spec": spec.key(nominal.world_hash()), "levels": levels,
                                     "ref": ref, "format": 1}, sort_keys=True).encode()).hexdigest()[:16]
    path = cache_root() / "checkpoints" / f"{scn.task.kind}-fleetmix-{spec.variant}-{key}" / "policy.pt"
    if path.exists():
        return path
    if log:
        log(f"  training {scn.policies[0].label} on latency x{', x'.join(f'{x:g}' for x in levels)} "
            f"({spec.steps:,} steps, seed {spec.seed})")
    cfg = ppo_config(spec)
    rows: list[dict] = []
    trainer = FleetPPOTrainer(cfgs, cfg, callback=rows.append)
    try:
        policy = trainer.train()
    finally:
        trainer.close()
    meta = CheckpointMeta.for_policy(policy, obs_features=trainer.feature_names,
                                     policy_kind=spec.kind, scenario_hash=nominal.world_hash(),
                                     training_steps=trainer.global_step, seed=spec.seed,
                                     ppo_config=cfg.to_dict())
    save_checkpoint(path, policy, meta)
    pd.DataFrame(rows).to_csv(path.parent / "train_log.csv", index=False)
    return path


# -- evaluation ------------------------------------------------------------------------------


def _eval_sizes(opts: S.StudyOpts, scn: Scenario) -> tuple[int, int, int, int]:
    """Test seeds and episodes, validation seeds and episodes (the options', else the scenario's)."""
    ev, sz = scn.evaluation, S.evaluation_size(opts)
    return (sz.get("evaluation.seeds", ev.seeds), sz.get("evaluation.episodes", ev.episodes),
            sz.get("evaluation.validation_seeds", ev.validation_seeds),
            sz.get("evaluation.validation_episodes", ev.validation_episodes))


def _rows(recs_per_episode: list, split: str, keys: list[tuple[int, int]], labels: dict) -> list[dict]:
    rows = []
    for (s, e), recs in zip(keys, recs_per_episode, strict=True):
        for rec in recs:
            row = rec.as_dict()
            row.update(split=split, seed=s, episode=e, **labels)
            rows.append(row)
    return rows


def play(cfg: WorldConfig, make_decider: Callable[[], Any], split: str, seeds: range, episodes: int,
         /, **labels: Any) -> list[dict]:
    """Episodes ``seeds x episodes`` of ``split`` (as ``run_scenario`` plays them) with inline
    deciders, one row per robot and episode."""
    keys = [(s, e) for s in seeds for e in range(episodes)]
    recs = []
    for s, e in keys:
        deciders = [make_decider() for _ in range(cfg.robots)]
        for d in deciders:
            d.reset(None)
        recs.append(World(cfg, episode_seed_sequence(split, s, e), deciders).run())
    return _rows(recs, split, keys, labels)


def play_policy(cfg: WorldConfig, learned: Any, split: str, seeds: range, episodes: int, /,
                **labels: Any) -> list[dict]:
    """``play`` for a learned policy deciding deterministically, answered through
    ``sim.driver`` in batches as ``run_scenario`` does (``policies.learned.run_batched``)."""
    keys = [(s, e) for s in seeds for e in range(episodes)]
    recs = run_batched(cfg, [episode_seed_sequence(split, s, e) for s, e in keys], learned)
    return _rows(recs, split, keys, labels)


def _tune_heuristic(cfg: WorldConfig, seeds: range, episodes: int) -> float:
    """The heuristic threshold of best mean return on validation seeds (nominal world)."""
    best, best_ret = None, -math.inf
    for th in HEURISTIC:
        rows = play(cfg, lambda th=th: HeuristicDecider(threshold=th), "validation", seeds, episodes)
        r = float(np.mean([x["return_"] for x in rows]))
        if r > best_ret:
            best, best_ret = th, r
    return best


def _learned_rows(st: Setting, seed: int, infl: float, wp: WorldConfig, wa: WorldConfig,
                  ref_nominal: float, scns: dict, checkpoints: dict, test: range, n_eps: int,
                  common: dict) -> list[dict]:
    """The RARRL variants of one train seed in one condition."""
    pol_p = load_policy(checkpoints[(st, False, seed)], scns[(st, False, seed)])[0]
    pol_a = load_policy(checkpoints[(st, True, seed)], scns[(st, True, seed)])[0]
    out = play_policy(wp, pol_p, "test", test, n_eps, policy=PAPER, train_seed=seed, params="", **common)
    if infl == 1.0:
        out += play_policy(wa, pol_a, "test", test, n_eps, policy=AWARE, train_seed=seed, params="", **common)
    else:
        out += play_policy(wa, pol_a, "test", test, n_eps, policy=f"{AWARE} (ref as shipped)",
                           train_seed=seed, params="", **common)
        out += play_policy(_with_ref(wa, ref_nominal), pol_a, "test", test, n_eps,
                           policy=f"{AWARE} (ref fixed)", train_seed=seed, params="", **common)
    if (st, False, seed, MIX) in checkpoints:  # trained on the latency mixture
        mp = load_policy(checkpoints[(st, False, seed, MIX)], scns[(st, False, seed)])[0]
        ma = load_policy(checkpoints[(st, True, seed, MIX)], scns[(st, True, seed)])[0]
        out += play_policy(wp, mp, "test", test, n_eps, policy=f"{PAPER} ({MIX})", train_seed=seed,
                           params="", **common)
        out += play_policy(_with_ref(wa, ref_nominal), ma, "test", test, n_eps,
                           policy=f"{AWARE} ({MIX}, ref fixed)", train_seed=seed, params="", **common)
    return out


def evaluate_setting(opts: S.StudyOpts, st: Setting, scns: dict, checkpoints: dict) -> list[dict]:
    """Every method of one setting, nominal and inflated, on the same test episodes."""
    inflation = _inflation(opts)
    seeds_list = _train_seeds(opts)
    paper, aware = scns[(st, False, seeds_list[0])], scns[(st, True, seeds_list[0])]
    n_seeds, n_eps, n_vseeds, n_veps = _eval_sizes(opts, paper)
    base_seed = paper.evaluation.base_seed
    test = range(base_seed, base_seed + n_seeds)
    cfg_p, cfg_a = world_config(paper), world_config(aware)
    ref_nominal = cfg_a.observation.latency_ref_s  # the training world's mean latency
    best = _tune_heuristic(cfg_p, range(base_seed, base_seed + n_vseeds), n_veps)
    conds = [("nominal", 1.0)] + ([(f"latency x{inflation:g}", inflation)] if inflation != 1.0 else [])
    out: list[dict] = []
    for cond, infl in conds:
        def at(cfg: WorldConfig, scn: Scenario, infl: float = infl) -> WorldConfig:
            return cfg if infl == 1.0 else world_config(
                S.apply_overrides(scn, [f"llm.latency.inflation={infl}"]))

        wp, wa = at(cfg_p, paper), at(cfg_a, aware)
        common = dict(condition=cond, setting=st.label, robots_n=st.robots, slots=st.slots)
        for name, mk in (("never", NeverDecider), ("always", AlwaysDecider),
                         ("heuristic", lambda: HeuristicDecider(threshold=best))):
            out += play(wp, mk, "test", test, n_eps, policy=name, train_seed=-1,
                        params=f"threshold={best}" if name == "heuristic" else "", **common)
        for seed in seeds_list:
            out += _learned_rows(st, seed, infl, wp, wa, ref_nominal, scns, checkpoints, test,
                                 n_eps, common)
    return out


def run(opts: S.StudyOpts) -> Path:
    t0 = time.perf_counter()
    out = opts.out
    out.mkdir(parents=True, exist_ok=True)
    scns = training_scenarios(opts)
    S.pretrain(scns.values(), workers=opts.workers, log=opts.say)
    checkpoints: dict[tuple, Path] = {k: ensure_trained(s)[s.policies[0].label] for k, s in scns.items()}
    levels = _mix(opts)
    if levels:
        for k, s in scns.items():
            checkpoints[(*k, MIX)] = train_mixture(s, levels, log=opts.say)
    rows: list[dict] = []
    for st in _settings(opts):
        opts.say(f"  evaluating {st.label}")
        rows += evaluate_setting(opts, st, scns, checkpoints)
    ep = pd.DataFrame(rows)
    ep.to_parquet(out / "episodes.parquet", index=False)
    paper0 = next(iter(scns.values()))
    n_seeds, n_eps, n_vseeds, n_veps = _eval_sizes(opts, paper0)
    sizes = {"test": f"{n_seeds} test seeds x {n_eps} episodes x robots",
             "validation": f"{n_vseeds} x {n_veps}", "steps": paper0.policies[0].train_steps,
             "train_seeds": _train_seeds(opts)}
    sections, tab = T.write_tables(ep, sizes, out)
    T.figure(tab, out / "latency_aware.png")
    cmd = S.command_line("fleet_latency_aware.py", opts, S.scenario_paths(opts, [DEFAULT]), {
        "--settings": "settings", "--train-seeds": "train_seeds", "--inflation": "inflation", "--mix": "mix"})
    return S.write_study_report(
        out, "Latency-aware orchestration under contention",
        "Under endpoint contention, does observing the recent LLM latency and queue wait help a "
        "fleet's shared policy decide when to think?",
        cmd, sections, [("latency_aware.png", "TSR, queue wait and throughput per method, setting and condition")],
        runs=[], notes=T.notes(opts.quick), t0=t0)
