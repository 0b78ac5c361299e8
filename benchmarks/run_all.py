"""Run every benchmark and write one Markdown report (and the raw figures as JSON).

    nice python benchmarks/run_all.py                 # full sizes (~15-30 min on 2 cores)
    python benchmarks/run_all.py --quick              # small sizes, a smoke test (~3 min)
    python benchmarks/run_all.py --only sim eval      # some of them
    python benchmarks/run_all.py --out /tmp/bench     # report.md / report.json go there
    python benchmarks/run_all.py --checkpoint PATH    # the learned policy of eval and fleet

Benchmarks (docs/benchmarks.md explains each and the figures of record):

    sim       bench_bare_simpy.py  decision steps/s vs a bare-SimPy reference (target >= 50%)
    adapter   bench_adapter.py     env.step vs World.run for the same work (overhead <= 30%)
    training  bench_training.py    our PPO vs Stable-Baselines3 PPO (>= 1.5x, equal return)
    eval      bench_eval.py        learned policy vs never, episodes/s (>= 50%)
    fleet     bench_fleet.py       1-256 robots: sim s per s, memory, cost per decision
    worlds    bench_worlds.py      PPOTrainer's env steps/CPU s with N = 8 and 32 worlds
    profile   profile_training.py  py-spy of a 300k-step training, CPU s by phase
    baselines bench_sim.py         decision steps/s of each baseline strategy
    sweep     bench_sweep.py       sweep backends (serial, process, ray), if present

The report is printed and written to ``--out/report.md`` (default ``benchmarks/results``).
"""

from __future__ import annotations

import argparse
import importlib
import json
import subprocess
import sys
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _common import ROOT, limit_threads, machine, table  # noqa: E402

limit_threads()

#: name -> (module, keyword arguments of run() at full size, at --quick size)
BENCHES: dict[str, tuple[str, dict, dict]] = {
    "sim": ("bench_bare_simpy", dict(episodes=1000, repeats=9), dict(episodes=150, repeats=3)),
    "adapter": ("bench_adapter", dict(episodes=500, repeats=9), dict(episodes=100, repeats=3)),
    "training": ("bench_training", dict(steps=32768, repeats=2, eval_episodes=500),
                 dict(steps=4096, repeats=1, eval_episodes=50)),
    "eval": ("bench_eval", dict(episodes=1000, repeats=7), dict(episodes=150, repeats=3)),
    "fleet": ("bench_fleet", dict(repeats=3), dict(robots=(1, 16, 64), repeats=1, png=None)),
    "worlds": ("bench_worlds", dict(steps=32768, repeats=3), dict(steps=4096, repeats=1)),
    "profile": ("profile_training", dict(steps=300_000, rate=20), dict(steps=8192, rate=50)),
}
SUBPROCESS: dict[str, tuple[str, list[str], list[str]]] = {
    "baselines": ("bench_sim.py", ["--episodes", "2000", "--repeats", "5"],
                  ["--episodes", "100", "--repeats", "1"]),
    "sweep": ("bench_sweep.py", [], ["--episodes", "2", "--backends", "serial", "process"]),
}


def _run_script(script: str, args: list[str]) -> dict:
    path = HERE / script
    if not path.exists():
        return {"title": script, "markdown": f"_skipped: {script} does not exist_", "data": {}}
    proc = subprocess.run([sys.executable, str(path), *args], cwd=ROOT, capture_output=True,
                          text=True)
    out = proc.stdout.strip()
    if proc.returncode != 0:
        tail = "\n".join(proc.stderr.strip().splitlines()[-15:])
        raise RuntimeError(f"{script} failed (exit {proc.returncode}):\n{tail}")
    # The script's table (its last block of lines starting with '|') plus its notes.
    return {"title": script, "markdown": out, "data": {"stdout": out}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (a smoke test)")
    ap.add_argument("--only", nargs="+", choices=[*BENCHES, *SUBPROCESS], default=None)
    ap.add_argument("--out", default=str(HERE / "results"))
    ap.add_argument("--checkpoint", default=None,
                    help="learned policy for eval and fleet (default: the scenario's cached "
                         "PPO checkpoint, else one trained for the benchmark)")
    args = ap.parse_args()
    names = args.only or [*BENCHES, *SUBPROCESS]
    header = machine()
    sections, data, timings, failed = [], {"machine": header}, {}, []
    for name in names:
        t0 = time.perf_counter()
        print(f"== {name} ...", file=sys.stderr, flush=True)
        try:
            if name in BENCHES:
                module, full, quick = BENCHES[name]
                kw = dict(quick if args.quick else full)
                if name in ("eval", "fleet") and args.checkpoint:
                    kw["checkpoint"] = args.checkpoint
                res = importlib.import_module(module).run(**kw)
            else:
                script, full, quick = SUBPROCESS[name]
                res = _run_script(script, quick if args.quick else full)
        except Exception:  # one broken benchmark must not hide the others
            failed.append(name)
            res = {"title": name, "markdown": "```\n" + traceback.format_exc() + "```", "data": {}}
        timings[name] = time.perf_counter() - t0
        sections.append(f"## {res['title']}\n\n{res['markdown']}\n\n_({name}: "
                        f"{timings[name]:.0f} s)_")
        data[name] = res["data"]
    load_after = machine()["load (1/5/15 min)"]
    md = ["# rarrl-des benchmarks" + (" (quick sizes)" if args.quick else ""), "",
          table(["machine", ""], [[k, v] for k, v in header.items()]
                + [["load after the run", load_after]]), "",
          "Command: `python benchmarks/run_all.py" + (" --quick" if args.quick else "")
          + (f" --only {' '.join(args.only)}" if args.only else "")
          + (f" --checkpoint {args.checkpoint}" if args.checkpoint else "") + "`", "", *sections]
    text = "\n".join(md) + "\n"
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.md").write_text(text)
    (out / "report.json").write_text(json.dumps(data, indent=2, default=str))
    print(text)
    print(f"written: {out / 'report.md'}, {out / 'report.json'}", file=sys.stderr)
    if failed:
        print(f"FAILED: {', '.join(failed)}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
