"""The intervention on a learned policy's latency features: does it read them?

A learned policy plays the test episodes of one world (``play``, e.g. 1x) while its
observation's latency features are those of another (``feed``, e.g. 3x): at every decision the
observed ``recent_llm_latency`` and ``recent_llm_wait`` are multiplied by the ratio of the
two worlds' mean service times (``LLMEndpoint.latency.mean_s``: what the same calls would
have shown there on average; capped at 1 as the features are) and a privileged policy's
``latency_inflation`` is the fed world's. The policy acts on what it is fed (deterministic,
as evaluated), and at the same decision its P(think) (1 - P(ACT) of the masked joint) is
computed from the true observation too; so each decision gives a paired change of P(think)
at the same state, and the rows count them per stage.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd
import simpy

from ..scenario import Scenario, world_config
from ..sim.actions import ACT
from ..sim.rng import EpisodeStreams, episode_seed_key
from ..sim.world import World

__all__ = ["LATENCY_FEATURES", "feed_latency", "mean_service_s"]

#: The features the intervention replaces (those a world's latency shows in).
LATENCY_FEATURES = ("recent_llm_latency", "recent_llm_wait")


def mean_service_s(scn: Scenario) -> float:
    """The mean service time of a call of ``scn``'s endpoint (its latency model's mean)."""
    ep = world_config(scn).make_endpoint(simpy.Environment(), EpisodeStreams.from_seed(0))
    return float(ep.latency.mean_s)


class _Fed:
    """A learned decider fed another world's latency features; records each decision."""

    def __init__(self, policy: Any, names: Sequence[str], factor: float,
                 inflation: float | None) -> None:
        self.policy, self.fast, self.factor = policy, policy.fast_actor(), factor
        self.idx = [names.index(n) for n in LATENCY_FEATURES if n in names]
        self.inf = names.index("latency_inflation") if "latency_inflation" in names else None
        self.inflation = inflation
        self.rows: list[tuple[str, float, float, int, int]] = []
        self.name = "fed"

    def reset(self, episode: Any = None) -> None:
        pass

    def decide(self, ctx: Any) -> int:
        obs = ctx.obs()
        fed = obs.copy()
        for i in self.idx:
            fed[i] = min(1.0, float(obs[i]) * self.factor)
        if self.inf is not None and self.inflation is not None:
            fed[self.inf] = min(self.inflation, 10.0) / 10.0
        mask = np.asarray(ctx.feasible, dtype=bool)
        p_true, p_fed = self.policy.action_probs(np.stack([obs, fed]), np.stack([mask, mask]))
        a_true = self.fast.decide(obs, ctx.feasible)
        a = self.fast.decide(fed, ctx.feasible)
        self.rows.append((ctx.stage_name, 1.0 - float(p_true[ACT]), 1.0 - float(p_fed[ACT]),
                          int(a_true != ACT), int(a != ACT)))
        return a


def feed_latency(policy: Any, variant: str, play: Scenario, feed: Scenario, *,
                 seeds: Sequence[int], episodes: int) -> pd.DataFrame:
    """``policy`` playing ``play``'s test episodes (``seeds`` x ``episodes``) fed ``feed``'s
    latency features: one row per stage with ``decisions``, ``p_think`` (true observation),
    ``p_think_fed``, ``move`` (their mean paired difference), ``think`` and ``think_fed``
    (the deterministic decisions' think rates on each)."""
    cfg = world_config(play, variant=variant)
    names = cfg.feature_names()
    factor = mean_service_s(feed) / mean_service_s(play)
    dec = _Fed(policy, names, factor, feed.llm.latency.inflation)
    for s in seeds:
        for e in range(episodes):
            World(cfg, episode_seed_key("test", s, e), [dec]).run()
    df = pd.DataFrame(dec.rows, columns=["stage", "p_think", "p_think_fed", "think", "think_fed"])
    out = df.groupby("stage", sort=False).agg(
        decisions=("p_think", "size"), p_think=("p_think", "mean"),
        p_think_fed=("p_think_fed", "mean"), think=("think", "mean"),
        think_fed=("think_fed", "mean")).reset_index()
    out["move"] = out["p_think_fed"] - out["p_think"]
    out.attrs["factor"] = factor
    return out
