"""Learned orchestration policies (PPO / constrained PPO) behind the Decider interface."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..sim.actions import N_ACTIONS
from ..sim.agent import DecisionContext
from ..sim.config import WorldConfig
from ..sim.driver import run_episodes
from ..sim.records import EpisodeRecord


class LearnedDecider:
    """Asks a trained ``OrchestrationPolicy`` for the action of each decision (masked).

    Deterministic decisions go through the policy's numpy copy (``policy.fast_actor()``,
    same answers as ``policy.predict``, several times cheaper at batch size 1), and those of
    policies without a numpy copy through ``policy.predict``. Sampled decisions draw from the
    masked joint (``policy.action_probs``) with one uniform of the episode's reserved
    ``policy`` stream each: reproducible whatever torch's generator, and the same draws for
    every policy on the same episode (common random numbers).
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
        if self.deterministic:
            return self.policy.predict(ctx.obs(), self._mask, deterministic=True)
        # sampled: one uniform draw of the episode's policy stream per decision (CRN)
        probs = self.policy.action_probs(ctx.obs(), self._mask).tolist()
        a = ctx.policy_stream().choice_index(probs)
        return a if probs[a] > 0.0 else max(i for i, p in enumerate(probs) if p > 0.0)


# --- batched evaluation: many episodes side by side, one forward per wave -------------------


def run_batched(cfg: WorldConfig, seeds: Sequence[Any], policy: Any,
                **kw: Any) -> list[list[EpisodeRecord]]:
    """Run the episodes of ``seeds`` with ``policy`` deciding deterministically (the factored
    order, ``rl.fast.factored_choice``): ``sim.driver.run_episodes`` (its keywords ``batch`` and ``on_error`` in ``kw``) with each
    decision wave one ``NumpyActor.decide_batch``; returns each episode's records, in order.

    The decisions are answered through the driver, so with one robot the records are those
    of ``World(cfg, seed, [LearnedDecider(policy, ...)]).run()``; in a fleet, robots deciding
    at the same instant go on in request order (see ``sim.driver``).
    """
    fast = policy.fast_actor()
    if fast is None:
        raise ValueError("run_batched needs a policy with a numpy actor (not a GRU encoder)")
    return run_episodes(cfg, seeds, fast.decide_batch, **kw)
