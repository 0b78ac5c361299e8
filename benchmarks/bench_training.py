"""Training: our PPO (``rl.trainer.PPOTrainer``) vs Stable-Baselines3 PPO, the same env and network.

    python benchmarks/bench_training.py [--steps 16384] [--repeats 2] [--eval-episodes 300]

Both train on the adapter (``make_env(scenarios/runtime_delivery.yaml)``, train split, env
``i`` seeded ``1000 + i``) with the same settings: 8 envs in-process (SB3: ``DummyVecEnv``),
256 steps per env per rollout, 4 epochs, minibatch 512, lr 3e-4 constant (SB3's default;
``--anneal``: ours anneals it to 0, as the project's own training does), gamma 0.99, GAE 0.95, clip 0.2, entropy 0.01,
value 0.5, grad-norm 0.5, actor and critic 3 x 256 ReLU (SB3:
``net_arch=dict(pi=[256]*3, vf=[256]*3), activation_fn=ReLU``), torch on one thread.
Differences that stay: ours masks infeasible THINKs (SB3's plain PPO does not: the world
executes them as ACT), uses the factored 7-action head and clips the value loss.

Steps per second = environment steps / CPU seconds of ``train()`` / ``learn()``, the two
trainers run in turn ``--repeats`` times (median; ratio: median of the per-round ratios).
A third variant is ours with ``update_dtype="bfloat16"`` (the update's matrix products in
bfloat16 via ``torch.autocast``; the rollout and everything else as in float32).
The final policies of the last round are evaluated deterministically on the same
``--eval-episodes`` test episodes (``episode_seed_sequence("test", 0, e)``): mean return and
task success. Target (issue 15): ours >= 2x SB3's steps per second at equal or better return.

Before the timed rounds each trainer trains once for ``--warmup`` steps, untimed (0: none): a
process's first training pays first-use costs (torch's lazy imports and kernels, autograd's
set-up) that the first trainer of a round would otherwise pay alone. The report starts with the
CPU model, its vector extensions and the kernels ``rl.kernels`` chose on it, and why.
"""

from __future__ import annotations

import argparse
import json

try:  # first: it sets the math libraries' threads before numpy loads
    from _common import DELIVERY, cpu_time, limit_threads, machine, med, ratio, table, verdict
except ImportError:  # imported as benchmarks.bench_training
    from benchmarks._common import (
        DELIVERY,
        cpu_time,
        limit_threads,
        machine,
        med,
        ratio,
        table,
        verdict,
    )

import numpy as np  # noqa: E402

limit_threads()

import torch  # noqa: E402

from rarrl_des.rl import kernels  # noqa: E402
from rarrl_des.rl.env import make_env  # noqa: E402
from rarrl_des.rl.networks import kernel_choices  # noqa: E402
from rarrl_des.rl.ppo import PPOConfig  # noqa: E402
from rarrl_des.rl.spec import DEFAULT_PPO  # noqa: E402
from rarrl_des.rl.trainer import PPOTrainer  # noqa: E402
from rarrl_des.scenario import load_scenario  # noqa: E402
from rarrl_des.sim.rng import episode_seed_sequence  # noqa: E402

HP = dict(DEFAULT_PPO, lr=3e-4, gamma=0.99, gae_lambda=0.95, clip=0.2, vf_coef=0.5,
          max_grad_norm=0.5)


def _make(scn):
    return lambda i: make_env(scn, split="train", seed=1000 + i)


def train_ours(scn, steps: int, seed: int = 0, anneal: bool = False, update_dtype: str = "float32"):
    cfg = PPOConfig(total_steps=steps, seed=seed, torch_threads=1, anneal_lr=anneal,
                    update_dtype=update_dtype, **HP)
    trainer = PPOTrainer(_make(scn), cfg)
    t0 = cpu_time()
    policy = trainer.train()
    sps = trainer.global_step / (cpu_time() - t0)
    trainer.close()
    return sps, policy


def train_sb3(scn, steps: int, seed: int = 0):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    make = _make(scn)
    venv = DummyVecEnv([lambda i=i: make(i) for i in range(HP["num_envs"])])
    model = PPO(
        "MlpPolicy", venv, n_steps=HP["n_steps"], batch_size=HP["minibatch_size"],
        n_epochs=HP["n_epochs"], learning_rate=HP["lr"], gamma=HP["gamma"],
        gae_lambda=HP["gae_lambda"], clip_range=HP["clip"], ent_coef=HP["ent_coef"],
        vf_coef=HP["vf_coef"], max_grad_norm=HP["max_grad_norm"], seed=seed, device="cpu",
        policy_kwargs=dict(net_arch=dict(pi=[256] * 3, vf=[256] * 3),
                           activation_fn=torch.nn.ReLU),
        verbose=0,
    )
    t0 = cpu_time()
    model.learn(steps)
    sps = model.num_timesteps / (cpu_time() - t0)
    venv.close()
    return sps, model


def evaluate(scn, act, episodes: int) -> tuple[float, float, float]:
    """(mean return, its standard error, success rate) of ``act(obs, mask)`` on test episodes."""
    env = make_env(scn, split="test")
    rets, succ = [], []
    for e in range(episodes):
        obs, info = env.reset(options={"episode_seed": episode_seed_sequence("test", 0, e)})
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(act(obs, info["action_mask"]))
            done = term or trunc
        rets.append(info["episode"]["return"])
        succ.append(info["episode"]["success"])
    return float(np.mean(rets)), float(np.std(rets) / np.sqrt(len(rets))), float(np.mean(succ))


