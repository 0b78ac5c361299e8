"""Evaluation: episodes per second with the learned (PPO) policy vs with ``never``.

    python benchmarks/bench_eval.py [--episodes 1000] [--repeats 5] [--checkpoint PATH]

The delivery scenario (``scenarios/runtime_delivery.yaml``), one robot, the same test episodes
for every variant (CPU time, episode construction included, median of interleaved repeats):

* ``never``: ``World(cfg, seed, [NeverDecider()]).run()``;
* ``ppo, torch per decision``: one ``policy.predict`` (a torch forward at batch size 1) per
  decision, what ``LearnedDecider`` did before the numpy path;
* ``ppo, numpy per decision``: ``LearnedDecider`` (``NumpyActor.decide``: 4 matrix-vector
  products in numpy, torch only at near-ties);
* ``ppo, batched``: ``policies.learned.run_batched``, 64 episodes side by side, one forward
  per round for all pending decisions (what ``experiment.run_job`` does for a deterministic
  learned policy);
* and the same through ``experiment.run_job`` (episode rows included) for never and ppo;
* ``ppo's actions replayed``: the learned policy's actions of each episode replayed with no
  inference at all: the simulation work of its episodes (it thinks, never does), the ceiling
  of any inference speed-up.

Every learned variant is checked to give the same records as the torch path. The policy is
``--checkpoint``, else the scenario's cached PPO checkpoint, else one trained here for
``--train-steps`` (a short run: the figure is about speed, not quality). Target (issue 15): the
learned policy at >= 60% of the ``never`` rate.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

try:  # first: it sets the math libraries' threads before numpy loads
    from _common import (
        DELIVERY,
        cpu_time,
        interleaved,
        limit_threads,
        machine,
        med,
        ratio,
        table,
        verdict,
    )
except ImportError:  # imported as benchmarks.bench_eval
    from benchmarks._common import (
        DELIVERY,
        cpu_time,
        interleaved,
        limit_threads,
        machine,
        med,
        ratio,
        table,
        verdict,
    )

import numpy as np  # noqa: E402

limit_threads()

from rarrl_des.experiment import Job, make_plan, run_job  # noqa: E402
from rarrl_des.policies.baselines import NeverDecider  # noqa: E402
from rarrl_des.policies.learned import LearnedDecider  # noqa: E402

try:  # absent before the numpy and batched paths (to measure the code before them)
    from rarrl_des._pool import freeze_import_heap as _freeze_heap_once
    from rarrl_des.policies.learned import run_batched
except ImportError:  # pragma: no cover
    run_batched = None

    def _freeze_heap_once() -> None:
        pass
from rarrl_des.scenario import load_scenario, world_config  # noqa: E402
from rarrl_des.sim.rng import episode_seed_sequence  # noqa: E402
from rarrl_des.sim.world import World  # noqa: E402


class TorchDecider:
    """The reference: one torch forward (``policy.predict``) per decision."""

    name = "ppo-torch"

    def __init__(self, policy) -> None:
        self.policy = policy
        self.mask = np.ones(7, dtype=bool)
        self.actions: list[int] = []

    def reset(self, episode=None) -> None:
        pass

    def decide(self, ctx) -> int:
        self.mask[:] = ctx.feasible
        a = self.policy.predict(ctx.obs(), self.mask, deterministic=True)
        self.actions.append(a)
        return a


class ReplayDecider:
    """The learned policy's actions of an episode, replayed without any inference: the
    simulation work of the learned policy's episodes alone (its thinking included)."""

    name = "replay"

    def __init__(self, actions: list[int]) -> None:
        self.it = iter(actions)

    def reset(self, episode=None) -> None:
        pass

    def decide(self, ctx) -> int:
        return next(self.it)


def policy_checkpoint(checkpoint: str | None, train_steps: int, kind: str = "ppo") -> Path:
    """The checkpoint to benchmark: given, cached for the scenario, or trained now."""
    if checkpoint:
        return Path(checkpoint)
    from rarrl_des.rl.cache import checkpoint_for

    scn = load_scenario(DELIVERY)
    pcfg = next(p for p in scn.policies if p.kind == kind)
    path = checkpoint_for(pcfg, scn)
    if path.exists():
        return path
    from rarrl_des.rl.train import spec_for, train_policy

    out = Path(tempfile.mkdtemp(prefix="bench_eval-")) / "policy"
    spec = spec_for(pcfg, scn)
    from dataclasses import replace

    return train_policy(scn, replace(spec, steps=train_steps), out).checkpoint


