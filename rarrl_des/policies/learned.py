"""Learned orchestration policies (PPO / constrained PPO) behind the Decider interface."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..sim.actions import N_ACTIONS
from ..sim.agent import DecisionContext
from ..sim.driver import run_episodes

_LOADED: dict[tuple[str, str], Any] = {}


class LearnedDecider:
    """Asks a trained ``OrchestrationPolicy`` for the action of each decision (masked).

    Deterministic decisions go through the policy's numpy copy (``policy.fast_actor()``,
    same answers as ``policy.predict``, several times cheaper at batch size 1); sampled
    ones, and policies without a numpy copy, through ``policy.predict``.
    """

    def __init__(self, policy: Any, name: str, deterministic: bool = True) -> None:
        self.policy = policy
        self.name = name
        self.deterministic = deterministic
        self._mask = np.ones(N_ACTIONS, dtype=bool)
        fast = getattr(policy, "fast_actor", None)
        self._fast = fast() if deterministic and fast is not None else None

    def reset(self, episode: Any = None) -> None:
        pass

    def decide(self, ctx: DecisionContext) -> int:
        if self._fast is not None:
            return self._fast.decide(ctx.obs(), ctx.feasible)
        self._mask[:] = ctx.feasible
        return self.policy.predict(ctx.obs(), self._mask, deterministic=self.deterministic)


# --- batched evaluation: many episodes side by side, one forward per wave -------------------


def run_batched(
    cfg: Any,
    seeds: list[Any],
    policy: Any,
    batch: int = 64,
    on_error: Any = None,
) -> list[list[Any]]:
    """Run the episodes of ``seeds`` with ``policy`` deciding deterministically (argmax), up
    to ``batch`` worlds side by side (``sim.driver.run_episodes``: each decision wave is one
    ``NumpyActor.decide_batch``); returns each episode's records, in order.

    The decisions are answered through the driver, so with one robot the records are those
    of ``World(cfg, seed, [LearnedDecider(policy, ...)]).run()``; in a fleet, robots deciding
    at the same instant go on in request order (see ``sim.driver``). ``on_error(i, exc)``:
    called when episode ``i`` raises (it may raise something else); the exception is
    re-raised after it.
    """
    fast = policy.fast_actor()
    if fast is None:
        raise ValueError("run_batched needs a policy with a numpy actor (not a GRU encoder)")
    return run_episodes(cfg, seeds, fast.decide_batch, batch=batch, on_error=on_error)


def checkpoint_for(pcfg: Any, scn: Any) -> Path:
    """The checkpoint a learned-policy entry uses: its own, or the cached trained one."""
    if pcfg.checkpoint:
        return scn.resolve_path(pcfg.checkpoint)
    from ..rl.train import cached_checkpoint, spec_for

    return cached_checkpoint(scn, spec_for(pcfg, scn))


def make_learned_decider(pcfg: Any, scn: Any) -> LearnedDecider:
    """A decider for a ``ppo``/``constrained_ppo`` entry (policy loaded once per process)."""
    path = checkpoint_for(pcfg, scn)
    key = (str(path), pcfg.variant)
    if key not in _LOADED:
        import torch

        from ..rl.train import load_policy

        torch.set_num_threads(1)
        _LOADED[key] = load_policy(path, scn, variant=pcfg.variant)[0]
    return LearnedDecider(_LOADED[key], pcfg.label, deterministic=pcfg.deterministic)


def ensure_trained(scn: Any, progress_factory: Any = None) -> dict[str, Path]:
    """Train (once, cached) every learned policy of ``scn`` that has no checkpoint yet.

    Constrained PPO without an explicit ``cost_limit`` gets C_max = the episode cost RARRL
    (the scenario's ``ppo`` entry of the same variant, trained first) reached in training.
    """
    from ..rl.train import cached_checkpoint, final_cost, spec_for, train_policy

    out: dict[str, Path] = {}
    learned = [p for p in scn.policies if p.is_learned]
    learned.sort(key=lambda p: p.kind != "ppo")  # RARRL first: it sets C_max
    rarrl_cost: dict[str, float] = {}
    for p in learned:
        path = checkpoint_for(p, scn)
        if p.checkpoint:
            if not path.exists():
                from ..errors import CheckpointError

                raise CheckpointError(f"{path}: checkpoint not found (policies[{p.label}].checkpoint)")
            out[p.label] = path
            continue
        spec = spec_for(p, scn)
        limit = spec.cost_limit
        if p.kind == "constrained_ppo" and limit is None:
            if p.variant not in rarrl_cost:
                from dataclasses import replace

                ppo_spec = replace(spec, kind="ppo", cost_limit=None)
                ppo_path = cached_checkpoint(scn, ppo_spec)
                if not ppo_path.exists():
                    _train(scn, ppo_spec, ppo_path, progress_factory, train_policy, None)
                rarrl_cost[p.variant] = final_cost(ppo_path)
            limit = rarrl_cost[p.variant]
        if not path.exists():
            _train(scn, spec, path, progress_factory, train_policy, limit)
        if p.kind == "ppo":
            rarrl_cost.setdefault(p.variant, final_cost(path))
        out[p.label] = path
    return out


def _train(scn, spec, path, progress_factory, train_policy, limit) -> None:
    advance = None
    if progress_factory is not None:
        advance = progress_factory(f"training {spec.kind} ({spec.variant})", spec.steps)
    last = [0]

    def on_update(diag: dict[str, float]) -> None:
        if advance is not None:
            step = int(diag["global_step"])
            advance(step - last[0], diag)
            last[0] = step

    train_policy(scn, spec, path.parent, progress=on_update, cost_limit=limit)
