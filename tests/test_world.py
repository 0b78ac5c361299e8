"""The decision loop as exact SimPy traces, guidance lifetimes, and the reasoning gain."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SURE_DELIVERY, SURE_NAVIGATION, RandomDecider, ScriptedDecider, tiny_config

from rarrl_des.scenario import scenario_from_dict, world_config
from rarrl_des.sim.actions import ACT, FULL_REASONING, action_index
from rarrl_des.sim.tasks import TASKS
from rarrl_des.sim.world import World

PLAN1, PLAN2 = action_index(0, 1), action_index(0, 2)
VERIFY1, VERIFY2 = action_index(1, 1), action_index(1, 2)


def run(cfg, deciders, seed=0, record_steps=True):
    if not isinstance(deciders, list):
        deciders = [deciders]
    world = World(cfg, np.random.SeedSequence(seed), deciders, record_steps=record_steps)
    recs = world.run()
    return world, recs


def record_guidance(world):
    """Wrap robot 0's task so that every executed step logs the alphas it was given."""
    agent = world.agents[0]
    task = agent.task
    log = []
    inner = task.step

    def step(guidance, u, rng):
        log.append({"t": world.env.now, "u": u, "plan": guidance.planner_alpha(u),
                    "verify": guidance.verifier_alpha(u)})
        return inner(guidance, u, rng)

    task.step = step
    return log


# --- exact traces -----------------------------------------------------------------------


def test_trace_no_reasoning_is_the_sum_of_action_durations():
    cfg = tiny_config(SURE_DELIVERY)
    world, [rec] = run(cfg, ScriptedDecider())
    steps = world.agents[0].steps
    assert [(s.t_start, s.t_end, s.executed, s.action) for s in steps] == [
        (0.0, 1.0, "navigate(0)", "ACT"),
        (1.0, 1.5, "inspect(0)", "ACT"),
        (1.5, 1.75, "pick(0)", "ACT"),
        (1.75, 2.75, "deliver(0)", "ACT"),
    ]
    assert all(s.calls == [] and s.exec_start == s.t_start for s in steps)
    assert rec.success and rec.terminated and not rec.truncated
    assert (rec.steps, rec.time_s, rec.tokens, rec.ri, rec.n_calls) == (4, 2.75, 0, 0, 0)
    assert rec.return_ == pytest.approx(1.0 - 2.75 / 60.0, abs=1e-12)


def test_trace_full_reasoning_thinks_sequentially_before_acting():
    cfg = tiny_config(SURE_DELIVERY, latency_s=0.75)
    world, [rec] = run(cfg, ScriptedDecider(default=FULL_REASONING))
    steps = world.agents[0].steps
    # Each step: planner [t, t+.75], verifier [t+.75, t+1.5], then the action.
    expected = [(0.0, 1.5, 2.5, "navigate(0)"), (2.5, 4.0, 4.5, "inspect(0)"),
                (4.5, 6.0, 6.25, "pick(0)"), (6.25, 7.75, 8.75, "deliver(0)")]
    for s, (t0, t_exec, t1, executed) in zip(steps, expected, strict=True):
        assert s.action == "THINK(planner+verifier,2)"
        assert (s.t_start, s.exec_start, s.t_end, s.executed) == (t0, t_exec, t1, executed)
        (r1, q1, w1, l1, ok1), (r2, q2, w2, l2, ok2) = s.calls
        assert (r1, q1, w1, l1, ok1) == ("planner", t0, 0.0, 0.75, True)
        assert (r2, q2, w2, l2, ok2) == ("verifier", t0 + 0.75, 0.0, 0.75, True)
        assert s.tokens == 300
    assert (rec.steps, rec.time_s, rec.llm_time_s, rec.llm_wait_s) == (4, 8.75, 6.0, 0.0)
    assert (rec.tokens, rec.n_calls, rec.ri, rec.ri_planner, rec.ri_verifier) == (1200, 8, 4, 4, 4)
    assert rec.budget_left == rec.budget_total - 1200
    # The reward charges the whole step (thinking included): lam * dt / t_ref per step.
    assert rec.return_ == pytest.approx(1.0 - 8.75 / 60.0, abs=1e-12)