def run(episodes: int = 1000, repeats: int = 5, checkpoint: str | None = None,
        train_steps: int = 16384, batch: int = 64) -> dict:
    from rarrl_des.rl.checkpoint import load_checkpoint

    path = policy_checkpoint(checkpoint, train_steps)
    policy = load_checkpoint(path)[0]
    policy.eval()
    _freeze_heap_once()  # what the CLI and worker processes do, for the inline variants too
    scn = load_scenario(DELIVERY, [f"policies=[{{kind: never}}, {{kind: ppo, checkpoint: {path}}}]",
                                   "evaluation.reference=never"])
    cfg = world_config(scn)
    seeds = [episode_seed_sequence("test", 0, e) for e in range(episodes)]

    def inline(make):
        def go():
            t0 = cpu_time()
            for ss in seeds:
                World(cfg, ss, [make()]).run()
            return episodes / (cpu_time() - t0)
        return go

    def batched():
        t0 = cpu_time()
        run_batched(cfg, seeds, policy, batch=batch)
        return episodes / (cpu_time() - t0)

    plan = make_plan(scn)

    def job(label):
        def go():
            t0 = cpu_time()
            run_job(plan, Job(plan.nominal, label, (), "test", 0, episodes))
            return episodes / (cpu_time() - t0)
        return go

    # Same records on every learned path (and how many decisions an episode takes).
    n_check = min(episodes, 300)
    actions = []
    for s in seeds:
        d = TorchDecider(policy)
        World(cfg, s, [d]).run()
        actions.append(d.actions)
    ref = [[r.as_dict() for r in World(cfg, s, [ReplayDecider(a)]).run()]
           for s, a in zip(seeds[:n_check], actions[:n_check], strict=True)]
    fast = [[r.as_dict() for r in World(cfg, s, [LearnedDecider(policy, "ppo")]).run()]
            for s in seeds[:n_check]]
    bat = ref if run_batched is None else [
        [r.as_dict() for r in recs] for recs in run_batched(cfg, seeds[:n_check], policy, batch=batch)]
    if not (fast == ref and bat == ref):
        raise AssertionError("the numpy / batched paths changed the learned policy's episodes")
    steps_ppo = np.mean([rs[0]["steps"] for rs in ref])
    steps_never = np.mean([World(cfg, s, [NeverDecider()]).run()[0].steps for s in seeds[:n_check]])
    ri_ppo = np.mean([rs[0]["ri"] for rs in ref])

    def replay():
        t0 = cpu_time()
        for ss, acts in zip(seeds, actions, strict=True):
            World(cfg, ss, [ReplayDecider(acts)]).run()
        return episodes / (cpu_time() - t0)

    variants = {
        "never": inline(NeverDecider),
        "ppo's actions replayed (no inference)": replay,
        "ppo, torch per decision": inline(lambda: TorchDecider(policy)),
        "ppo, numpy per decision": inline(lambda: LearnedDecider(policy, "ppo")),
        **({} if run_batched is None else {f"ppo, batched ({batch} episodes)": batched}),
        "run_job: never": job("never"),
        "run_job: ppo": job("ppo"),
    }
    for fn in variants.values():
        fn()  # warm-up
    runs = interleaved(variants, repeats)
    m = {k: med(v) for k, v in runs.items()}
    rows = []
    for k in variants:
        base = runs["run_job: never"] if k.startswith("run_job") else runs["never"]
        r = ratio(runs[k], base)
        is_learned = "ppo" in k and "replayed" not in k
        rows.append([k, f"{m[k]:,.0f}", f"{min(runs[k]):,.0f}-{max(runs[k]):,.0f}",
                     f"{r:.0%}", verdict(r >= 0.6) if is_learned else ""])
    md = (f"Episodes per CPU second, delivery scenario, {episodes} test episodes x {repeats} "
          f"interleaved repeats (median, min-max; vs never: median of the per-round ratios); policy `{path.parent.name}` ({steps_ppo:.1f} decisions and "
          f"{ri_ppo:.1f} THINKs per episode; never: {steps_never:.1f} decisions). The learned "
          f"paths were checked to give identical records on {n_check} episodes.\n\n"
          + table(["variant", "episodes/s", "(range)", "vs never", "target >= 60%"], rows))
    data = {"episodes": episodes, "repeats": repeats, "checkpoint": str(path), "median": m,
            "runs": runs, "decisions_per_episode": {"ppo": steps_ppo, "never": steps_never},
            **({"fallbacks": policy.fast_actor().fallbacks,
                "fast_decisions": policy.fast_actor().decisions}
               if hasattr(policy, "fast_actor") else {})}
    return {"title": "4. Evaluation: learned policy vs never", "markdown": md, "data": data}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--train-steps", type=int, default=16384)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    res = run(args.episodes, args.repeats, args.checkpoint, args.train_steps, args.batch)
    print(machine())
    print(res["markdown"])
    if args.json:
        print(json.dumps({k: v for k, v in res["data"].items() if k != "runs"}, indent=2))


if __name__ == "__main__":
    main()
