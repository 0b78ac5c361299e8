"""Learning at equal steps: our PPO against Stable-Baselines3 PPO, per training seed.

    python benchmarks/compare_sb3_learning.py [--steps 32768] [--seeds 0 1 2] [--eval-episodes 200]
        [--think-prior even|uniform]

The trainers and settings of ``bench_training.py`` (constant lr, 8 envs, the same network);
each final policy plays the same test episodes: ours greedy (the factored order), by joint
argmax and sampled, SB3 deterministic and sampled. Prints test TSR and return per seed. Not a
timing benchmark: it asks whether both learn as much from the same steps
(docs/results-learning.md, "The factored head's starting prior").
"""

from __future__ import annotations

import argparse

import torch

try:
    import bench_training as bt
except ImportError:  # imported as benchmarks.compare_sb3_learning
    from benchmarks import bench_training as bt

from rarrl_des.rl.networks import THINK_PRIORS
from rarrl_des.rl.ppo import PPOConfig
from rarrl_des.rl.trainer import PPOTrainer
from rarrl_des.scenario import load_scenario


def train_ours(scn, steps: int, seed: int, think_prior: str):
    cfg = PPOConfig(total_steps=steps, seed=seed, torch_threads=1, anneal_lr=False,
                    think_prior=THINK_PRIORS[think_prior], **bt.HP)
    trainer = PPOTrainer(bt._make(scn), cfg)
    policy = trainer.train()
    trainer.close()
    return policy.eval()


def deciders(policy, seed: int) -> dict:
    gen = torch.Generator().manual_seed(seed)

    def joint(o, m):
        with torch.inference_mode():
            return policy.joint_logits(torch.as_tensor(o, dtype=torch.float32)[None],
                                       torch.as_tensor(m)[None])

    return {"ours, greedy (factored order)": lambda o, m: policy.predict(o, m, deterministic=True),
            "ours, joint argmax": lambda o, m: int(joint(o, m).argmax(-1).item()),
            "ours, sampled": lambda o, m: int(policy.sample(joint(o, m), gen).item())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=32768)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--eval-episodes", type=int, default=200)
    ap.add_argument("--think-prior", choices=sorted(THINK_PRIORS), default="even")
    args = ap.parse_args()
    scn = load_scenario(bt.DELIVERY)
    print(bt.machine())
    print("| training seed | policy | test TSR | test return |\n|---|---|---|---|")
    for seed in args.seeds:
        policy = train_ours(scn, args.steps, seed, args.think_prior)
        _, model = bt.train_sb3(scn, args.steps, seed=seed)
        acts = {**deciders(policy, seed),
                "SB3, deterministic": lambda o, m, sb3=model: int(sb3.predict(o, deterministic=True)[0]),
                "SB3, sampled": lambda o, m, sb3=model: int(sb3.predict(o, deterministic=False)[0])}
        for name, act in acts.items():
            ret, se, tsr = bt.evaluate(scn, act, args.eval_episodes)
            print(f"| {seed} | {name} | {tsr:.1%} | {ret:+.3f} ± {se:.3f} |", flush=True)


if __name__ == "__main__":
    main()
