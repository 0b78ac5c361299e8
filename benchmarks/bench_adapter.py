"""Adapter overhead: ``OrchestrationEnv.step`` rate vs the raw ``World.run()`` step rate.

    python benchmarks/bench_adapter.py [--episodes 400] [--repeats 7] [--task delivery] [--json]

Every rate is decision steps per CPU second, episode construction included, the median of
``--repeats`` interleaved runs on the same episodes (episode seeds ``("train", 0, i)``, the
scenario ``scenarios/runtime_delivery.yaml`` for ``--task delivery``, else the task's
defaults). Both sides of a comparison do the same simulation work, step for step (the
benchmark checks that they produce the same episodes):

* ``raw_never``: ``World(cfg, ss, [NeverDecider()]).run()``
* ``adapter_act``: the adapter, always ACT
* ``raw_random``: ``World.run()`` with an inline decider picking a random feasible action
  (``random.Random(i)`` in episode ``i``)
* ``adapter_random``: the adapter, the same random feasible actions from the mask

``overhead = raw / adapter - 1``: what the adapter adds per step (its observation vector,
mask and info dict, the paused decision event) over the simulation. Target: at most 30% with
random valid actions (``overhead_random``).
"""

from __future__ import annotations

import argparse
import json
import random

try:
    from _common import DELIVERY, cpu_time, interleaved, machine, med, ratio, spread, table, verdict
except ImportError:  # imported as benchmarks.bench_adapter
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

from rarrl_des.policies.baselines import NeverDecider
from rarrl_des.rl.env import make_env
from rarrl_des.scenario import load_scenario, scenario_from_dict, world_config
from rarrl_des.sim.rng import episode_seed_sequence
from rarrl_des.sim.world import World


class _RandomFeasible:
    name = "random"

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)

    def reset(self, episode=None) -> None:
        pass

    def decide(self, ctx) -> int:
        return self.rng.choice([a for a, ok in enumerate(ctx.feasible) if ok])


def _raw(cfg, seeds, random_actions: bool, out: list | None = None) -> float:
    steps = 0
    t0 = cpu_time()
    for i, ss in enumerate(seeds):
        d = _RandomFeasible(i) if random_actions else NeverDecider()
        rec = World(cfg, ss, [d]).run()[0]
        steps += rec.steps
        if out is not None:
            out.append((rec.steps, rec.time_s, rec.tokens, rec.return_))
    return steps / (cpu_time() - t0)


def _adapter(env, seeds, random_actions: bool, out: list | None = None) -> float:
    steps = 0
    t0 = cpu_time()
    for i, ss in enumerate(seeds):
        rng = random.Random(i)
        env.reset(options={"episode_seed": ss})
        done = False
        while not done:
            if random_actions:
                a = rng.choice([a for a, ok in enumerate(env.feasible) if ok])
            else:
                a = 0
            _, _, term, trunc, info = env.step(a)
            done = term or trunc
            steps += 1
        if out is not None:
            ep = info["episode"]
            out.append((ep["length"], ep["time_s"], int(ep["tokens"]), ep["return"]))
    return steps / (cpu_time() - t0)


def run(episodes: int = 400, repeats: int = 7, task: str = "delivery") -> dict:
    if task == "delivery":
        scn = load_scenario(DELIVERY)
    else:
        scn = scenario_from_dict({"task": {"kind": task}, "policies": [{"kind": "never"}]})
    cfg = world_config(scn)
    env = make_env(scn)
    seeds = [episode_seed_sequence("train", 0, i) for i in range(episodes)]
    for random_actions in (False, True):  # same work on both sides, episode for episode
        a, b = [], []
        _raw(cfg, seeds[:100], random_actions, a)
        _adapter(env, seeds[:100], random_actions, b)
        if a != b:
            raise AssertionError(f"adapter and raw world differ (random={random_actions})")
    variants = {
        "raw_never": lambda: _raw(cfg, seeds, False),
        "adapter_act": lambda: _adapter(env, seeds, False),
        "raw_random": lambda: _raw(cfg, seeds, True),
        "adapter_random": lambda: _adapter(env, seeds, True),
    }
    runs = interleaved(variants, repeats)
    m = {k: med(v) for k, v in runs.items()}
    over_act = ratio(runs["raw_never"], runs["adapter_act"]) - 1
    over_rand = ratio(runs["raw_random"], runs["adapter_random"]) - 1
    rows = [
        ["always ACT", f"{m['raw_never']:,.0f}", spread(runs["raw_never"]),
         f"{m['adapter_act']:,.0f}", spread(runs["adapter_act"]), f"{over_act:.0%}",
         "(the target is for random actions)"],
        ["random valid", f"{m['raw_random']:,.0f}", spread(runs["raw_random"]),
         f"{m['adapter_random']:,.0f}", spread(runs["adapter_random"]), f"{over_rand:.0%}",
         verdict(over_rand <= 0.3)],
    ]
    md = (f"Decision steps per CPU second, {task} task, {episodes} episodes x {repeats} "
          "interleaved repeats (median, min-max; overhead: median of the per-round ratios); "
          "both sides checked to produce the same episodes.\n\n"
          + table(["actions", "World.run()", "(range)", "env.step", "(range)",
                   "adapter overhead", "target <= 30%"], rows))
    data = {"task": task, "episodes": episodes, "repeats": repeats,
            "steps_per_s_median": {k: round(v) for k, v in m.items()}, "runs": runs,
            "overhead_act": round(over_act, 3), "overhead_random": round(over_rand, 3),
            "adapter_random_vs_raw_never": round(m["raw_never"] / m["adapter_random"] - 1, 3)}
    return {"title": "2. Adapter overhead", "markdown": md, "data": data}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=400)
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--task", default="delivery")
    p.add_argument("--json", action="store_true", help="print the raw figures as JSON too")
    args = p.parse_args()
    res = run(args.episodes, args.repeats, args.task)
    print(machine())
    print(res["markdown"])
    if args.json:
        print(json.dumps({k: v for k, v in res["data"].items() if k != "runs"}, indent=2))


if __name__ == "__main__":
    main()