def kernel_report() -> tuple[str, dict]:
    """The kernels chosen on this machine and why (measured, or forced by the setting), and
    the ways of training measured but never chosen; as a table and as data."""
    choices, record = kernel_choices(), kernels.load() or {}
    forced = kernels.overrides()
    why = record.get("why", {})
    rows = []
    for name, (_, default, what) in kernels.CHOICES.items():
        how = ("forced: $RARRL_DES_KERNELS" if forced is None or name in forced
               else "measured")
        rows.append([name, choices[name], how, why.get(name, f"not measured (default {default})"),
                     what])
    for name, (_, reason) in kernels.RECORDED.items():
        rows.append([name, "never chosen", reason, why.get(name, "not measured"), ""])
    md = table(["kernel", "chosen", "how", "measured (fastest first)", "what"], rows)
    return md, {"choices": choices, "why": why, "cache": str(kernels.cache_file()),
                "calibration_s": record.get("calibration_s")}


def warm_up(scn, steps: int) -> None:
    """One untimed training of each trainer (first-use costs out of the timed rounds)."""
    if steps > 0:
        train_ours(scn, steps)
        train_ours(scn, steps, update_dtype="bfloat16")
        train_sb3(scn, steps)


def run(steps: int = 16384, repeats: int = 2, eval_episodes: int = 300,
        anneal: bool = False, warmup: int = 2048) -> dict:
    scn = load_scenario(DELIVERY)
    kernels_md, kernels_data = kernel_report()
    warm_up(scn, warmup)
    ours, bf16, sb3 = [], [], []
    for _ in range(repeats):
        s, policy = train_ours(scn, steps, anneal=anneal)
        ours.append(s)
        s, policy_bf16 = train_ours(scn, steps, anneal=anneal, update_dtype="bfloat16")
        bf16.append(s)
        s, model = train_sb3(scn, steps)
        sb3.append(s)
    policy.eval()
    policy_bf16.eval()
    r_ours = evaluate(scn, lambda o, m: policy.predict(o, m, deterministic=True), eval_episodes)
    r_bf16 = evaluate(scn, lambda o, m: policy_bf16.predict(o, m, deterministic=True),
                      eval_episodes)
    r_sb3 = evaluate(scn, lambda o, m: int(model.predict(o, deterministic=True)[0]), eval_episodes)
    speed, speed_bf16 = ratio(ours, sb3), ratio(bf16, sb3)

    def as_good(r):  # equal or better return: not below SB3's by more than 2 standard errors
        return r[0] >= r_sb3[0] - 2 * max(r[1], r_sb3[1])

    def row(name, sps, r, vs):
        return [name, f"{med(sps):,.0f}", f"{min(sps):,.0f}-{max(sps):,.0f}", vs,
                f"{r[0]:.3f} ± {r[1]:.3f}", f"{r[2]:.1%}"]

    rows = [row("ours (PPOTrainer, float32)", ours, r_ours, f"{speed:.2f}x"),
            row("ours, bfloat16 update (`update_dtype`)", bf16, r_bf16, f"{speed_bf16:.2f}x"),
            row("Stable-Baselines3 PPO", sb3, r_sb3, "1.00x")]
    host = machine()
    md = (f"CPU: {host['cpu']} ({host['vector extensions']}); kernels chosen here "
          f"(`rl.kernels`, cached in {kernels_data['cache']}):\n\n{kernels_md}\n\n"
          f"{steps:,} environment steps per run, {repeats} rounds (median, after a "
          f"{warmup:,}-step untimed warm-up of each), lr "
          f"{'annealed (ours)' if anneal else 'constant (all)'}; final policies "
          f"evaluated deterministically on the same {eval_episodes} test episodes (mean "
          "return ± standard error, task success).\n\n"
          + table(["trainer", "env steps / CPU s", "(range)", "vs SB3", "test return",
                   "test TSR"], rows)
          + f"\n\nfloat32: ours / SB3 = {speed:.2f}x: target >= 2x (issue 15) {verdict(speed >= 2.0)}; "
            f"return equal or better (within 2 SE): {verdict(as_good(r_ours))}. "
            f"bfloat16 update: {speed_bf16:.2f}x {verdict(speed_bf16 >= 2.0)}; return "
            f"{verdict(as_good(r_bf16))}.")
    data = {"steps": steps, "repeats": repeats, "ours_sps": ours, "ours_bf16_sps": bf16,
            "sb3_sps": sb3, "speedup": speed, "speedup_bf16": speed_bf16, "ours_eval": r_ours,
            "ours_bf16_eval": r_bf16, "sb3_eval": r_sb3,
            "torch_threads": torch.get_num_threads(), "anneal": anneal, "warmup": warmup,
            "machine": host, "kernels": kernels_data}
    return {"title": "3. Training: ours vs Stable-Baselines3", "markdown": md, "data": data}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=16384)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--eval-episodes", type=int, default=300)
    ap.add_argument("--anneal", action="store_true", help="anneal our lr (the project default)")
    ap.add_argument("--warmup", type=int, default=2048,
                    help="steps of one untimed training of each trainer first (0: none)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    res = run(args.steps, args.repeats, args.eval_episodes, args.anneal, args.warmup)
    print(machine())
    print(res["markdown"])
    if args.json:
        print(json.dumps(res["data"], indent=2))


if __name__ == "__main__":
    main()
