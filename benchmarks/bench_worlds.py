"""Many worlds per trainer: env steps per CPU second of ``PPOTrainer`` with N worlds.

    python benchmarks/bench_worlds.py [--steps 16384] [--repeats 2] [--worlds 8 32]

``PPOTrainer`` steps N adapters (each a ``sim.driver.WorldDriver``) in one process with one
batched forward per decision wave (``RolloutSampler`` on the N pending observations). This
measures the same update size (N x 2048/N steps per rollout, 4 epochs, minibatch 512, the
project's ``DEFAULT_PPO`` otherwise) on runtime_delivery for each N, interleaved, CPU time of
``train()`` after a warm-up training in the same process (torch's first-use set-up excluded;
it is paid once per process). The rate is also the figure behind ``rl.spec.
TRAIN_STEPS_PER_CPU_S`` (N = 8, the default).
"""

from __future__ import annotations

import argparse

try:
    from _common import DELIVERY, cpu_time, limit_threads, med, print_result, ratio, table
except ImportError:  # imported as benchmarks.bench_worlds
    from benchmarks._common import (
        DELIVERY,
        cpu_time,
        limit_threads,
        med,
        print_result,
        ratio,
        table,
    )

limit_threads()

from rarrl_des.rl.env import make_env  # noqa: E402
from rarrl_des.rl.ppo import PPOConfig  # noqa: E402
from rarrl_des.rl.spec import DEFAULT_PPO  # noqa: E402
from rarrl_des.rl.trainer import PPOTrainer  # noqa: E402
from rarrl_des.scenario import load_scenario  # noqa: E402

ROLLOUT = 2048  # transitions per update, whatever N


def _rate(scn, n: int, steps: int) -> float:
    kw = dict(DEFAULT_PPO, num_envs=n, n_steps=ROLLOUT // n)
    cfg = PPOConfig(total_steps=steps, seed=0, torch_threads=1, **kw)
    trainer = PPOTrainer(lambda i: make_env(scn, split="train", seed=1000 + i), cfg)
    t0 = cpu_time()
    trainer.train()
    rate = trainer.global_step / (cpu_time() - t0)
    trainer.close()
    return rate


def run(steps: int = 16384, repeats: int = 2, worlds: tuple[int, ...] = (8, 32)) -> dict:
    scn = load_scenario(DELIVERY)
    _rate(scn, worlds[0], ROLLOUT)  # warm-up: torch's first-use set-up
    rates: dict[int, list[float]] = {n: [] for n in worlds}
    for _ in range(repeats):
        for n in worlds:
            rates[n].append(_rate(scn, n, steps))
    base = rates[worlds[0]]
    rows = [[str(n), f"{med(r):,.0f}", f"{min(r):,.0f}-{max(r):,.0f}",
             f"{ratio(r, base):.2f}x"] for n, r in rates.items()]
    md = (f"{steps:,} env steps per run, {repeats} interleaved rounds (median; ratio: median "
          f"of per-round ratios), {ROLLOUT} transitions per update.\n\n"
          + table(["worlds N", "env steps / CPU s", "(range)", f"vs N = {worlds[0]}"], rows))
    return {"title": "Many worlds per trainer", "markdown": md,
            "data": {"steps": steps, "rates": {str(k): v for k, v in rates.items()}}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=16384)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--worlds", type=int, nargs="+", default=[8, 32])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    print_result(run(args.steps, args.repeats, tuple(args.worlds)), args.json)


if __name__ == "__main__":
    main()