def test_thinking_happens_before_the_action_it_guides():
    cfg = tiny_config(SURE_DELIVERY, latency_s=0.75)
    world = World(cfg, np.random.SeedSequence(0), [ScriptedDecider({1: VERIFY2})],
                  record_steps=True)
    log = record_guidance(world)
    world.run()
    # The task's step for decision 1 runs once the verifier has answered (t = 1.0 + 0.75).
    assert [e["t"] for e in log] == [0.0, 1.75, 2.25, 2.5]
    assert [e["verify"] > 0 for e in log] == [False, True, False, False]


@pytest.mark.parametrize("robots,concurrency", [(1, 1), (3, 1), (3, 2)])
def test_planner_then_verifier_are_sequential_calls(robots, concurrency):
    """THINK(planner+verifier): the verifier is requested when the planner answers, even
    when robots queue for the endpoint's slots (calibrated, random latency)."""
    d = {"task": {"kind": "delivery"}, "policies": [{"kind": "always"}],
         "budget": {"tokens": 10**7}, "fleet": {"robots": robots},
         "llm": {"concurrency": concurrency}}
    cfg = world_config(scenario_from_dict(d))
    n_think = 0
    saw_wait = False
    for seed in range(8):
        world, _ = run(cfg, [ScriptedDecider(default=FULL_REASONING) for _ in range(robots)], seed)
        for ag in world.agents:
            prev_end = 0.0
            for s in ag.steps:
                assert s.t_start == prev_end  # a robot's steps follow each other
                (r1, q1, w1, l1, _), (r2, q2, w2, l2, _) = s.calls
                assert (r1, r2) == ("planner", "verifier")
                assert q1 == s.t_start
                assert q2 == pytest.approx(q1 + l1, abs=1e-9)
                assert s.exec_start == pytest.approx(q2 + l2, abs=1e-9)
                assert s.t_end > s.exec_start
                saw_wait |= w1 > 0 or w2 > 0
                n_think += 1
                prev_end = s.t_end
    assert n_think > 20
    # Three robots on one slot must queue; one robot alone never does.
    assert saw_wait == (robots > concurrency)


def test_deadline_ends_the_episode_as_a_failure():
    cfg = tiny_config({**SURE_DELIVERY, "deadline_s": 1.2})
    world, [rec] = run(cfg, ScriptedDecider())
    assert (rec.steps, rec.time_s) == (2, 1.5)  # the step ending past 1.2 s is the last
    assert rec.deadline_hit and rec.truncated and not rec.terminated and not rec.success


def test_deadline_lets_the_step_in_flight_finish_its_calls_and_its_action():
    """The deadline (1.2 s) passes during step 1's planner call (1.0-1.75 s): nothing is
    interrupted. The verifier is still requested after the deadline (1.75-2.5 s), the action
    still runs (inspect, 2.5-3.0 s), and the episode ends when that step ends: 1.8 s late,
    both calls counted and charged."""
    cfg = tiny_config({**SURE_DELIVERY, "deadline_s": 1.2}, latency_s=0.75)
    world, [rec] = run(cfg, ScriptedDecider({1: FULL_REASONING}))
    steps = world.agents[0].steps
    assert [(s.t_start, s.exec_start, s.t_end, s.executed) for s in steps] == [
        (0.0, 0.0, 1.0, "navigate(0)"), (1.0, 2.5, 3.0, "inspect(0)")]
    assert [(c[0], c[1], c[3]) for c in steps[1].calls] == [("planner", 1.0, 0.75),
                                                             ("verifier", 1.75, 0.75)]
    assert (rec.steps, rec.time_s, rec.llm_time_s, rec.tokens, rec.n_calls) == (2, 3.0, 1.5, 300, 2)
    assert (rec.deadline_hit, rec.truncated, rec.terminated, rec.success) == (True, True, False, False)
    assert rec.return_ == pytest.approx(-3.0 / 60.0, abs=1e-12)  # time only: no success


def test_deadline_a_task_completed_in_the_late_step_is_no_success():
    """Full reasoning delivers at 8.75 s (see the exact trace above); with a deadline of 8 s the
    task is done in the step that ends late: recorded as truncated, not terminated, and the
    success reward is not paid."""
    cfg = tiny_config({**SURE_DELIVERY, "deadline_s": 8.0}, latency_s=0.75)
    world, [rec] = run(cfg, ScriptedDecider(default=FULL_REASONING))
    assert world.agents[0].task.done and world.agents[0].task.success
    assert (rec.steps, rec.time_s) == (4, 8.75)
    assert (rec.deadline_hit, rec.truncated, rec.terminated, rec.success) == (True, True, False, False)
    assert rec.return_ == pytest.approx(-8.75 / 60.0, abs=1e-12)


