"""Invariants over random valid scenarios and random deciders (hypothesis)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd
from conftest import RandomDecider
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rarrl_des.metrics import summarize
from rarrl_des.scenario import scenario_from_dict, world_config
from rarrl_des.sim.rng import episode_seed_sequence
from rarrl_des.sim.world import World

prob = st.floats(0.0, 1.0, allow_nan=False)
small_prob = st.floats(0.0, 0.6, allow_nan=False)


@st.composite
def task_section(draw):
    kind = draw(st.sampled_from(["delivery", "navigation", "inspection", "decomposition",
                                 "structured_navigation"]))
    t = {"kind": kind, "horizon": draw(st.integers(1, 60))}
    lo = draw(st.floats(0.1, 2.0))
    t["difficulty"] = {"low": lo, "high": lo + draw(st.floats(0.0, 1.5))}
    if draw(st.booleans()):
        t["deadline_s"] = draw(st.floats(0.5, 60.0))
    if kind == "delivery":
        t.update(regions=draw(st.integers(1, 5)), p_nav=draw(small_prob), p_fp=draw(small_prob),
                 p_fn=draw(small_prob), p_manip=draw(small_prob), p_break=draw(prob),
                 wrong_delivery=draw(st.sampled_from(["fail", "retry"])))
    elif kind == "navigation":
        a = draw(st.integers(1, 8))
        t.update(legs=[a, a + draw(st.integers(0, 4))], p_complex=draw(prob),
                 p_wrong=draw(prob), p_nav=draw(small_prob), p_block=draw(small_prob),
                 detour_steps=draw(st.integers(0, 4)))
    elif kind == "inspection":
        a = draw(st.integers(1, 5))
        t.update(items=[a, a + draw(st.integers(0, 3))], p_defective=draw(prob),
                 p_fp=draw(small_prob), p_fn=draw(small_prob), p_nav=draw(small_prob))
    elif kind == "decomposition":
        a = draw(st.integers(1, 6))
        t.update(subgoals=[a, a + draw(st.integers(0, 4))], choices=draw(st.integers(2, 6)),
                 p_ambiguous=draw(prob), p_wrong_ambiguous=draw(small_prob),
                 p_exec=draw(small_prob), p_irreversible=draw(prob))
    else:
        # Small grids: generation retries until solvable, which gets slow on big dense grids.
        t.update(size=draw(st.integers(2, 10)), obstacle_density=draw(st.floats(0.0, 0.4)),
                 p_slip=draw(small_prob))
    return t


@st.composite
def scenarios(draw):
    task = draw(task_section())
    units = task["kind"] in ("decomposition", "structured_navigation") and draw(st.booleans())
    budget = draw(st.one_of(st.floats(50.0, 20_000.0),
                            st.floats(50.0, 5000.0).map(lambda x: [x, x * 2])))
    shocks = draw(st.lists(st.fixed_dictionaries({
        "fraction": prob,
        "window_s": st.tuples(st.floats(0.0, 10.0), st.floats(0.0, 10.0)).map(sorted),
    }), max_size=2))
    latency = {"inflation": draw(st.floats(0.2, 3.0)), "cv_scale": draw(st.floats(0.1, 3.0))}
    llm = {"concurrency": draw(st.integers(1, 3)), "latency": latency,
           "discipline": draw(st.sampled_from(["fifo", "priority"]))}
    if units:
        llm["tokens"] = {"model": "units"}
    if draw(st.booleans()):
        llm["faults"] = {"p_transient": draw(st.floats(0.0, 0.5)),
                         "timeout_s": draw(st.one_of(st.none(), st.floats(0.3, 3.0))),
                         "max_retries": draw(st.integers(0, 2)), "backoff_base_s": 0.1}
    return {
        "task": task,
        "robot": {"inflation": draw(st.floats(0.2, 3.0)), "cv_scale": draw(st.floats(0.0, 3.0))},
        "reasoning": {"eta_planner": draw(prob), "eta_verifier": draw(prob),
                      "plan_horizon": draw(st.integers(1, 8)),
                      "uncertainty_blend": draw(prob),
                      "actions": draw(st.sampled_from(["all", "paper"]))},
        "llm": llm,
        "budget": {"tokens": budget, "shocks": shocks},
        "fleet": {"robots": draw(st.integers(1, 3)),
                  "priority_by_robot": draw(st.booleans())},
        "policies": [{"kind": "never"}],
    }


def recording(make_endpoint, calls):
    """Wrap the endpoint so that every call's result and bound is logged."""

    def make(env, streams):
        ep = make_endpoint(env, streams)
        inner = ep.call
        attempts = 1 + (ep.faults.max_retries if ep.faults is not None else 0)

        def call(role, max_tokens, priority=0):
            res = yield from inner(role, max_tokens, priority)
            calls.append((res, attempts * ep.worst_case_tokens(role, max_tokens),
                          ep.tokens.worst_case(role, max_tokens)))
            return res

        ep.call = call
        return ep

    return make


