"""Same scenario and seed, same bytes: episodes, run directories, and worker pools."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from conftest import BASELINES, SCENARIOS, RandomDecider

from rarrl_des.api import run_scenario
from rarrl_des.scenario import load_scenario, scenario_from_dict, world_config
from rarrl_des.sim.rng import episode_seed_sequence
from rarrl_des.sim.tasks import TASKS
from rarrl_des.sim.world import World

#: Small but complete: every baseline (tuning included), both conditions.
FAST = [BASELINES, "evaluation.validation_episodes=10", "evaluation.validation_seeds=1"]


def episode(cfg, seed, robots=1):
    world = World(cfg, episode_seed_sequence("test", seed, 0),
                  [RandomDecider(seed + 1000 * i) for i in range(robots)], record_steps=True)
    recs = world.run()
    return [r.as_dict() for r in recs], [s for ag in world.agents for s in ag.steps]


@pytest.mark.parametrize("kind", sorted(TASKS))
def test_same_seed_same_episode(kind):
    d = {"task": {"kind": kind}, "policies": [{"kind": "never"}], "fleet": {"robots": 2},
         "budget": {"tokens": 3000, "shocks": [{"window_s": [1.0, 8.0]}]},
         "llm": {"faults": {"p_transient": 0.2}}}
    cfg = world_config(scenario_from_dict(d))
    runs = {seed: episode(cfg, seed, robots=2) for seed in range(5)}
    for seed in range(5):
        recs, steps = episode(cfg, seed, robots=2)
        assert recs == runs[seed][0]
        assert steps == runs[seed][1]  # the full event log, times and calls included
    assert len({str(r[0]) for r in runs.values()}) == 5


@pytest.mark.slow
def test_same_scenario_same_summary_bytes(tmp_path):
    scn = load_scenario(SCENARIOS / "budget_shock.yaml", FAST)
    a = run_scenario(scn, tmp_path / "a", seeds=2, episodes=8)
    b = run_scenario(load_scenario(SCENARIOS / "budget_shock.yaml", FAST), tmp_path / "b",
                     seeds=2, episodes=8)
    assert (tmp_path / "a" / "summary.csv").read_bytes() == (tmp_path / "b" / "summary.csv").read_bytes()
    assert (tmp_path / "a" / "scenario.resolved.yaml").read_bytes() == (
        tmp_path / "b" / "scenario.resolved.yaml").read_bytes()
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "a" / "episodes.parquet"),
                                  pd.read_parquet(tmp_path / "b" / "episodes.parquet"))
    assert a.tuned == b.tuned
    # A different base seed gives different episodes (the test above is not vacuous).
    c = run_scenario(load_scenario(SCENARIOS / "budget_shock.yaml",
                                   FAST + ["evaluation.base_seed=7"]), seeds=2, episodes=8)
    assert not c.episodes["time_s"].equals(a.episodes["time_s"])


@pytest.mark.slow
def test_resolved_scenario_reproduces_the_run(tmp_path):
    scn = load_scenario(SCENARIOS / "runtime_delivery.yaml", FAST + ["task.horizon=20"])
    a = run_scenario(scn, tmp_path / "a", seeds=1, episodes=6)
    again = load_scenario(tmp_path / "a" / "scenario.resolved.yaml")
    b = run_scenario(again, seeds=1, episodes=6)
    pd.testing.assert_frame_equal(a.summary, b.summary)


@pytest.mark.slow
def test_two_workers_give_the_same_summary_as_one():
    scn = load_scenario(SCENARIOS / "budget_shock.yaml", FAST)
    one = run_scenario(scn, seeds=2, episodes=9, workers=1)
    two = run_scenario(scn, seeds=2, episodes=9, workers=2)
    assert one.summary.to_csv(index=False) == two.summary.to_csv(index=False)
    pd.testing.assert_frame_equal(one.episodes, two.episodes)
    assert one.tuned == two.tuned


def test_crn_policies_see_the_same_episodes():
    """Every policy row of a run covers the same (condition, seed, episode) keys."""
    scn = load_scenario(SCENARIOS / "budget_shock.yaml", FAST)
    res = run_scenario(scn, seeds=2, episodes=5)
    keys = {p: set(map(tuple, g[["condition", "seed", "episode", "robot"]].to_numpy()))
            for p, g in res.episodes.groupby("policy")}
    assert len({frozenset(k) for k in keys.values()}) == 1
    e = res.episodes
    diff = e.groupby(["condition", "seed", "episode"])["difficulty"].nunique()
    assert (diff == 1).all()  # the latent difficulty is shared by every policy
    assert np.isfinite(e["difficulty"]).all()
