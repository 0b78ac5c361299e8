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

    python analysis/fleet_latency_aware.py [SCENARIO] [--quick] [--settings 8:2 16:1] \
        [--train-seeds 0 1] [--train-steps N] [--inflation 2] [--mix 1 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from analysis import common as C  # noqa: E402

DEFAULT = C.SCENARIOS / "fleet_contention.yaml"
SETTINGS = ["8:2", "16:1"]
SETTINGS_QUICK = ["8:2"]
TRAIN_SEEDS = [0, 1]
HEURISTIC = [0.2, 0.4, 0.6, 0.8]
INFLATION = 2.0
PAPER = "RARRL"
AWARE = "RARRL+lat"
MIX = "mix"  # suffix of the policies trained on a mixture of latency levels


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
            from rarrl_des.errors import UserError

            raise UserError(f"--settings {s!r}: expected ROBOTS:SLOTS, e.g. 8:2") from None


def _settings(opts: C.StudyOpts) -> list[Setting]:
    return [Setting.parse(s) for s in (opts.extra.get("settings") or (SETTINGS_QUICK if opts.quick else SETTINGS))]


def _train_seeds(opts: C.StudyOpts) -> list[int]:
    seeds = opts.extra.get("train_seeds")
    if seeds:
        return [int(s) for s in seeds]
    return [opts.train_seed] if opts.quick else [opts.train_seed + s for s in TRAIN_SEEDS]


def _mix(opts: C.StudyOpts) -> list[float]:
    """Latency inflations of the mixture training (empty: none)."""
    x = opts.extra.get("mix")
    if x is None:
        infl = float(opts.extra.get("inflation") or INFLATION)
        return [1.0, infl] if infl != 1.0 else []
    return [float(v) for v in x]


def _steps(opts: C.StudyOpts) -> int | None:
    if opts.train_steps is not None:
        return opts.train_steps
    return C.QUICK["train_steps"] * 2 if opts.quick else None


def _base(opts: C.StudyOpts):
    paths = C.scenario_paths(opts, [DEFAULT])
    return C.load(paths[0])


def training_scenarios(opts: C.StudyOpts) -> dict[tuple[Setting, bool, int], object]:
    """(setting, latency-aware, train seed) -> a scenario with one ``ppo`` entry."""
    base = _base(opts)
    steps = _steps(opts)
    out = {}
    for st in _settings(opts):
        for aware in (False, True):
            for seed in _train_seeds(opts):
                ppo: dict[str, object] = {"kind": "ppo", "name": AWARE if aware else PAPER,
                                          "train_seed": seed}
                if steps is not None:
                    ppo["train_steps"] = steps
                scn = C.set_policies(base, [ppo])
                scn = C.apply_overrides(scn, list(opts.overrides) + [
                    f"fleet.robots={st.robots}", f"llm.concurrency={st.slots}",
                    f"observation.include_latency={'true' if aware else 'false'}"])
                out[(st, aware, seed)] = scn
    return out


def plan(opts: C.StudyOpts) -> list:
    return list(training_scenarios(opts).values())


# -- evaluation (its own worlds: it controls the latency reference of the observation) ------


def _eval_sizes(opts: C.StudyOpts, scn) -> tuple[int, int, int, int]:
    ev = scn.evaluation
    seeds = opts.seeds if opts.seeds is not None else (C.QUICK["seeds"] if opts.quick else ev.seeds)
    eps = opts.episodes if opts.episodes is not None else (C.QUICK["episodes"] if opts.quick else ev.episodes)
    vseeds = C.QUICK["validation_seeds"] if opts.quick else ev.validation_seeds
    veps = C.QUICK["validation_episodes"] if opts.quick else ev.validation_episodes
    return seeds, eps, vseeds, veps


def _rows(recs_per_episode, split: str, keys: list[tuple[int, int]], labels: dict) -> list[dict]:
    rows = []
    for (s, e), recs in zip(keys, recs_per_episode, strict=True):
        for rec in recs:
            row = rec.as_dict()
            row.update(split=split, seed=s, episode=e, **labels)
            rows.append(row)
    return rows


def play(cfg, make_decider, split: str, seeds: range, episodes: int, /, **labels) -> list[dict]:
    """Episodes ``seeds x episodes`` of ``split`` (as ``run_scenario`` plays them) with inline
    deciders, one row per robot and episode."""
    from rarrl_des.sim.rng import episode_seed_sequence
    from rarrl_des.sim.world import World

    keys = [(s, e) for s in seeds for e in range(episodes)]
    recs = []
    for s, e in keys:
        deciders = [make_decider() for _ in range(cfg.robots)]
        for d in deciders:
            d.reset(None)
        recs.append(World(cfg, episode_seed_sequence(split, s, e), deciders).run())
    return _rows(recs, split, keys, labels)


def play_policy(cfg, learned, split: str, seeds: range, episodes: int, /, **labels) -> list[dict]:
    """``play`` for a learned policy deciding deterministically, answered through
    ``sim.driver`` in batches as ``run_scenario`` does (``policies.learned.run_batched``)."""
    from rarrl_des.policies.learned import run_batched
    from rarrl_des.sim.rng import episode_seed_sequence

    keys = [(s, e) for s in seeds for e in range(episodes)]
    recs = run_batched(cfg, [episode_seed_sequence(split, s, e) for s, e in keys], learned)
    return _rows(recs, split, keys, labels)


def _with_ref(cfg, ref_s: float):
    return dataclasses.replace(cfg, observation=dataclasses.replace(cfg.observation, latency_ref_s=ref_s))


def train_mixture(scn, levels: list[float], log=None) -> Path:
    """Fleet PPO on a mixture of worlds that differ only in latency inflation (world ``i`` of
    the trainer at ``levels[i % len(levels)]``), the latency features referenced to the
    nominal world's mean (so that the inflation is visible). Cached like ``train_policy``'s
    checkpoints; returns the checkpoint path."""
    import hashlib
    import json

    import pandas as pd

    from rarrl_des.rl.checkpoint import CheckpointMeta, save_checkpoint
    from rarrl_des.rl.fleet import FleetPPOTrainer
    from rarrl_des.rl.spec import cache_root, spec_for
    from rarrl_des.rl.train import ppo_config
    from rarrl_des.scenario import condition_scenarios, world_config

    nominal = condition_scenarios(scn)[0][1]
    spec = spec_for(scn.policies[0], scn)
    base = world_config(nominal)
    ref = base.observation.latency_ref_s
    cfgs = [_with_ref(base if x == 1.0 else world_config(
        C.apply_overrides(nominal, [f"llm.latency.inflation={x}"])), ref) for x in levels]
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


def evaluate_setting(opts: C.StudyOpts, st: Setting, scns: dict, checkpoints: dict) -> list[dict]:
    from rarrl_des.policies.baselines import AlwaysDecider, HeuristicDecider, NeverDecider
    from rarrl_des.rl.train import load_policy
    from rarrl_des.scenario import world_config

    inflation = float(opts.extra.get("inflation") or INFLATION)
    seeds_list = _train_seeds(opts)
    paper = scns[(st, False, seeds_list[0])]
    aware = scns[(st, True, seeds_list[0])]
    n_seeds, n_eps, n_vseeds, n_veps = _eval_sizes(opts, paper)
    base_seed = paper.evaluation.base_seed
    test = range(base_seed, base_seed + n_seeds)
    cfg_p = world_config(paper)
    cfg_a = world_config(aware)
    ref_nominal = cfg_a.observation.latency_ref_s  # the training world's mean latency

    # Tune the heuristic on validation seeds (nominal), by mean episode return.
    best, best_ret = None, -math.inf
    for th in HEURISTIC:
        rows = play(cfg_p, lambda th=th: HeuristicDecider(threshold=th), "validation",
                    range(base_seed, base_seed + n_vseeds), n_veps)
        r = float(np.mean([x["return_"] for x in rows]))
        if r > best_ret:
            best, best_ret = th, r

    conds = [("nominal", 1.0)]
    if inflation != 1.0:
        conds.append((f"latency x{inflation:g}", inflation))
    out: list[dict] = []
    for cond, infl in conds:
        def at(cfg, infl=infl, scn=None):
            return cfg if infl == 1.0 else world_config(
                C.apply_overrides(scn, [f"llm.latency.inflation={infl}"]))

        wp = at(cfg_p, scn=paper)
        wa = at(cfg_a, scn=aware)
        common = dict(condition=cond, setting=st.label, robots_n=st.robots, slots=st.slots)
        for name, mk in (("never", NeverDecider), ("always", AlwaysDecider),
                         ("heuristic", lambda: HeuristicDecider(threshold=best))):
            out += play(wp, mk, "test", test, n_eps, policy=name, train_seed=-1,
                        params=f"threshold={best}" if name == "heuristic" else "", **common)
        for seed in seeds_list:
            pol_p = load_policy(checkpoints[(st, False, seed)], scns[(st, False, seed)])[0]
            pol_a = load_policy(checkpoints[(st, True, seed)], scns[(st, True, seed)])[0]
            out += play_policy(wp, pol_p, "test", test, n_eps,
                               policy=PAPER, train_seed=seed, params="", **common)
            if infl == 1.0:
                out += play_policy(wa, pol_a, "test", test, n_eps,
                                   policy=AWARE, train_seed=seed, params="", **common)
            else:
                out += play_policy(wa, pol_a, "test", test, n_eps,
                                   policy=f"{AWARE} (ref as shipped)", train_seed=seed, params="",
                                   **common)
                out += play_policy(_with_ref(wa, ref_nominal), pol_a, "test", test, n_eps,
                                   policy=f"{AWARE} (ref fixed)", train_seed=seed, params="",
                                   **common)
            if (st, False, seed, MIX) in checkpoints:  # trained on the latency mixture
                mp = load_policy(checkpoints[(st, False, seed, MIX)], scns[(st, False, seed)])[0]
                ma = load_policy(checkpoints[(st, True, seed, MIX)], scns[(st, True, seed)])[0]
                out += play_policy(wp, mp, "test", test, n_eps,
                                   policy=f"{PAPER} ({MIX})", train_seed=seed, params="", **common)
                out += play_policy(_with_ref(wa, ref_nominal), ma, "test", test, n_eps,
                                   policy=f"{AWARE} ({MIX}, ref fixed)", train_seed=seed,
                                   params="", **common)
    return out


# -- tables and figure --------------------------------------------------------------------------


def summary_table(ep: pd.DataFrame) -> pd.DataFrame:
    """One row per (setting, condition, policy): metrics averaged over train seeds (RARRL
    rows: ``*_std`` = std over train seeds)."""
    from rarrl_des.metrics import summarize_group

    rows = []
    keys = ["setting", "condition", "policy"]
    for key, g in ep.groupby(keys, sort=False):
        per = []
        for ts, gs in g.groupby("train_seed", sort=True):
            r = summarize_group(gs)
            r["train_seed"] = ts
            per.append(r)
        df = pd.DataFrame(per)
        row = dict(zip(keys, key, strict=True))
        row["robots"] = int(g["robots_n"].iloc[0])
        row["slots"] = int(g["slots"].iloc[0])
        row["params"] = g["params"].iloc[0]
        row["n_train_seeds"] = int((df["train_seed"] >= 0).sum())
        for m in ("tsr", "time_s", "tokens", "llm_wait_s", "wait_p95_s", "throughput_per_h",
                  "utilization", "return", "ri", "el"):
            if m in df:
                row[m] = float(df[m].mean())
                row[f"{m}_std"] = float(df[m].std(ddof=1)) if len(df) > 1 else math.nan
        row["n_episodes"] = int(df["n_episodes"].sum())
        rows.append(row)
    return pd.DataFrame(rows)


def paired_table(ep: pd.DataFrame) -> pd.DataFrame:
    """RARRL+lat minus RARRL (each trained the same way) on the same test episodes and train
    seeds."""
    from rarrl_des.metrics import paired_pvalue

    rows = []
    key = ["train_seed", "seed", "episode", "robot"]
    for (setting, cond), g in ep.groupby(["setting", "condition"], sort=False):
        for pol in [p for p in dict.fromkeys(g["policy"]) if p.startswith(AWARE)]:
            ref = f"{PAPER} ({MIX})" if f"({MIX}" in pol else PAPER
            a = g[g["policy"] == ref].set_index(key)
            b = g[g["policy"] == pol].set_index(key)
            common = a.index.intersection(b.index)
            row = {"setting": setting, "condition": cond, "policy": pol, "reference": ref,
                   "n": len(common)}
            for col, src in (("tsr", "success"), ("return", "return_"), ("time_s", "time_s"),
                             ("tokens", "tokens"), ("llm_wait_s", "llm_wait_s"), ("ri", "ri")):
                xa = a.loc[common, src].astype(float).to_numpy()
                xb = b.loc[common, src].astype(float).to_numpy()
                d = xb - xa
                row[f"d_{col}"] = float(d.mean()) if len(d) else math.nan
                row[f"d_{col}_se"] = float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else math.nan
                row[f"p_{col}"] = paired_pvalue(xb, xa)
            rows.append(row)
    return pd.DataFrame(rows)


def _mark(p: float) -> str:
    return "" if not np.isfinite(p) else ("**" if p < 0.01 else "*" if p < 0.05 else "")


def figure(tab: pd.DataFrame, path: Path) -> Path:
    """Grouped bars per setting x condition: TSR, queue wait per episode, throughput."""
    groups = list(dict.fromkeys(zip(tab["setting"], tab["condition"], strict=True)))
    pols = list(dict.fromkeys(tab["policy"]))
    order = ["never", "always", "heuristic", PAPER, AWARE, f"{AWARE} (ref as shipped)",
             f"{AWARE} (ref fixed)", f"{PAPER} ({MIX})", f"{AWARE} ({MIX}, ref fixed)"]
    pols = [p for p in order if p in pols] + [p for p in pols if p not in order]
    metrics = (("tsr", "TSR (%)", 100.0), ("llm_wait_s", "queue wait per robot-episode (s)", 1.0),
               ("throughput_per_h", "throughput (tasks / h)", 1.0))
    fig, axes = C.new_figure(4.6 * len(metrics) + 2.0, 4.4, ncols=len(metrics))
    import matplotlib as mpl

    colors = {p: mpl.colormaps["tab10"].colors[k % 10] for k, p in enumerate(pols)}
    width = 0.85 / max(1, max(len(set(tab[(tab["setting"] == sg) & (tab["condition"] == cd)]["policy"]))
                              for sg, cd in groups))
    seen: set[str] = set()
    for ax, (m, label, scale) in zip(axes[0], metrics, strict=True):
        for gi, (sg, cd) in enumerate(groups):
            g = tab[(tab["setting"] == sg) & (tab["condition"] == cd)]
            present = [p for p in pols if p in set(g["policy"])]
            for k, pol in enumerate(present):
                r = g[g["policy"] == pol].iloc[0]
                v = float(r[m]) * scale if np.isfinite(r[m]) else 0.0
                e = r.get(f"{m}_std", np.nan)
                e = float(e) * scale if np.isfinite(e) else None
                ax.bar(gi + (k - (len(present) - 1) / 2) * width, v, width, yerr=e, capsize=2,
                       color=colors[pol], label=None if pol in seen else C.paper_name(pol))
                seen.add(pol)
        ax.set_xticks(range(len(groups)))
        ax.set_xticklabels([f"{sg.replace(' robots / ', ' r / ').replace(' slots', ' s').replace(' slot', ' s')}"
                            f"\n{cd}" for sg, cd in groups], fontsize=8)
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
    handles, labels = axes[0][0].get_legend_handles_labels()
    axes[0][-1].legend(handles, labels, fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0),
                       frameon=False)
    fig.suptitle("Latency-aware (RARRL+lat) vs paper observation (RARRL) under endpoint contention "
                 "(r: robots, s: slots; error bars: std over train seeds)", fontsize=9)
    return C.save_figure(fig, path)