@pytest.mark.parametrize("deadline,steps,success", [(1.0, 2, False), (2.75, 4, True)])
def test_deadline_is_passed_only_after_it(deadline, steps, success):
    """``now > deadline_s``: a step ending exactly at the deadline is on time (the next step
    still starts; delivery without thinking ends at 2.75 s)."""
    cfg = tiny_config({**SURE_DELIVERY, "deadline_s": deadline})
    world, [rec] = run(cfg, ScriptedDecider())
    assert (rec.steps, rec.success, rec.deadline_hit) == (steps, success, not success)


def test_horizon_truncates():
    cfg = tiny_config({**SURE_NAVIGATION, "horizon": 4})
    world, [rec] = run(cfg, ScriptedDecider())
    assert (rec.steps, rec.time_s, rec.truncated, rec.terminated, rec.success) == (
        4, 4.0, True, False, False)


# --- guidance lifetimes -----------------------------------------------------------------


@pytest.mark.parametrize("horizon", [1, 3, 5])
def test_plan_guidance_lasts_exactly_plan_horizon_steps(horizon):
    cfg = tiny_config(SURE_NAVIGATION, reasoning={"plan_horizon": horizon, "eta_planner": 0.9})
    dec = ScriptedDecider({0: PLAN2})
    world = World(cfg, np.random.SeedSequence(0), [dec], record_steps=True)
    log = record_guidance(world)
    [rec] = world.run()
    assert rec.steps == 10
    planned = [e["plan"] > 0 for e in log]
    assert planned == [True] * horizon + [False] * (10 - horizon)
    for e in log[:horizon]:
        assert e["plan"] == pytest.approx(0.9 * 1.0 * e["u"])  # eta * g(2) * u
    assert all(e["verify"] == 0.0 for e in log)
    # What the decider saw before each decision: the plan's remaining steps.
    seen = [s["plan_steps_left"] for s in dec.seen]
    assert seen == [0] + list(range(horizon - 1, 0, -1)) + [0] * (10 - horizon)
    assert [s["guidance_active"] for s in dec.seen] == [False] + [True] * (horizon - 1) + [False] * (10 - horizon)


def test_a_new_plan_restarts_the_horizon_and_level_sets_strength():
    cfg = tiny_config(SURE_NAVIGATION, reasoning={"plan_horizon": 3, "eta_planner": 0.8,
                                                  "g1": 0.5})
    world = World(cfg, np.random.SeedSequence(0), [ScriptedDecider({0: PLAN2, 2: PLAN1})],
                  record_steps=True)
    log = record_guidance(world)
    world.run()
    assert [e["plan"] > 0 for e in log] == [True] * 5 + [False] * 5
    strengths = [e["plan"] / e["u"] for e in log[:5]]
    assert strengths == pytest.approx([0.8, 0.8, 0.4, 0.4, 0.4])  # g(1) = 0.5, g(2) = 1


def test_verifier_guidance_lasts_exactly_one_step():
    cfg = tiny_config(SURE_NAVIGATION, reasoning={"eta_verifier": 0.7, "g1": 0.5})
    world = World(cfg, np.random.SeedSequence(0),
                  [ScriptedDecider({2: VERIFY2, 6: VERIFY1})], record_steps=True)
    log = record_guidance(world)
    world.run()
    verified = [e["verify"] > 0 for e in log]
    assert verified == [i in (2, 6) for i in range(10)]
    assert log[2]["verify"] == pytest.approx(0.7 * log[2]["u"])
    assert log[6]["verify"] == pytest.approx(0.35 * log[6]["u"])
    assert all(e["plan"] == 0.0 for e in log)


def test_failed_calls_give_no_guidance():
    cfg = tiny_config(SURE_NAVIGATION, latency_s=None,
                      llm={"faults": {"p_transient": 1.0, "max_retries": 0}})
    world = World(cfg, np.random.SeedSequence(0), [ScriptedDecider({0: FULL_REASONING})],
                  record_steps=True)
    log = record_guidance(world)
    [rec] = world.run()
    assert (rec.ri, rec.n_calls, rec.n_failed_calls, rec.ri_planner, rec.ri_verifier) == (1, 2, 2, 0, 0)
    assert all(e["plan"] == 0.0 and e["verify"] == 0.0 for e in log)
    assert rec.tokens == 2 * 120  # the prompts were read, no completion came back


