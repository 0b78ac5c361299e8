"""Adapter overhead: ``OrchestrationEnv.step`` rate vs the raw ``World.run()`` step rate.

    python benchmarks/bench_adapter.py [--episodes 400] [--repeats 3] [--task delivery]

Every rate is decision steps per second of process time, episode construction included, the
median of ``--repeats`` runs, on the same episodes (episode seeds ``("train", 0, i)``):

* ``raw_never``: ``World(cfg, ss, [NeverDecider()]).run()``
* ``adapter_act``: the adapter, always ACT (same simulation work as raw_never)
* ``raw_random``: ``World.run()`` with an inline decider picking a random feasible action
* ``adapter_random``: the adapter, random feasible actions from the mask (same draws)

``overhead_act = raw_never / adapter_act - 1`` is the adapter's cost over the simulation for
identical work; ``overhead_random`` likewise with reasoning in the mix. The brief's headline
number is ``adapter_random`` vs ``raw_never``.
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import time

from rarrl_des.policies.baselines import NeverDecider
from rarrl_des.rl.env import make_env
from rarrl_des.scenario import scenario_from_dict, world_config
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


def _raw(cfg, seeds, decider_factory) -> float:
    steps = 0
    t0 = time.process_time()
    for i, ss in enumerate(seeds):
        rec = World(cfg, ss, [decider_factory(i)]).run()[0]
        steps += rec.steps
    return steps / (time.process_time() - t0)


def _adapter(env, seeds, random_actions: bool) -> float:
    steps = 0
    rng = random.Random(0)
    t0 = time.process_time()
    for ss in seeds:
        env.reset(options={"episode_seed": ss})
        done = False
        while not done:
            if random_actions:
                feas = env.feasible
                a = rng.choice([a for a, ok in enumerate(feas) if ok])
            else:
                a = 0
            _, _, term, trunc, _ = env.step(a)
            done = term or trunc
            steps += 1
    return steps / (time.process_time() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=400)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--task", default="delivery")
    args = p.parse_args()
    scn = scenario_from_dict({"task": {"kind": args.task}, "policies": [{"kind": "never"}]})
    cfg = world_config(scn)
    env = make_env(scn)
    seeds = [episode_seed_sequence("train", 0, i) for i in range(args.episodes)]
    # warm-up
    _raw(cfg, seeds[:20], lambda i: NeverDecider())
    _adapter(env, seeds[:20], True)
    runs: dict[str, list[float]] = {k: [] for k in ("raw_never", "adapter_act", "raw_random", "adapter_random")}
    for _ in range(args.repeats):
        runs["raw_never"].append(_raw(cfg, seeds, lambda i: NeverDecider()))
        runs["adapter_act"].append(_adapter(env, seeds, False))
        runs["raw_random"].append(_raw(cfg, seeds, lambda i: _RandomFeasible(i)))
        runs["adapter_random"].append(_adapter(env, seeds, True))
    med = {k: statistics.median(v) for k, v in runs.items()}
    out = {
        "task": args.task, "episodes": args.episodes, "repeats": args.repeats,
        "steps_per_s_median": {k: round(v) for k, v in med.items()},
        "overhead_act": round(med["raw_never"] / med["adapter_act"] - 1, 3),
        "overhead_random": round(med["raw_random"] / med["adapter_random"] - 1, 3),
        "adapter_random_vs_raw_never": round(med["raw_never"] / med["adapter_random"] - 1, 3),
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