def run(opts: C.StudyOpts) -> Path:
    from rarrl_des.rl.cache import ensure_trained

    t0 = time.perf_counter()
    out = opts.out
    out.mkdir(parents=True, exist_ok=True)
    scns = training_scenarios(opts)
    C.pretrain(scns.values(), workers=opts.workers, log=opts.say)
    checkpoints = {k: ensure_trained(s)[s.policies[0].label] for k, s in scns.items()}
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
    tab = summary_table(ep)
    pair = paired_table(ep)

    def pmc(r, m, scale=1.0, dec=1):
        s = r.get(f"{m}_std")
        return C.pm(r[m], s if r["n_train_seeds"] > 1 else None, scale=scale, decimals=dec)

    shown = pd.DataFrame([{
        "setting": r["setting"], "condition": r["condition"],
        "Method": C.paper_name(r["policy"]) + (f" ({r['params']})" if r["params"] else ""),
        "TSR (%)": pmc(r, "tsr", 100), "Time (s)": pmc(r, "time_s"), "Tokens": pmc(r, "tokens", dec=0),
        "Queue wait (s)": pmc(r, "llm_wait_s", dec=2), "Wait p95 (s)": pmc(r, "wait_p95_s", dec=2),
        "Throughput (/h)": pmc(r, "throughput_per_h", dec=0), "Return": pmc(r, "return", dec=3),
        "RI": pmc(r, "ri", dec=2),
    } for _, r in tab.iterrows()])
    paper0 = next(iter(scns.values()))
    n_seeds, n_eps, n_vseeds, n_veps = _eval_sizes(opts, paper0)
    tseeds = _train_seeds(opts)
    steps = paper0.policies[0].train_steps
    sections = [C.write_table(
        tab, out, "latency_aware", shown=shown,
        title="Latency-aware observation under endpoint contention",
        legend=(f"{n_seeds} test seeds x {n_eps} episodes x robots, the same episodes for every "
                f"method. RARRL / RARRL+lat: fleet PPO ({steps:,} steps, train seeds "
                f"{', '.join(map(str, tseeds))}), paper observation / + recent LLM latency and queue "
                "wait; mean ± std over train seeds. Heuristic tuned on validation seeds "
                f"({n_vseeds} x {n_veps}) by return. Queue wait: per robot-episode; wait p95: over "
                "the episode's calls; throughput: successes per hour of fleet makespan. "
                "'ref as shipped': the latency features divided by the scenario's "
                "observation.latency_ref_s; 'ref fixed': by the training world's mean (the same "
                "world at the default 0.82 s)."))]
    pshown = pd.DataFrame([{
        "setting": r["setting"], "condition": r["condition"], "policy": r["policy"],
        "ΔTSR (pp)": C.pm(r["d_tsr"], r["d_tsr_se"], scale=100, mark=_mark(r["p_tsr"])),
        "ΔReturn": C.pm(r["d_return"], r["d_return_se"], decimals=3, mark=_mark(r["p_return"])),
        "ΔTime (s)": C.pm(r["d_time_s"], r["d_time_s_se"], decimals=2, mark=_mark(r["p_time_s"])),
        "ΔTokens": C.pm(r["d_tokens"], r["d_tokens_se"], decimals=0, mark=_mark(r["p_tokens"])),
        "ΔQueue wait (s)": C.pm(r["d_llm_wait_s"], r["d_llm_wait_s_se"], decimals=2,
                                mark=_mark(r["p_llm_wait_s"])),
        "n": int(r["n"]),
    } for _, r in pair.iterrows()])
    sections.append(C.write_table(
        pair, out, "latency_aware_paired", shown=pshown,
        title="RARRL+lat minus RARRL (trained alike), paired on the same test episodes and train seeds",
        legend="± SE over robot-episodes; `*` p < 0.05, `**` p < 0.01 (paired t-test)."))
    figure(tab, out / "latency_aware.png")
    notes = [
        "The latency features are `min(x / ref, 10) / 10` with `ref = latency_ref_s`, which the "
        "scenario builder sets to the latency model's mean *after* `inflation` (and after a "
        "changed `mean_s`): the features are then blind to a uniformly slower provider. The "
        "`ref fixed` rows rebuild the world with `latency_ref_s` = the training world's mean.",
        "Each robot observes only its own last calls: a robot that has not thought lately sees "
        "stale waits, not the queue it would join now.",
    ]
    if opts.quick:
        notes.append("--quick: smoke-test sizes; the policies are barely trained, numbers are not meaningful")
    cmd = C.command_line("fleet_latency_aware.py", opts, C.scenario_paths(opts, [DEFAULT]), _extra_args(opts))
    return C.write_study_report(
        out, "Latency-aware orchestration under contention",
        "Under endpoint contention, does observing the recent LLM latency and queue wait help a "
        "fleet's shared policy decide when to think?",
        cmd, sections, [("latency_aware.png", "TSR, queue wait and throughput per method, setting and condition")],
        runs=[], notes=notes, elapsed_s=C.elapsed(t0))