# --- the reasoning gain -----------------------------------------------------------------


@pytest.mark.parametrize("kind", sorted(TASKS))
def test_with_eta_zero_thinking_changes_no_outcome(kind):
    """eta = 0: alpha = 0 for every role, so THINK only costs time and tokens."""
    d = {"task": {"kind": kind}, "policies": [{"kind": "never"}],
         "reasoning": {"eta_planner": 0.0, "eta_verifier": 0.0}, "budget": {"tokens": 10**6}}
    if kind in ("decomposition", "structured_navigation"):
        d["llm"] = {"tokens": {"model": "units"}}
    cfg = world_config(scenario_from_dict(d))
    for seed in range(25):
        _, [never] = run(cfg, ScriptedDecider(), seed, record_steps=False)
        _, [always] = run(cfg, ScriptedDecider(default=FULL_REASONING), seed, record_steps=False)
        _, [rand] = run(cfg, RandomDecider(seed), seed, record_steps=False)
        for other in (always, rand):
            assert (other.success, other.steps, other.failures, other.progress) == (
                never.success, never.steps, never.failures, never.progress)
        assert always.tokens > 0 and always.ri == always.steps and never.tokens == 0
        assert always.time_s > never.time_s


@pytest.mark.slow
def test_verifier_cuts_pick_failures_by_alpha_end_to_end():
    """P_fail_think = (1 - eta * g(c) * u) * P_fail_exec, measured through the World.

    Pick stage: u = u_pick = 0.8 exactly (uncertainty_blend 0), p_manip 0.9, difficulty 1,
    grasps are retried (p_break 0). A decider verifies at every pick (level c), else acts.
    """
    task = {**SURE_DELIVERY, "p_manip": 0.9, "p_break": 0.0, "u_pick": 0.8, "horizon": 400}
    cfg = tiny_config(task, latency_s=None, reasoning={"uncertainty_blend": 0.0,
                                                       "eta_verifier": 0.9, "g1": 0.6})

    class VerifyPicks:
        name = "verify_picks"

        def __init__(self, action):
            self.action = action

        def reset(self, episode=None):
            pass

        def decide(self, ctx):
            return self.action if (self.action and ctx.stage_name == "pick") else ACT

    n = 1200
    for action, alpha in ((ACT, 0.0), (VERIFY1, 0.9 * 0.6 * 0.8), (VERIFY2, 0.9 * 1.0 * 0.8)):
        fails = picks = 0
        for seed in range(n):
            _, [rec] = run(cfg, VerifyPicks(action), seed, record_steps=False)
            assert rec.success  # every other step is sure; the grasp is retried until it holds
            fails += rec.failures
            picks += rec.failures + 1
        p = (1.0 - alpha) * 0.9
        p_hat = fails / picks
        se = np.sqrt(p * (1 - p) / picks)
        assert abs(p_hat - p) < 4 * se, (action, p_hat, p, se)


def test_uncertainty_blends_the_stage_with_recent_failures():
    """u = 1 - (1 - u_stage) * (1 - blend * failures among the last k steps / k)."""
    task = {"kind": "delivery", "regions": 3, "p_manip": 0.6, "p_break": 0.0, "p_nav": 0.4,
            "horizon": 40, "u_pick": 0.7, "u_deliver": 0.2, "u_search_floor": 0.3}
    cfg = tiny_config(task, reasoning={"uncertainty_blend": 0.6}, observation={"history_k": 4})
    u_stage = {"inspect": 1.0, "pick": 0.7, "deliver": 0.2}
    checked = 0
    for seed in range(10):
        world, _ = run(cfg, RandomDecider(seed), seed)
        steps = world.agents[0].steps
        for i, s in enumerate(steps):
            fails = sum(x.failed for x in steps[max(0, i - 4):i])
            if s.stage in u_stage:
                expected = 1 - (1 - u_stage[s.stage]) * (1 - 0.6 * fails / 4)
                assert s.u == pytest.approx(expected, abs=1e-12), (seed, i)
                checked += 1
            else:  # search: max(floor, belief entropy), then blended
                assert s.u >= 1 - (1 - 0.3) * (1 - 0.6 * fails / 4) - 1e-12
    assert checked > 50
