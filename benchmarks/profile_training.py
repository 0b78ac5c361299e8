"""Where a training run's time goes: py-spy samples of ``rl.train.train_policy``, by phase.

    python benchmarks/profile_training.py [--steps 300000] [--rate 50] [--scenario PATH]

Trains RARRL (``ppo``, variant ``full``, seed 0) on the scenario (default
``scenarios/runtime_delivery.yaml``) as ``rarrl-des run`` does, under ``py-spy record``
(sampling, so the code runs at full speed, unlike cProfile), and sorts every sample into the
first phase whose function is on its stack:

    update        ``ppo_update`` (minibatch forward, backward, Adam)
    GAE           ``compute_gae`` / ``fleet_gae``
    forward       the rollout's policy forward and sampling (``RolloutSampler``)
    validation    the periodic validation-seed evaluation (``validation_return``)
    obs/mask      the observation vector and the feasibility mask (``observation``,
                  ``_fill_context``)
    world setup   building an episode's world (``World.__init__``: streams, task, endpoint)
    simulation    SimPy and the robots' decision loop between two decisions (``advance``)
    rollout rest  the rest of the rollout loop (buffers, adapter bookkeeping, resets)
    optimizer set-up  building Adam (``make_optimizer``: torch's first-use imports)
    other         the rest of ``train_policy`` (trainer set-up, checkpoint writing)

Samples outside ``train_policy`` (imports, interpreter start) are counted apart and left
out of the shares.

Shares are of the samples (py-spy samples wall time of the running thread; on a loaded
machine that is still the process's own work). Prints the CPU model, its vector extensions
and the load with the table. Works on any version of the code that has ``train_policy``
(run it with ``PYTHONPATH`` pointing to another checkout to profile that one).
"""

from __future__ import annotations

import argparse
import collections
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

try:
    from _common import DELIVERY, print_result, table
except ImportError:  # imported as benchmarks.profile_training
    from benchmarks._common import DELIVERY, print_result, table

#: (phase, function names that put a sample in it), first match wins.
PHASES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("update", ("ppo_update",)),
    ("GAE", ("compute_gae", "fleet_gae")),
    ("validation", ("validation_return",)),
    ("forward", ("RolloutSampler.act", "RolloutSampler.value", "RolloutSampler.heads",
                 "act", "heads", "masked_log_joint", "noise")),
    ("obs/mask", ("observation", "_fill_context", "RobotAgent.observation",
                  "RobotAgent._fill_context")),
    ("world setup", ("World.__init__", "__init__ (rarrl_des/sim/world.py",)),
    ("simulation", ("advance", "WorldDriver.advance")),
    ("rollout rest", ("collect_rollout",)),
    ("optimizer set-up", ("make_optimizer",)),
)

CHILD = """
import sys, tempfile, time
from pathlib import Path
import torch
torch.set_num_threads(1)
from rarrl_des.rl.spec import TrainSpec
from rarrl_des.rl.train import train_policy
from rarrl_des.scenario import load_scenario
scn = load_scenario(sys.argv[1])
spec = TrainSpec(kind="ppo", variant="full", steps=int(sys.argv[2]), seed=0)
t0 = time.process_time()
train_policy(scn, spec, Path(tempfile.mkdtemp()) / "policy")
print("CPU_S", time.process_time() - t0)
"""


def _phase(stack: str) -> str:
    frames = [f.split(" (", 1)[0] for f in stack.split(";")]
    if "train_policy" not in frames:
        return "outside train_policy"
    files = stack
    for name, funcs in PHASES:
        for fn in funcs:
            if "(" in fn:
                if fn in files:
                    return name
            elif any(f == fn or f.endswith("." + fn) for f in frames):
                return name
    return "other"


def categorize(raw: str) -> collections.Counter:
    """Samples per phase from py-spy's ``--format raw`` output."""
    out: collections.Counter = collections.Counter()
    for line in raw.splitlines():
        stack, _, count = line.rpartition(" ")
        if stack and count.isdigit():
            out[_phase(stack)] += int(count)
    return out


def run(steps: int = 300_000, rate: int = 50, scenario: str | None = None) -> dict:
    spy = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    work = Path(tempfile.mkdtemp(prefix="profile_training-"))
    raw_path = work / "profile.txt"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    t0 = time.perf_counter()
    proc = subprocess.run(
        [spy, "record", "--format", "raw", "-r", str(rate), "-o", str(raw_path), "--",
         sys.executable, "-c", CHILD, str(scenario or DELIVERY), str(steps)],
        capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"py-spy failed: {proc.stderr[-2000:]}")
    cpu_s = float(next(ln.split()[1] for ln in proc.stdout.splitlines() if ln.startswith("CPU_S")))
    counts = categorize(raw_path.read_text())
    outside = counts.pop("outside train_policy", 0)
    total = sum(counts.values())
    order = [p for p, _ in PHASES] + ["other"]
    rows = [[p, f"{counts[p] / total:.1%}", f"{cpu_s * counts[p] / total:.1f}"]
            for p in order if counts.get(p)]
    md = (f"py-spy of `train_policy` (ppo, full, seed 0), {steps:,} steps on "
          f"`{Path(scenario or DELIVERY).name}`: {cpu_s:.1f} CPU s "
          f"({steps / cpu_s:,.0f} env steps / CPU s), {wall:.0f} s wall, {total:,} samples in "
          f"`train_policy` at {rate}/s ({outside:,} outside it: imports, start-up, left out). "
          "CPU s per phase = the phase's share of the samples x the CPU time of "
          "`train_policy`.\n\n"
          + table(["phase", "share of samples", "CPU s (share x total)"], rows))
    if os.environ.get("PROFILE_KEEP"):  # the raw py-spy samples, for a closer look
        shutil.copy(raw_path, os.environ["PROFILE_KEEP"])
    shutil.rmtree(work, ignore_errors=True)
    return {"title": "Training profile by phase", "markdown": md,
            "data": {"steps": steps, "cpu_s": cpu_s, "wall_s": wall, "samples": dict(counts)}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300_000)
    ap.add_argument("--rate", type=int, default=50, help="py-spy samples per second")
    ap.add_argument("--scenario", default=None)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    print_result(run(args.steps, args.rate, args.scenario), args.json)


if __name__ == "__main__":
    main()
