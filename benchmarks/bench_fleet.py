"""Scale: fleets of 1 to 256 robots on one endpoint, simulated seconds per second and memory.

    python benchmarks/bench_fleet.py [--robots 1 16 64 256] [--repeats 3] [--png PATH]

The delivery scenario (``scenarios/runtime_delivery.yaml``) with ``fleet.robots = n`` and
``llm.concurrency = max(1, n / 8)`` slots, for the ``never`` and ``always`` strategies and
the learned policy (``LearnedDecider``: numpy decisions, one per robot and decision). Per
fleet size and strategy: simulated seconds (episode makespans) per CPU second and per wall
second, decisions per CPU second, CPU microseconds per decision (what should stay flat as
the fleet grows), and the peak memory of one episode (``tracemalloc``, a separate pass: it
slows the run). The import heap is frozen first, as ``experiment.run_job`` does. Each figure is the median of ``--repeats`` interleaved runs of
``max(2, 512 / n)`` episodes. Target: 256 robots with the learned policy simulated at least
100x faster than real time.
"""

from __future__ import annotations

import argparse
import json
import time
import tracemalloc
from pathlib import Path

try:
    from _common import DELIVERY, ROOT, cpu_time, limit_threads, machine, med, table, verdict
except ImportError:  # imported as benchmarks.bench_fleet
    from benchmarks._common import (
        DELIVERY,
        ROOT,
        cpu_time,
        limit_threads,
        machine,
        med,
        table,
        verdict,
    )

limit_threads()

from rarrl_des.policies.baselines import AlwaysDecider, NeverDecider  # noqa: E402
from rarrl_des.policies.learned import LearnedDecider  # noqa: E402
from rarrl_des.scenario import load_scenario, world_config  # noqa: E402
from rarrl_des.sim.rng import episode_seed_sequence  # noqa: E402
from rarrl_des.sim.world import World  # noqa: E402

try:
    from rarrl_des._pool import freeze_import_heap as _freeze_heap_once
except ImportError:  # pragma: no cover - the code before it (to measure it)
    def _freeze_heap_once() -> None:
        pass

PNG = ROOT / "docs" / "img" / "benchmarks" / "fleet_scaling.png"


def fleet_config(robots: int):
    scn = load_scenario(DELIVERY, ["policies=[{kind: never}]", "evaluation.reference=never",
                                   f"fleet.robots={robots}",
                                   f"llm.concurrency={max(1, robots // 8)}"])
    return world_config(scn)


def _episodes(cfg, robots: int, make, n: int) -> dict:
    c0, w0 = cpu_time(), time.perf_counter()
    sim = 0.0
    decisions = 0
    for e in range(n):
        world = World(cfg, episode_seed_sequence("test", 0, e), [make() for _ in range(robots)])
        recs = world.run()
        sim += world.env.now
        decisions += sum(r.steps for r in recs)
    cpu, wall = cpu_time() - c0, time.perf_counter() - w0
    return {"sim_per_cpu_s": sim / cpu, "sim_per_wall_s": sim / wall,
            "decisions_per_cpu_s": decisions / cpu, "us_per_decision": cpu / decisions * 1e6,
            "decisions_per_episode": decisions / n, "makespan_s": sim / n}


def _peak_mib(cfg, robots: int, make) -> float:
    tracemalloc.start()
    World(cfg, episode_seed_sequence("test", 0, 0), [make() for _ in range(robots)]).run()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 2**20


