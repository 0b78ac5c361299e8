"""Decision steps per second of the simulation (delivery scenario), per baseline strategy.

Median of several repeats; each repeat runs the same episodes (common random numbers).

    python benchmarks/bench_sim.py --episodes 2000 --repeats 5
"""

from __future__ import annotations

import argparse
import statistics
import time

from rarrl_des.policies.baselines import AlwaysDecider, FixedDecider, HeuristicDecider, NeverDecider
from rarrl_des.scenario import load_scenario, world_config
from rarrl_des.sim.rng import episode_seed_sequence
from rarrl_des.sim.world import World


def rate(cfg, make, episodes: int) -> tuple[float, float]:
    """(decision steps per second, episodes per second) over ``episodes`` episodes."""
    t0 = time.perf_counter()
    steps = 0
    for e in range(episodes):
        steps += World(cfg, episode_seed_sequence("test", 0, e), [make()]).run()[0].steps
    dt = time.perf_counter() - t0
    return steps / dt, episodes / dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="scenarios/runtime_delivery.yaml")
    ap.add_argument("--episodes", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    cfg = world_config(load_scenario(args.scenario))
    strategies = {"never": NeverDecider, "always": AlwaysDecider,
                  "fixed(k=3)": lambda: FixedDecider(3), "heuristic(0.2)": lambda: HeuristicDecider(0.2)}
    print(f"| strategy | decision steps/s (median of {args.repeats}) | episodes/s |")
    print("|---|---|---|")
    for name, make in strategies.items():
        runs = [rate(cfg, make, args.episodes) for _ in range(args.repeats)]
        print(f"| {name} | {statistics.median(r[0] for r in runs):,.0f} | "
              f"{statistics.median(r[1] for r in runs):,.0f} |")


if __name__ == "__main__":
    main()
