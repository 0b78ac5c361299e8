"""The world: one episode's SimPy environment, its LLM endpoint and its robots.

A fleet is several robot processes (``sim.agent.RobotAgent``) sharing one ``LLMEndpoint``.
``World.run`` plays the episode with inline deciders; ``sim.driver`` pauses it at each
decision for an external agent instead.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import simpy

from .agent import RobotAgent
from .config import WorldConfig, think_limits
from .records import EpisodeRecord, request_rows
from .rng import EpisodeStreams, SeedKey
from .seeding import adopt_pool


class World:
    """One episode: a SimPy environment, an endpoint, and ``cfg.robots`` robots."""

    def __init__(
        self,
        cfg: WorldConfig,
        seed: np.random.SeedSequence | SeedKey,
        deciders: list[Any],
        record_steps: bool = False,
        record_requests: bool = False,
    ) -> None:
        if len(deciders) != cfg.robots:
            raise ValueError(f"need {cfg.robots} deciders, got {len(deciders)}")
        self.cfg = cfg
        self.env = simpy.Environment()
        # Robot i draws from child i of the episode's seed sequence; the endpoint from its own.
        # (``from_key``: the same streams as ``from_seed(SeedSequence(entropy, spawn_key=...))``,
        # each built only when first drawn from.)
        key = tuple(seed.spawn_key)
        adopt_pool(seed)  # a SeedSequence has mixed its words already
        self.endpoint_streams = EpisodeStreams.from_key(seed.entropy, key + (2**31 - 1,))
        self.endpoint = cfg.make_endpoint(self.env, self.endpoint_streams)
        limits = think_limits(cfg, self.endpoint)
        self.agents = [
            RobotAgent(self.env, cfg, EpisodeStreams.from_key(seed.entropy, key + (i,)),
                       self.endpoint, deciders[i], robot_id=i, record_steps=record_steps,
                       limits=limits)
            for i in range(cfg.robots)
        ]
        if record_requests:
            self.endpoint.split_ttft = hasattr(self.endpoint.latency, "sample_split")
            for ag in self.agents:
                ag.requests = []
        self.done = simpy.AllOf(self.env, [ag.finished for ag in self.agents])
        for ag in self.agents:
            self.env.process(ag.run())
            for spec in cfg.shocks:
                self.env.process(ag.shock_process(spec))

    def run(self) -> list[EpisodeRecord]:
        """Run to the end of the episode (every robot finished)."""
        self.env.run(until=self.done)
        return self.finish_records()

    def request_rows(self) -> list[dict[str, Any]]:
        """Every LLM call of the episode, robot by robot (``record_requests`` only)."""
        return [row for ag in self.agents for row in request_rows(ag.robot_id, ag.requests or [])]

    def finish_records(self) -> list[EpisodeRecord]:
        """The robots' records with the episode's fleet-level figures filled in."""
        recs = [ag.rec for ag in self.agents]
        ep = self.endpoint
        stats = ep.stats
        util = ep.utilization()
        p50 = stats.wait_quantile(0.5) if stats.n_calls else math.nan
        p95 = stats.wait_quantile(0.95) if stats.n_calls else math.nan
        for rec in recs:
            rec.fleet_robots = len(recs)
            rec.makespan_s = self.env.now
            rec.endpoint_utilization = util
            rec.wait_p50_s = p50
            rec.wait_p95_s = p95
        return recs