def run(robots: tuple[int, ...] = (1, 16, 64, 256), repeats: int = 3, checkpoint: str | None = None,
        png: Path | None = PNG) -> dict:
    try:
        from bench_eval import policy_checkpoint
    except ImportError:
        from benchmarks.bench_eval import policy_checkpoint
    from rarrl_des.rl.checkpoint import load_checkpoint

    policy = load_checkpoint(policy_checkpoint(checkpoint, 16384))[0]
    policy.eval()
    _freeze_heap_once()  # what the CLI and worker processes do
    strategies = {"never": NeverDecider, "always": AlwaysDecider,
                  "ppo": lambda: LearnedDecider(policy, "ppo")}
    results: dict[str, dict[int, dict]] = {k: {} for k in strategies}
    for n in robots:
        cfg = fleet_config(n)
        episodes = max(2, 512 // n)
        runs: dict[str, list[dict]] = {k: [] for k in strategies}
        for _ in range(repeats):
            for name, make in strategies.items():
                runs[name].append(_episodes(cfg, n, make, episodes))
        for name, make in strategies.items():
            figs = {key: med([r[key] for r in runs[name]]) for key in runs[name][0]}
            figs["peak_mib"] = _peak_mib(cfg, n, make)
            figs["episodes"] = episodes
            results[name][n] = figs
    rows = []
    for name in strategies:
        for n in robots:
            f = results[name][n]
            rows.append([name, n, max(1, n // 8), f"{f['makespan_s']:.1f}",
                         f"{f['decisions_per_episode']:,.0f}", f"{f['sim_per_cpu_s']:,.0f}",
                         f"{f['sim_per_wall_s']:,.0f}", f"{f['decisions_per_cpu_s']:,.0f}",
                         f"{f['us_per_decision']:.1f}", f"{f['peak_mib']:.1f}"])
    big = results["ppo"][max(robots)]
    ok = big["sim_per_wall_s"] >= 100
    md = (f"Delivery scenario, {repeats} interleaved repeats (median) of max(2, 512/n) "
          "episodes per fleet size; CPU time unless marked wall.\n\n"
          + table(["strategy", "robots", "slots", "makespan (sim s)", "decisions / episode",
                   "sim s / CPU s", "sim s / wall s", "decisions / CPU s", "CPU us / decision",
                   "peak MiB / episode"], rows)
          + f"\n\n{max(robots)} robots, learned policy: {big['sim_per_wall_s']:,.0f}x real time "
            f"(wall clock; {big['sim_per_cpu_s']:,.0f}x per CPU second): target >= 100x "
            f"{verdict(ok)}.")
    if png is not None:
        _plot(results, robots, png)
        md += f"\n\n![fleet scaling]({Path('img/benchmarks') / Path(png).name})"
    return {"title": "5. Scale: fleet size", "markdown": md,
            "data": {"robots": list(robots), "results": results}}


def _plot(results: dict, robots: tuple[int, ...], png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for name, by_n in results.items():
        xs = list(robots)
        axes[0].plot(xs, [by_n[n]["us_per_decision"] for n in xs], marker="o", label=name)
        axes[1].plot(xs, [by_n[n]["sim_per_cpu_s"] for n in xs], marker="o", label=name)
        axes[2].plot(xs, [by_n[n]["peak_mib"] for n in xs], marker="o", label=name)
    axes[0].set_ylabel("CPU us per decision")
    axes[1].set_ylabel("simulated s per CPU s")
    axes[1].axhline(100, color="grey", ls=":", lw=1)
    axes[1].set_yscale("log")
    axes[2].set_ylabel("peak MiB per episode")
    axes[2].set_yscale("log")
    for ax in axes:
        ax.set_xscale("log", base=2)
        ax.set_xlabel("robots (endpoint slots = robots / 8)")
        ax.grid(alpha=0.3)
    axes[0].set_ylim(bottom=0)
    axes[0].legend()
    fig.suptitle("Fleet scaling, delivery scenario")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[1, 16, 64, 256])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--png", default=str(PNG), help="where the figure goes ('' for none)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    res = run(tuple(args.robots), args.repeats, args.checkpoint, Path(args.png) if args.png else None)
    print(machine())
    print(res["markdown"])
    if args.json:
        print(json.dumps(res["data"], indent=2))


if __name__ == "__main__":
    main()
