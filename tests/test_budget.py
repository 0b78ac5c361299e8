"""Budget: reserve/settle arithmetic, infeasible THINK downgraded to ACT, shocks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import SURE_NAVIGATION, ScriptedDecider, tiny_config

from rarrl_des.scenario import scenario_from_dict, world_config
from rarrl_des.sim.actions import ACT, FULL_REASONING, action_index
from rarrl_des.sim.budget import Budget
from rarrl_des.sim.rng import episode_seed_sequence
from rarrl_des.sim.world import World

PLAN1 = action_index(0, 1)
# FixedTokens in the tiny world: 100 prompt + 50 completion; worst case 100 + max_tokens.
FULL_WORST = 2 * (100 + 512)  # 1224 reserved by THINK(planner+verifier, 2)
FULL_ACTUAL = 2 * 150  # 300 charged


def run(cfg, decider, seed=0):
    world = World(cfg, np.random.SeedSequence(seed), [decider], record_steps=True)
    [rec] = world.run()
    return world, rec


# --- the Budget object ------------------------------------------------------------------


def test_reserve_and_settle_arithmetic():
    b = Budget(1000)
    assert (b.total, b.remaining, b.reserved, b.spent, b.fraction_left) == (1000, 1000, 0, 0, 1.0)
    assert b.can_afford(1000) and not b.can_afford(1000.5)
    b.reserve(600)
    assert (b.remaining, b.reserved, b.fraction_left) == (400, 600, 1.0)
    b.settle(600, 250)
    assert (b.remaining, b.reserved, b.spent, b.fraction_left) == (750, 0, 250, 0.75)
    b.reserve(750)
    b.settle(750, 750)  # spending the whole reservation is allowed
    assert (b.remaining, b.reserved, b.spent) == (0, 0, 1000)


def test_budget_refuses_what_it_cannot_cover():
    for bad in (0, -1, math.nan):
        with pytest.raises(ValueError):
            Budget(bad)
    b = Budget(100)
    with pytest.raises(ValueError):
        b.reserve(101)
    b.reserve(50)
    with pytest.raises(ValueError):
        b.settle(50, 51)  # a call may never spend more than it reserved
    assert b.remaining == 50 and b.reserved == 50


def test_shock_cuts_only_the_unreserved_remainder():
    b = Budget(1000)
    b.reserve(400)  # a call in flight
    cut = b.shock(now=3.5, fraction=0.5)
    assert cut == 300 and b.remaining == 300 and b.reserved == 400
    assert (b.shock_times, b.shock_cuts) == ([3.5], [300])
    b.settle(400, 400)  # even the worst case of the call in flight still fits
    assert b.remaining == 300 and b.spent == 400
    b.shock(now=9.0, fraction=1.0)
    assert b.remaining == 0 and not b.can_afford(1)


# --- infeasible THINK is downgraded -----------------------------------------------------


def test_infeasible_think_is_downgraded_to_act_exactly():
    # 3000 tokens; each full THINK reserves 1224 and costs 300: feasible while >= 1224 is
    # left, i.e. 3000, 2700, ..., 1500 -> exactly 6 THINKs, then 4 downgrades (10 steps).
    cfg = tiny_config(SURE_NAVIGATION, budget={"tokens": 3000})
    dec = ScriptedDecider(default=FULL_REASONING)
    world, rec = run(cfg, dec)
    assert (rec.steps, rec.ri, rec.downgraded, rec.tokens) == (10, 6, 4, 6 * FULL_ACTUAL)
    assert rec.budget_left == 3000 - 6 * FULL_ACTUAL == 1200
    assert [s.action for s in world.agents[0].steps] == ["THINK(planner+verifier,2)"] * 6 + ["ACT"] * 4
    # The decider was told: FULL became infeasible, a cheaper THINK (356 tokens) stayed feasible.
    assert [s["feasible"][FULL_REASONING] for s in dec.seen] == [True] * 6 + [False] * 4
    assert all(s["feasible"][PLAN1] and s["feasible"][ACT] for s in dec.seen)


def test_a_budget_below_any_call_downgrades_every_think():
    cfg = tiny_config(SURE_NAVIGATION, budget={"tokens": 200})
    _, rec = run(cfg, ScriptedDecider(default=PLAN1))  # worst case 356 > 200
    assert (rec.ri, rec.downgraded, rec.tokens, rec.n_calls, rec.budget_left) == (0, 10, 0, 0, 200)
    assert rec.success  # acting still completes the (sure) task


def test_paper_preset_masks_the_other_thinks():
    cfg = tiny_config(SURE_NAVIGATION, reasoning={"actions": "paper"})
    dec = ScriptedDecider({0: action_index(1, 2), 1: PLAN1, 2: FULL_REASONING})
    _, rec = run(cfg, dec)
    assert (rec.ri, rec.downgraded) == (2, 1)  # THINK(verifier,2) is not in the preset


# --- shocks -----------------------------------------------------------------------------


def test_shock_cuts_the_remainder_at_the_drawn_time():
    cfg = tiny_config(SURE_NAVIGATION, budget={"tokens": 5000,
                                               "shocks": [{"fraction": 0.5, "window_s": [2.2, 2.2]}]})
    world, rec = run(cfg, ScriptedDecider({0: FULL_REASONING}))
    # step 0: [0, 1.5] thinking, [1.5, 2.5] navigating; then plain navigates of 1 s.
    # The shock at 2.2 s halves what is left after the THINK: (5000 - 300) / 2.
    b = world.agents[0].budget
    assert b.shock_times == [2.2] and b.shock_cuts == [2350.0]
    assert rec.shock_time_s == 2.2 and rec.budget_left == 2350.0
    assert (rec.steps_before_shock, rec.steps_after_shock) == (1, 9)


def test_shock_while_a_call_is_in_flight_spares_its_reservation():
    cfg = tiny_config(SURE_NAVIGATION, budget={"tokens": 5000,
                                               "shocks": [{"fraction": 0.5, "window_s": [0.5, 0.5]}]})
    dec = ScriptedDecider({0: FULL_REASONING, 3: FULL_REASONING})
    world, rec = run(cfg, dec)
    # At 0.5 s the planner call is in flight with 1224 reserved: the cut is half of 3776.
    b = world.agents[0].budget
    assert b.shock_cuts == [1888.0]
    after_first = 5000 - 1888 - FULL_ACTUAL
    assert dec.seen[1]["budget_left"] == pytest.approx(after_first / 5000)
    assert rec.budget_left == after_first - FULL_ACTUAL == 2512
    assert (rec.ri, rec.ri_before_shock, rec.ri_after_shock) == (2, 1, 1)
    # step 0 started before the shock, so it counts before it
    assert (rec.steps_before_shock, rec.steps_after_shock) == (1, 9)


def test_a_shock_can_make_the_next_think_infeasible():
    # 2000 tokens: after one THINK 1700 are left (>= 1224); a full cut at 2.0 s leaves none.
    cfg = tiny_config(SURE_NAVIGATION, budget={"tokens": 2000,
                                               "shocks": [{"fraction": 1.0, "window_s": [2.0, 2.0]}]})
    _, rec = run(cfg, ScriptedDecider(default=FULL_REASONING))
    assert (rec.ri, rec.downgraded, rec.budget_left, rec.tokens) == (1, 9, 0.0, FULL_ACTUAL)


def test_a_shock_after_the_episode_has_no_effect():
    cfg = tiny_config(SURE_NAVIGATION, budget={"tokens": 5000,
                                               "shocks": [{"fraction": 0.5, "window_s": [50, 50]}]})
    world, rec = run(cfg, ScriptedDecider())
    assert rec.time_s == 10.0 and math.isnan(rec.shock_time_s)
    assert world.agents[0].budget.shock_cuts == [] and rec.budget_left == 5000


def test_shock_times_are_drawn_in_the_window_and_shared_by_policies():
    d = {"task": {"kind": "delivery", "horizon": 50}, "policies": [{"kind": "never"}],
         "budget": {"tokens": 4000, "shocks": [{"fraction": 0.5, "window_s": [2.0, 6.0]}]}}
    cfg = world_config(scenario_from_dict(d))
    times = []
    for e in range(60):
        t = []
        for dec in (ScriptedDecider(), ScriptedDecider(default=FULL_REASONING)):
            w = World(cfg, episode_seed_sequence("test", 0, e), [dec])
            [rec] = w.run()
            t.append(w.agents[0].budget.shock_times[:1] or [math.nan])
        # An episode that outlives 6 s is shocked, at the same time for every policy.
        if not math.isnan(t[0][0]) and not math.isnan(t[1][0]):
            assert t[0] == t[1]
            times.append(t[0][0])
    assert len(times) > 20
    assert all(2.0 <= x <= 6.0 for x in times)
    assert np.std(times) > 0.5  # drawn, not fixed