def _extra_args(opts: C.StudyOpts) -> list[str]:
    x = opts.extra
    args: list[str] = []
    if x.get("settings"):
        args += ["--settings", *x["settings"]]
    if x.get("train_seeds"):
        args += ["--train-seeds", *map(str, x["train_seeds"])]
    if x.get("inflation") is not None:
        args += ["--inflation", f"{x['inflation']:g}"]
    if x.get("mix") is not None:
        args += ["--mix", *(f"{v:g}" for v in x["mix"])]
    return args


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    C.add_common_args(ap, [DEFAULT], "runs/fleet_latency_aware")
    ap.add_argument("--settings", nargs="+", default=None, metavar="ROBOTS:SLOTS",
                    help=f"contention settings (default: {' '.join(SETTINGS)}; quick: {' '.join(SETTINGS_QUICK)})")
    ap.add_argument("--train-seeds", type=int, nargs="+", default=None,
                    help="train seeds of both RARRL variants (default: 0 1; quick: 0)")
    ap.add_argument("--inflation", type=float, default=None,
                    help=f"latency inflation of the shifted test condition (default {INFLATION:g}; 1: none)")
    ap.add_argument("--mix", type=float, nargs="*", default=None,
                    help="latency inflations of the mixture training (default: 1 and --inflation; "
                         "give no value to skip it)")
    args = ap.parse_args(argv)
    opts = C.opts_from_args(args, settings=args.settings, train_seeds=args.train_seeds,
                            inflation=args.inflation, mix=args.mix)
    print(run(opts))
    return 0


if __name__ == "__main__":
    C.main_guard(main)
