"""sim.driver, the one seam that pauses a world at its decisions, as exact SimPy traces.

A driven world pauses right after the ``Environment.step`` that asked for a decision and goes
on once it is answered (``Event.succeed``). One robot: the driven episode is the inline one.
A fleet: answering in batches or one world at a time gives the same episodes.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import SURE_DELIVERY, ConstantLatency, FixedTokens, ScriptedDecider, tiny_config

import rarrl_des.sim as sim
from rarrl_des.sim.actions import ACT, FULL_REASONING, N_ACTIONS, action_index
from rarrl_des.sim.driver import WorldDriver, run_episodes
from rarrl_des.sim.endpoint import LLMEndpoint
from rarrl_des.sim.rng import episode_seed_key
from rarrl_des.sim.world import World

PLAN1 = action_index(0, 1)
SCRIPT = {0: PLAN1, 2: FULL_REASONING}


def records(recs):
    return [r.as_dict() for r in recs]


def test_a_driven_episode_pauses_at_each_decision_and_is_the_inline_episode():
    cfg = tiny_config(SURE_DELIVERY, latency_s=0.75)
    seed = np.random.SeedSequence(0)
    drv = WorldDriver(cfg, seed, record_steps=True)
    pauses = []
    while waiting := drv.advance():
        [w] = waiting
        ev = w.event
        assert drv.advance() is waiting  # nothing runs while a request waits
        assert not ev.triggered and drv.env.now == w.ctx.now
        pauses.append((drv.env.now, w.robot, w.ctx.step, list(w.ctx.feasible)))
        drv.answer(w, SCRIPT.get(w.ctx.step, ACT))
        assert ev.triggered and not ev.processed and drv.pending == []
    assert drv.ended
    # By hand: planner 0-0.75, navigate 0.75-1.75 | inspect 1.75-2.25 | planner 2.25-3.0,
    # verifier 3.0-3.75, pick 3.75-4.0 | deliver 4.0-5.0.
    assert [(t, r, k) for t, r, k, _ in pauses] == [(0.0, 0, 0), (1.75, 0, 1), (2.25, 0, 2),
                                                    (4.0, 0, 3)]
    steps = drv.agents[0].steps
    assert [(s.t_start, s.exec_start, s.t_end, s.action) for s in steps] == [
        (0.0, 0.75, 1.75, "THINK(planner,1)"), (1.75, 1.75, 2.25, "ACT"),
        (2.25, 3.75, 4.0, "THINK(planner+verifier,2)"), (4.0, 4.0, 5.0, "ACT")]
    # The same world with an inline decider: the same records, steps and contexts.
    inline = ScriptedDecider(SCRIPT)
    world = World(cfg, seed, [inline], record_steps=True)
    assert records(drv.records()) == records(world.run())
    assert steps == world.agents[0].steps
    assert [(p[0], p[2], p[3]) for p in pauses] == [(s["now"], s["step"], s["feasible"])
                                                    for s in inline.seen]


def _by_obs(obs: np.ndarray, masks: np.ndarray) -> list[int]:
    """A deterministic policy of the observation alone (any of the 7 actions)."""
    assert obs.dtype == np.float32 and masks.shape == (len(obs), N_ACTIONS)
    return [int(o.sum() * 1000) % N_ACTIONS for o in obs]


def _one_at_a_time(cfg, seed):
    """The reference loop: one world, each request answered on its own as it comes."""
    drv = WorldDriver(cfg, seed)
    while waiting := drv.advance():
        for w in list(waiting):
            drv.answer(w, _by_obs(w.ctx.obs()[None], np.array([w.ctx.feasible]))[0])
    return drv.records()


def fleet_config(robots: int, concurrency: int, discipline: str = "fifo"):
    """Constant durations and latency: robots decide at the same instants and meet at the
    endpoint again and again (ties everywhere); ``priority``: robot 0 is served first."""
    cfg = tiny_config(SURE_DELIVERY | {"regions": 3, "p_fp": 0.3}, concurrency=concurrency,
                      fleet={"robots": robots, "priority_by_robot": True})

    def make_endpoint(env, streams):
        return LLMEndpoint(env, ConstantLatency(0.75), FixedTokens(100, 50), streams.llm_latency,
                           streams.llm_tokens, concurrency=concurrency, discipline=discipline)

    return dataclasses.replace(cfg, make_endpoint=make_endpoint)


SEEDS = [episode_seed_key("test", 0, e) for e in range(12)]


@pytest.mark.parametrize("robots,concurrency,discipline", [
    (1, 1, "fifo"), (3, 1, "fifo"), (4, 2, "fifo"), (3, 1, "priority")])
def test_batched_driving_equals_one_world_at_a_time(robots, concurrency, discipline):
    cfg = fleet_config(robots, concurrency, discipline)
    ref = [records(_one_at_a_time(cfg, s)) for s in SEEDS]
    assert len({str(r) for r in ref}) > 1 and all(len(r) == robots for r in ref)
    assert robots == 1 or sum(r["llm_wait_s"] for rs in ref for r in rs) > 0  # contention
    for batch in (1, 5, 64):
        assert [records(r) for r in run_episodes(cfg, SEEDS, _by_obs, batch=batch)] == ref
    if robots == 1:  # one robot: the driven episodes are the inline ones
        inline = [records(World(cfg, s, [_ObsDecider()]).run()) for s in SEEDS]
        assert inline == ref


def test_in_a_fleet_driven_robots_go_on_after_the_events_already_due():
    # An answered robot goes on after the events already due at its decision instant (a
    # slot released then, another robot's grant), an inline one at once. Here FIFO slots hide
    # it; by priority, a robot deciding as a slot frees can be served in another order.
    for discipline, differ in (("fifo", False), ("priority", True)):
        cfg = fleet_config(3, 1, discipline)
        driven = [records(_one_at_a_time(cfg, s)) for s in SEEDS]
        inline = [records(World(cfg, s, [_ObsDecider() for _ in range(3)]).run()) for s in SEEDS]
        assert (driven != inline) == differ
        assert driven == [records(_one_at_a_time(cfg, s)) for s in SEEDS]  # deterministic


class _ObsDecider:
    """``_by_obs`` as an inline decider."""

    name = "by_obs"

    def reset(self, episode=None):
        pass

    def decide(self, ctx):
        return _by_obs(ctx.obs()[None], np.array([ctx.feasible]))[0]


def test_run_episodes_reports_the_failing_episode():
    cfg = tiny_config(SURE_DELIVERY)
    seeds = [episode_seed_key("test", 0, e) for e in range(3)]
    seen = []

    def decide(obs, masks):  # the third answer is no action: the robot's process raises
        seen.append(len(obs))
        return [ACT if len(seen) != 3 else None] * len(obs)

    with pytest.raises(TypeError):
        run_episodes(cfg, seeds, decide, batch=2,
                     on_error=lambda i, exc: seen.append(("episode", i, type(exc))))
    assert seen == [2, 2, 2, ("episode", 0, TypeError)]
    with pytest.raises(ValueError, match="batch"):
        run_episodes(cfg, seeds, decide, batch=0)


def test_sim_exports_its_public_names():
    assert {"World", "WorldConfig", "LLMEndpoint", "Budget", "TASKS", "WorldDriver",
            "run_episodes", "ACT", "ACTION_NAMES", "make_latency_model"} <= set(sim.__all__)
    assert all(hasattr(sim, name) for name in sim.__all__)


def test_a_shock_due_at_a_decision_instant_runs_before_the_driven_decision():
    # The one difference with one robot, on a degenerate config: a shock at exactly t = 1.0
    # (the end of the 1 s navigate). The shock's timeout was scheduled at t = 0 before the
    # driven robot's first timeout (which waited for the first answer), so it runs first and
    # the robot decides on the cut budget; the inline robot's timeout came first, so it
    # decides (and reserves) before the cut. Budgets never overdraw either way.
    cfg = tiny_config(SURE_DELIVERY, budget={"tokens": 2000,
                                             "shocks": [{"fraction": 0.9, "window_s": [1.0, 1.0]}]})
    drv = WorldDriver(cfg, np.random.SeedSequence(0))
    seen = []
    while waiting := drv.advance():
        [w] = waiting
        seen.append((w.ctx.now, w.ctx.budget_left, w.ctx.feasible[FULL_REASONING]))
        drv.answer(w, FULL_REASONING if w.ctx.step == 1 else ACT)
    [rec] = drv.records()
    assert seen[1] == (1.0, pytest.approx(0.1), False)
    assert (rec.shock_time_s, rec.downgraded, rec.ri) == (1.0, 1, 0)
    inline = ScriptedDecider({1: FULL_REASONING})
    [ref] = World(cfg, np.random.SeedSequence(0), [inline]).run()
    assert (inline.seen[1]["now"], inline.seen[1]["budget_left"]) == (1.0, 1.0)
    assert (ref.shock_time_s, ref.downgraded, ref.ri) == (1.0, 0, 1)
