"""The load features (``observation.include_load``): the endpoint's queue and the time left.

Exact values on the tiny world (constant latency, exact durations), and the promise that
switching them off leaves the observation exactly as it was.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from conftest import SURE_DELIVERY, tiny_config

from rarrl_des.sim.actions import ACT, FULL_REASONING
from rarrl_des.sim.rng import episode_seed_key
from rarrl_des.sim.world import World


class ObsLogger:
    """Plays ``action`` at every step and keeps ``(step, now, observation)``."""

    name = "obs_logger"

    def __init__(self, action: int = ACT) -> None:
        self.action = action
        self.seen: list[tuple[int, float, np.ndarray]] = []

    def reset(self, episode=None) -> None:
        pass

    def decide(self, ctx) -> int:
        self.seen.append((ctx.step, ctx.now, ctx.obs()))
        return self.action


def run(cfg, deciders):
    return World(cfg, episode_seed_key("test", 0, 0), deciders).run()


def test_off_by_default_and_the_vector_is_unchanged():
    off = tiny_config(SURE_DELIVERY)
    on = tiny_config(SURE_DELIVERY, observation={"include_load": True, "include_latency": True})
    assert not off.observation.include_load
    names_off, names_on = off.feature_names(), on.feature_names()
    assert len(names_off) == 44  # docs/model.md 12: delivery with the defaults
    assert "llm_queue" not in names_off and "time_left" not in names_off
    assert names_on[-2:] == ["llm_queue", "time_left"]
    assert names_on[:len(names_off)] == names_off
    a, b = ObsLogger(FULL_REASONING), ObsLogger(FULL_REASONING)
    run(off, [a])
    run(on, [b])
    assert len(a.seen) == len(b.seen)
    for (_, _, x), (_, _, y) in zip(a.seen, b.seen, strict=True):
        assert np.array_equal(x, y[:len(x)])  # latency group aside, the same entries


def test_time_left_is_one_minus_the_nearer_of_deadline_and_horizon():
    # Sure delivery: navigate 1 s, inspect 0.5 s, pick 0.25 s, deliver 1 s; deadline 2 s.
    cfg = tiny_config({**SURE_DELIVERY, "deadline_s": 2.0, "horizon": 10},
                      observation={"include_load": True})
    d = ObsLogger(ACT)
    run(cfg, [d])
    i = cfg.feature_names().index("time_left")
    got = [(step, now, float(obs[i])) for step, now, obs in d.seen]
    # step 0 at 0 s, step 1 at 1 s (1 - max(0.1, 0.5)), step 2 at 1.5 s (1 - 0.75),
    # step 3 at 1.75 s (1 - 0.875).
    assert got == [(0, 0.0, 1.0), (1, 1.0, 0.5), (2, 1.5, 0.25), (3, 1.75, 0.125)]
    no_deadline = tiny_config({**SURE_DELIVERY, "horizon": 10}, observation={"include_load": True})
    d = ObsLogger(ACT)
    run(no_deadline, [d])
    assert np.allclose([o[i] for _, _, o in d.seen], [1.0, 0.9, 0.8, 0.7], rtol=0, atol=1e-7)


def test_llm_queue_counts_the_robots_waiting_for_the_one_slot():
    # Three robots think at once on one slot (0.75 s a call): at the first decision nobody
    # waits; the robots decide in order, so robot k sees the k - 1 calls queued behind the
    # first one. Later decisions follow from the constant latency.
    cfg = tiny_config(SURE_DELIVERY, observation={"include_load": True},
                      fleet={"robots": 3})
    cfg = dataclasses.replace(cfg, robots=3)
    ds = [ObsLogger(action=3) for _ in range(3)]  # THINK(verifier,1): one call
    run(cfg, ds)
    i = cfg.feature_names().index("llm_queue")
    firsts = [round(float(d.seen[0][2][i]) * 10) for d in ds]
    assert firsts == [0, 0, 1]
    queues = [round(float(o[i]) * 10) for d in ds for _, _, o in d.seen]
    assert max(queues) <= 2 and all(0.0 <= q / 10 <= 1.0 for q in queues)
