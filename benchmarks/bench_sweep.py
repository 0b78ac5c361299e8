"""Wall time of a 16-cell sweep on each backend: serial, process pool, local ray.

The sweep is ``scenarios/sweeps/latency_sweep.yaml`` (four robots sharing one endpoint, the
four baselines, each cell tuned and evaluated on its own seeds) on a 4 x 4 grid of latency
inflation x endpoint concurrency. Every backend runs the same cells into a fresh folder (no
plots, so that only the running is timed); the results must be identical. The ray time
includes starting the local ray instance.

    python benchmarks/bench_sweep.py                # 16 cells, 200 episodes x 3 seeds each, 2 workers
    python benchmarks/bench_sweep.py --workers 4 --backends serial process
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path

import pandas as pd

from rarrl_des.sweep import load_sweep, run_sweep

ROOT = Path(__file__).resolve().parents[1]
SWEEP = """\
name: bench_sweep
base: {base}
set:
  policies:
    - kind: never
    - kind: always
    - kind: fixed
      k: [3, 5]
    - kind: heuristic
      threshold: [0.2, 0.4, 0.6, 0.8]
  fleet.robots: 4
  task.deadline_s: 30.0
  evaluation.seeds: 3
  evaluation.episodes: {episodes}
  evaluation.validation_episodes: {episodes}
grid:
  llm.latency.inflation: [1.0, 1.5, 2.0, 3.0]
  llm.concurrency: [1, 2, 3, 4]
"""


def cpu_seconds() -> float:
    """CPU time of this process and of its finished children (pool workers, ray's processes)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=200,
                    help="episodes per seed (test and validation) in each cell")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--backends", nargs="+", default=["serial", "process", "ray"])
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_sweep-") as tmp:
        t = Path(tmp)
        path = t / "bench_sweep.yaml"
        path.write_text(SWEEP.format(base=ROOT / "scenarios" / "runtime_delivery.yaml",
                                     episodes=args.episodes))
        sweep = load_sweep(path)
        n = len(sweep.cells())
        times: dict[str, float] = {}
        cpu: dict[str, float] = {}
        frames: dict[str, pd.DataFrame] = {}
        for backend in args.backends:
            workers = 1 if backend == "serial" else args.workers
            t0, c0 = time.perf_counter(), cpu_seconds()
            frames[backend] = run_sweep(sweep, t / backend, backend=backend, workers=workers,
                                        plots=False)
            times[backend] = time.perf_counter() - t0
            cpu[backend] = cpu_seconds() - c0
            print(f"{backend}: {times[backend]:.1f} s wall, {cpu[backend]:.1f} s CPU", flush=True)
        ref = next(iter(frames.values()))
        for b, f in frames.items():
            pd.testing.assert_frame_equal(f, ref, obj=f"{b} vs {args.backends[0]}")
    base = times.get("serial")
    load = os.getloadavg()[0]
    print(f"\n{n} cells x {len(sweep.base.policies)} policies, {args.episodes} episodes x 3 seeds "
          f"per cell (4 robots); results identical across {', '.join(frames)}; "
          f"{os.cpu_count()} CPUs, load average {load:.1f} at the end\n")
    print("| backend | workers | wall time (s) | speed-up vs serial | CPU time (s) |")
    print("|---|---|---|---|---|")
    for b, s in times.items():
        w = 1 if b == "serial" else args.workers
        ratio = f"{base / s:.2f}x" if base else "-"
        print(f"| {b} | {w} | {s:.1f} | {ratio} | {cpu[b]:.1f} |")
    print("\nCPU time counts this process and its finished children; ray's worker processes "
          "are not all children of this process, so its CPU time is incomplete.")
    if "serial" in cpu and "process" in cpu:
        eff = cpu["serial"] / cpu["process"]
        print(f"process pool: {100 * eff:.0f}% of its CPU time is the cells' own work (the rest "
              f"starts and feeds the workers): on {args.workers} idle cores at most "
              f"{args.workers * eff:.2f}x serial.")


if __name__ == "__main__":
    main()
