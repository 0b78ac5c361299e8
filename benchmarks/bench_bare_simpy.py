"""Simulation step: the framework's decision-step rate against a bare-SimPy reference.

    python benchmarks/bench_bare_simpy.py [--episodes 2000] [--repeats 5]

The reference (``bare_episode``) is the delivery scenario (``scenarios/runtime_delivery.yaml``)
written as one plain SimPy process per episode, with nothing around it: a ``simpy.Resource``
for the endpoint (request / release, a timeout for the service), a timeout per action, the
task's state machine and bookkeeping in local variables. It draws the same random numbers
from the same per-purpose streams (``SeedSequence([0, seed, episode], spawn_key=...)``,
blocks of 256 from numpy, Generators built only for the streams it uses), so its episodes
are the framework's episodes number for number: the benchmark checks that every episode's
steps, end time, tokens and return are identical before it reports a rate. What the ratio
measures is therefore exactly the cost of the framework (decision contexts, deciders, the
endpoint's statistics, records, guidance objects, the task and budget classes).

Rates are decision steps per CPU second, episode construction included, median of
``--repeats`` interleaved runs on the same episodes. Target: framework >= 50% of the bare
rate, for the ``never`` and the ``always`` strategy.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import simpy

try:
    from _common import DELIVERY, cpu_time, interleaved, machine, med, ratio, spread, table, verdict
except ImportError:  # imported as benchmarks.bench_bare_simpy
    from benchmarks._common import (
        DELIVERY,
        cpu_time,
        interleaved,
        machine,
        med,
        ratio,
        spread,
        table,
        verdict,
    )

from rarrl_des.policies.baselines import AlwaysDecider, NeverDecider
from rarrl_des.scenario import load_scenario, world_config
from rarrl_des.sim.rng import PURPOSES, episode_seed_sequence
from rarrl_des.sim.world import World

_LAYOUT, _OUTCOMES, _DURATIONS = (PURPOSES.index(p) for p in ("layout", "outcomes", "durations"))
_LATENCY, _TOKENS = PURPOSES.index("llm_latency"), PURPOSES.index("llm_tokens")
_ENDPOINT = 2**31 - 1  # the world's spawn-key slot of the endpoint's streams


def _block(entropy, key, kind: str) -> list[float]:
    g = np.random.Generator(np.random.PCG64(np.random.SeedSequence(entropy, spawn_key=key)))
    return (g.random(256) if kind == "u" else g.standard_normal(256)).tolist()


def bare_params(cfg) -> dict:
    """The numbers the reference needs, read once from the scenario's ``WorldConfig``."""
    import simpy as _simpy

    from rarrl_des.sim.rng import EpisodeStreams

    ep = cfg.make_endpoint(_simpy.Environment(), EpisodeStreams.from_seed(0))
    tp = cfg.task_params
    return dict(
        horizon=cfg.horizon, diff=cfg.difficulty, budget=cfg.budget_tokens,
        regions=tp["regions"], p=(tp["p_nav"], tp["p_fp"], tp["p_fn"], tp["p_manip"]),
        p_break=tp["p_break"], u_floor=tp["u_search_floor"],
        u_stage=(0.0, tp["u_inspect"], tp["u_pick"], tp["u_deliver"]),
        dur_mu=list(cfg.durations._mu), dur_sigma=list(cfg.durations._sigma),
        eta=(cfg.reasoning.eta_planner, cfg.reasoning.eta_verifier), g2=cfg.reasoning.g2,
        plan_h=cfg.reasoning.plan_horizon, blend=cfg.reasoning.uncertainty_blend,
        k=cfg.observation.history_k, lat=(ep.latency.mu, ep.latency.sigma),
        tok_mu=ep.tokens.mu, tok_sigma=ep.tokens.sigma, prompt=ep.tokens.prompt_tokens,
        rw=cfg.reward,
    )


