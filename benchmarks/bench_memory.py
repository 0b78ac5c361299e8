"""Peak memory and wall time of a long run: the delivery scenario, baselines only.

Runs ``run_scenario`` with a run directory (episodes stream to parquet parts in the temporary
run folder and are combined at the end), then reports the peak resident set size of this
process and of its worker processes (``resource.getrusage``), the wall time and the rows of
``episodes.parquet``. The figure in docs/reliability.md comes from::

    nice python benchmarks/bench_memory.py --episodes 100000 --workers 2

``--episodes`` is the total number of test episodes: spread over 5 seeds and the 4 baseline
policies (never, always, fixed, heuristic) of ``scenarios/runtime_delivery.yaml``; tuning on
validation seeds comes on top (2 seeds x 100 episodes x 6 candidates).
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BASELINES = ("policies=[{kind: never}, {kind: always}, {kind: fixed, k: [3, 5]},"
             " {kind: heuristic, threshold: [0.2, 0.4, 0.6, 0.8]}]")


def peak_mib(who: int) -> float:
    return resource.getrusage(who).ru_maxrss / 1024.0  # KiB on Linux


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "runtime_delivery.yaml"))
    ap.add_argument("--episodes", type=int, default=100_000, help="total test episodes")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--read-back", action="store_true",
                    help="also load Results.episodes (the whole table) afterwards")
    args = ap.parse_args()

    import pyarrow.parquet as pq

    from rarrl_des.api import run_scenario
    from rarrl_des.scenario import load_scenario

    scn = load_scenario(args.scenario, [BASELINES])
    per_seed = max(1, args.episodes // (args.seeds * len(scn.policies)))
    before = peak_mib(resource.RUSAGE_SELF)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        t0 = time.perf_counter()
        res = run_scenario(scn, out, seeds=args.seeds, episodes=per_seed, workers=args.workers)
        wall = time.perf_counter() - t0
        rows = pq.ParquetFile(out / "episodes.parquet").metadata.num_rows
        size = (out / "episodes.parquet").stat().st_size / 2**20
        if args.read_back:
            _ = len(res.episodes)
    main_peak = peak_mib(resource.RUSAGE_SELF)
    child_peak = peak_mib(resource.RUSAGE_CHILDREN)
    print(f"scenario {Path(args.scenario).name}, {len(scn.policies)} policies x {args.seeds} seeds "
          f"x {per_seed} episodes = {rows} test episodes, workers {args.workers}")
    print(f"wall time {wall:.1f} s ({rows / wall:,.0f} episodes/s incl. tuning and report)")
    print(f"peak RSS: main process {main_peak:.0f} MiB (after imports {before:.0f} MiB), "
          f"largest worker {child_peak:.0f} MiB; episodes.parquet {size:.1f} MiB")
    print(f"summary rows {len(res.summary)}; python {sys.version.split()[0]}")


if __name__ == "__main__":
    main()