@settings(deadline=None, max_examples=30, suppress_health_check=[HealthCheck.too_slow])
@given(data=scenarios(), seed=st.integers(0, 2**16), p_think=st.floats(0.0, 1.0))
def test_invariants_of_random_episodes(data, seed, p_think):
    scn = scenario_from_dict(data)
    calls: list = []
    cfg = world_config(scn)
    cfg = dataclasses.replace(cfg, make_endpoint=recording(cfg.make_endpoint, calls))
    rows = []
    for e in range(3):
        deciders = [RandomDecider(seed * 7 + e * 3 + i, p_think) for i in range(cfg.robots)]
        world = World(cfg, episode_seed_sequence("test", seed, e), deciders, record_steps=True)
        recs = world.run()
        assert len(recs) == cfg.robots
        for ag, rec in zip(world.agents, recs, strict=True):
            # every episode ends, within the horizon
            assert 1 <= rec.steps <= cfg.horizon
            assert rec.terminated != rec.truncated
            assert not rec.success or (rec.terminated and ag.task.success)
            if cfg.deadline_s is not None and rec.deadline_hit:
                assert rec.time_s > cfg.deadline_s and not rec.success
            # the budget never goes negative, and tokens never exceed it
            assert ag.budget.reserved == 0.0
            assert rec.budget_left >= 0.0 and ag.budget.remaining >= 0.0
            assert rec.tokens <= rec.budget_total + 1e-9
            assert rec.budget_left <= rec.budget_total - rec.tokens + 1e-6
            assert all(s.budget_left >= 0.0 for s in ag.steps)
            # counts add up
            assert rec.ri + rec.downgraded <= rec.steps
            assert rec.ri_before_shock + rec.ri_after_shock == rec.ri
            assert rec.steps_before_shock + rec.steps_after_shock == rec.steps
            assert sum(len(s.calls) for s in ag.steps) == rec.n_calls
            assert sum(s.tokens for s in ag.steps) == rec.tokens
            # time runs forward: a robot's steps tile [0, time_s]
            prev = 0.0
            for s in ag.steps:
                assert s.t_start == prev <= s.exec_start <= s.t_end
                for _role, t_req, wait, lat, _ok in s.calls:
                    assert s.t_start <= t_req and 0.0 <= wait <= lat
                    assert t_req + lat <= s.exec_start + 1e-9
                prev = s.t_end
            assert prev == rec.time_s
            assert rec.llm_time_s <= rec.time_s + 1e-9
            assert 0.0 <= rec.llm_wait_s <= rec.llm_time_s + 1e-9
            if not math.isnan(rec.shock_time_s):
                lo = min(s.window_s[0] for s in cfg.shocks)
                hi = max(s.window_s[1] for s in cfg.shocks)
                assert lo <= rec.shock_time_s <= hi
            r = rec.as_dict()
            r.update(policy="random", condition="c", seed=seed, episode=e)
            rows.append(r)
    # tokens of one call: at most prompt + max_tokens (the model's worst case) per attempt
    for res, bound, per_attempt in calls:
        assert 0 <= res.tokens <= bound
        assert res.prompt_tokens + res.completion_tokens == res.tokens
        if res.attempts == 1:
            assert res.tokens <= per_attempt
        if scn.llm.tokens.model == "tokens":
            assert res.completion_tokens <= res.max_tokens
    # rates are fractions
    s = summarize(pd.DataFrame(rows), reference="random").iloc[0]
    for col in ("tsr", "rf", "re"):
        assert 0.0 <= s[col] <= 1.0, (col, s[col])
    assert np.isfinite(s["el"]) and s["el"] <= cfg.horizon