def bare_episode(P: dict, seed: int, episode: int, think: bool,
                 one_generator: bool = False) -> tuple[int, float, int, float]:
    """One episode of the delivery task, never (``think=False``) or always thinking
    (planner then verifier at 512 tokens); returns ``(steps, end time, tokens, return)``.

    ``one_generator``: draw every block from one ``default_rng`` per episode instead of the
    framework's per-purpose streams (the same distributions and counts, other values): what a
    bare-SimPy script that does not need common random numbers per purpose would do.
    """
    entropy = [0, seed, episode]  # the "test" split
    env = simpy.Environment()
    slot = simpy.Resource(env, capacity=1)
    if one_generator:
        g = np.random.default_rng(entropy)

        def block(_entropy, _key, kind):
            return (g.random(256) if kind == "u" else g.standard_normal(256)).tolist()
    else:
        block = _block
    lay = block(entropy, (0, _LAYOUT), "u")
    out = block(entropy, (0, _OUTCOMES), "u")
    dur = block(entropy, (0, _DURATIONS), "z")
    lo, hi = P["diff"]
    difficulty = lo + (hi - lo) * lay[0]
    blo, bhi = P["budget"]
    budget_total = blo + (bhi - blo) * lay[1]
    regions = P["regions"]
    true_region = min(int(lay[2] * regions), regions - 1)
    p_nav, p_fp, p_fn, p_manip = (min(p * difficulty, 0.95) for p in P["p"])
    result = [0, 0.0, 0, 0.0]

    def run():
        lat = tok = None  # the endpoint's streams: drawn from only once it serves a call
        li = ti = 0
        oi = di = 0
        stage, cand, at, holding, done, success = 0, list(range(regions)), -1, False, False, False
        log_r = math.log(regions)
        plan_s, plan_left, ver_s = 0.0, 0, 0.0
        remaining = budget_total
        worst = P["prompt"]["planner"] + P["prompt"]["verifier"] + 1024
        fails = [0] * P["k"]
        steps = tokens = 0
        ret = 0.0
        rw = P["rw"]
        while True:
            t0 = env.now
            step_tokens = 0
            if think and worst <= remaining:
                if lat is None:
                    lat = block(entropy, (_ENDPOINT, _LATENCY), "z")
                    tok = block(entropy, (_ENDPOINT, _TOKENS), "z")
                remaining -= worst
                for role, eta in (("planner", P["eta"][0]), ("verifier", P["eta"][1])):
                    with slot.request() as req:
                        yield req
                        x = math.exp(P["tok_mu"][role] + P["tok_sigma"] * tok[ti])
                        ti += 1
                        c = 512 if x >= 512 else max(1, int(x + 0.5))
                        service = math.exp(P["lat"][0] + P["lat"][1] * lat[li])
                        li += 1
                        yield env.timeout(service)
                    step_tokens += P["prompt"][role] + c
                    if role == "planner":
                        plan_s, plan_left = eta * P["g2"], P["plan_h"]
                    else:
                        ver_s = eta * P["g2"]
                remaining += worst - step_tokens
                tokens += step_tokens
            # uncertainty, then one executor step of the delivery task
            if stage == 0:
                n = len(cand)
                us = max(P["u_floor"], math.log(n) / log_r if n > 1 else 0.0)
            else:
                us = P["u_stage"][stage]
            u = 1.0 - (1.0 - us) * (1.0 - P["blend"] * (sum(fails) / len(fails)))
            a_plan = plan_s * u if plan_left > 0 else 0.0
            a_ver = ver_s * u
            failed = False
            if stage == 0:
                kind = 0
                n = len(cand)
                if true_region in cand and n > 1:
                    oi += 1
                    if out[oi - 1] < (1.0 - a_plan) * (1.0 - 1.0 / n):
                        wrong = [r for r in cand if r != true_region]
                        target = wrong[min(int(out[oi] * len(wrong)), len(wrong) - 1)]
                        oi += 1
                    else:
                        target = true_region
                else:
                    target = cand[min(int(out[oi] * n), n - 1)]
                    oi += 1
                oi += 1
                if out[oi - 1] < (1.0 - a_plan) * p_nav:
                    failed = True
                else:
                    at, stage = target, 1
            elif stage == 1:
                kind = 1
                oi += 1
                if at == true_region:
                    if out[oi - 1] < (1.0 - a_ver) * p_fn:
                        if at in cand:
                            cand.remove(at)
                        cand = cand or list(range(regions))
                        stage = 0
                    else:
                        holding, stage = True, 2
                elif out[oi - 1] < (1.0 - a_ver) * p_fp:
                    holding, stage = False, 2
                else:
                    if at in cand:
                        cand.remove(at)
                    cand = cand or list(range(regions))
                    stage = 0
            elif stage == 2:
                kind = 2
                oi += 1
                if out[oi - 1] < (1.0 - a_ver) * p_manip:
                    oi += 1
                    if out[oi - 1] < P["p_break"]:
                        done = True
                    failed = True
                else:
                    stage = 3
            else:
                kind = 3
                oi += 1
                failed = True
                if out[oi - 1] >= (1.0 - a_plan) * p_nav:
                    done = True
                    success = holding
                    failed = not holding
            d = math.exp(P["dur_mu"][kind] + P["dur_sigma"][kind] * dur[di])
            di += 1
            yield env.timeout(d)
            if plan_left > 0:
                plan_left -= 1
                if plan_left == 0:
                    plan_s = 0.0
            ver_s = 0.0
            steps += 1
            reward = -rw.lam * (env.now - t0) / rw.t_ref_s
            if success:
                reward += rw.success
            if failed:
                reward -= rw.mu
            if rw.lam_tokens:
                reward -= rw.lam_tokens * step_tokens / budget_total
            ret += reward
            fails.pop(0)
            fails.append(1 if failed else 0)
            if done or steps >= P["horizon"]:
                break
        result[:] = steps, env.now, tokens, ret

    env.process(run())
    env.run()
    return result[0], result[1], result[2], result[3]


def framework_episode(cfg, seed: int, episode: int, think: bool) -> tuple[int, float, int, float]:
    rec = World(cfg, episode_seed_sequence("test", seed, episode),
                [AlwaysDecider() if think else NeverDecider()]).run()[0]
    return rec.steps, rec.time_s, rec.tokens, rec.return_


def check_identical(cfg, P, episodes: int) -> int:
    """Assert that both produce the same episodes; returns the number compared."""
    for think in (False, True):
        for e in range(episodes):
            a = framework_episode(cfg, 0, e, think)
            b = bare_episode(P, 0, e, think)
            if a != b:
                raise AssertionError(f"episode {e} (think={think}): framework {a} != bare {b}")
    return 2 * episodes


def _rate(fn, episodes: int) -> float:
    t0 = cpu_time()
    steps = 0
    for e in range(episodes):
        steps += fn(e)[0]
    return steps / (cpu_time() - t0)


def run(episodes: int = 2000, repeats: int = 5) -> dict:
    cfg = world_config(load_scenario(DELIVERY))
    P = bare_params(cfg)
    n_checked = check_identical(cfg, P, min(episodes, 300))
    variants = {}
    for name, think in (("never", False), ("always", True)):
        variants[f"framework/{name}"] = (lambda t: lambda: _rate(
            lambda e: framework_episode(cfg, 0, e, t), episodes))(think)
        variants[f"bare/{name}"] = (lambda t: lambda: _rate(
            lambda e: bare_episode(P, 0, e, t), episodes))(think)
        variants[f"bare1/{name}"] = (lambda t: lambda: _rate(
            lambda e: bare_episode(P, 0, e, t, one_generator=True), episodes))(think)
    for fn in variants.values():  # warm-up
        fn()
    runs = interleaved(variants, repeats)
    rows, data = [], {"episodes": episodes, "repeats": repeats, "checked_identical": n_checked}
    for name in ("never", "always"):
        f, b, b1 = (med(runs[f"{v}/{name}"]) for v in ("framework", "bare", "bare1"))
        r = ratio(runs[f"framework/{name}"], runs[f"bare/{name}"])
        r1 = ratio(runs[f"framework/{name}"], runs[f"bare1/{name}"])
        data[name] = {"framework": f, "bare": b, "bare_one_generator": b1, "ratio": r,
                      "ratio_one_generator": r1,
                      **{f"{v}_runs": runs[f"{v}/{name}"] for v in ("framework", "bare", "bare1")}}
        rows.append([name, f"{f:,.0f}", spread(runs[f"framework/{name}"]), f"{b:,.0f}",
                     spread(runs[f"bare/{name}"]), f"{r:.0%}", verdict(r >= 0.5),
                     f"{b1:,.0f}", f"{r1:.0%}"])
    md = (f"Decision steps per CPU second, delivery scenario, {episodes} episodes x {repeats} "
          f"interleaved repeats (median, min-max; ratios: median of the per-round ratios); "
          f"{n_checked} episodes checked identical (framework vs bare).\n\n"
          + table(["strategy", "framework", "(range)", "bare SimPy", "(range)",
                   "framework / bare", "target >= 50%", "bare, one Generator",
                   "framework / that"], rows))
    return {"title": "1. Simulation step vs bare SimPy", "markdown": md, "data": data}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true", help="print the raw figures as JSON too")
    args = ap.parse_args()
    res = run(args.episodes, args.repeats)
    print(machine())
    print(res["markdown"])
    if args.json:
        print(json.dumps(res["data"], indent=2))


if __name__ == "__main__":
    main()
