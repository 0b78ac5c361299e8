"""Issue 25's rules and observations: the exhaustive stage-rule search, tuning on a mix of
worlds, the switched rule, and the privileged and blind variants."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from rarrl_des.errors import UserError
from rarrl_des.experiment import plan as plan_module
from rarrl_des.experiment import run_scenario
from rarrl_des.experiment.plan import make_plan, search_tables
from rarrl_des.policies.factory import make_decider, tunable_grid
from rarrl_des.policies.stage_rule import (
    StageRuleDecider,
    coordinate_search,
    exhaustive_search,
    table_params,
)
from rarrl_des.policies.switched_rule import SwitchedRuleDecider, switched_params
from rarrl_des.scenario import (
    condition_scenarios,
    load_scenario,
    scenario_from_dict,
    world_config,
)
from rarrl_des.sim.actions import ACT, ACTION_NAMES, action_index
from rarrl_des.sim.rng import episode_seed_key
from rarrl_des.sim.world import World

PLANNER1, PLANNER2 = action_index("planner", 1), action_index("planner", 2)
ACTIONS3 = ["ACT", "THINK(planner,1)", "THINK(planner,2)"]


def test_exhaustive_finds_what_coordinate_misses_and_keeps_the_first_of_equals():
    # Thinking pays only at both stages together and only at action 2: from every uniform
    # start, one change at a time never helps (a local optimum at ACT everywhere).
    def score(ts):
        return [1.0 if t == (2, 1) else 0.5 if t == (0, 0) else 0.0 for t in ts]

    assert coordinate_search(2, [0, 1, 2], score).table == (0, 0)
    calls: list[int] = []

    def counted(ts):
        calls.append(len(ts))
        return score(ts)

    found = exhaustive_search(2, [0, 1, 2], counted, batch=4)
    assert (found.table, found.score, found.evaluations) == ((2, 1), 1.0, 9)
    assert calls == [4, 4, 1]
    assert exhaustive_search(2, [0, 1], lambda ts: [0.0] * len(ts)).table == (0, 0)
    with pytest.raises(ValueError, match=r"7\^6 = 117,649 tables"):
        exhaustive_search(6, list(range(7)), score)


def known_world(policies, **extra):
    """tests/test_stage_rule.py's known world: the best table is
    ``{routine: ACT, ambiguous: THINK(planner,2)}``."""
    return scenario_from_dict({
        "name": "known_stage_rule",
        "task": {"kind": "decomposition", "subgoals": [6, 6], "p_ambiguous": 0.5,
                 "p_wrong_routine": 0.0, "p_exec": 0.0, "p_wrong_ambiguous": 0.8,
                 "p_irreversible": 1.0, "u_ambiguous": 1.0,
                 "difficulty": {"low": 1.0, "high": 1.0}},
        "reasoning": {"g1": 0.3, "g2": 1.0, "plan_horizon": 1},
        "llm": {"latency": {"dist": "lognormal", "mean_s": 0.05, "p95_s": 0.08}},
        "budget": {"tokens": 20000},
        "reward": {"lam_tokens": 0.5, "t_ref_s": 30.0},
        "policies": policies,
        "evaluation": {"seeds": 1, "episodes": 2, "validation_seeds": 1,
                       "validation_episodes": 30},
        **extra,
    })


def validation_means(scn, tables, worlds=None, episodes=30):
    """Mean validation return of each table; ``worlds``: the episodes split among them."""
    cfgs = [world_config(w) for w in (worlds or [scn])]
    n = len(cfgs)
    out = {}
    for t in tables:
        d = StageRuleDecider.from_params(table_params(("routine", "ambiguous"), t))
        rets = [r.return_ for k, cfg in enumerate(cfgs)
                for e in range(k * episodes // n, (k + 1) * episodes // n)
                for r in World(cfg, episode_seed_key("validation", 0, e), [d]).run()]
        out[t] = float(np.mean(rets))
    return out


def test_exhaustive_tuning_picks_the_argmax_of_every_table_on_the_validation_episodes():
    scn = known_world([{"kind": "stage_rule", "search": "exhaustive", "actions": ACTIONS3}])
    res = run_scenario(scn)
    means = validation_means(scn, itertools.product([ACT, PLANNER1, PLANNER2], repeat=2))
    best = max(means, key=means.get)
    assert best == (ACT, PLANNER2)
    assert res.tuned["stage_rule"] == table_params(("routine", "ambiguous"), best)
    assert search_tables(make_plan(scn)) == {"stage_rule": 9}


def test_an_exhaustive_search_too_large_is_refused_before_anything_runs(monkeypatch):
    monkeypatch.setattr(plan_module, "MAX_EXHAUSTIVE_TABLES", 8)
    scn = known_world([{"kind": "never"}, {"kind": "stage_rule", "search": "exhaustive",
                                           "actions": ACTIONS3}])
    with pytest.raises(UserError, match=r"policies\[1\]\.search: exhaustive over 3\^2 = 9 "
                                        r"tables, more than 8"):
        make_plan(scn)


MIX = {"training": {"randomize": {"llm.latency.inflation": [1, 3]}}}


def test_tune_on_mix_splits_the_validation_episodes_over_the_randomize_grid():
    scn = known_world([{"kind": "stage_rule", "search": "exhaustive", "actions": ACTIONS3,
                        "tune_on": "mix"}], **MIX)
    plan = make_plan(scn)
    assert list(plan.mix) == [f"(mix {k})" for k in range(1, 6)]
    assert [w.llm.latency.inflation for w in plan.mix.values()] == [1.0, 1.5, 2.0, 2.5, 3.0]
    assert plan.rule_worlds(plan.policies[0]) == list(plan.mix)
    res = run_scenario(scn)
    means = validation_means(scn, itertools.product([ACT, PLANNER1, PLANNER2], repeat=2),
                             worlds=list(plan.mix.values()))
    assert res.tuned["stage_rule"] == table_params(("routine", "ambiguous"),
                                                   max(means, key=means.get))
    assert list(res.summary["condition"].unique()) == ["default"]  # the mix is not reported
    with pytest.raises(UserError, match=r"policies\[0\]\.tune_on: mix needs a training"):
        make_plan(known_world([{"kind": "stage_rule", "tune_on": "mix"}]))
    few = known_world([{"kind": "stage_rule", "tune_on": "mix"}], **MIX)
    few = few.model_copy(update={"evaluation": few.evaluation.model_copy(
        update={"validation_episodes": 4})})
    with pytest.raises(UserError, match=r"validation_episodes \(4\) is fewer than the 5 worlds"):
        run_scenario(few)


class Ctx:
    def __init__(self, stage_name, latency):
        self.stage_name, self.latency = stage_name, latency

    def observed_latency(self):
        return self.latency


def test_switched_rule_switches_tables_at_the_threshold():
    params = switched_params(("a", "b"), (ACT, PLANNER2), (PLANNER1, ACT), 1.5)
    assert params == {"threshold": 1.5, "a": "ACT", "b": "THINK(planner,2)",
                      "high:a": "THINK(planner,1)", "high:b": "ACT"}
    d = SwitchedRuleDecider.from_params(params)
    assert [d.decide(Ctx("b", x)) for x in (0.0, 1.49, 1.5, 3.0)] == [PLANNER2, PLANNER2, ACT, ACT]
    assert d.decide(Ctx("a", 2.0)) == PLANNER1 and d.decide(Ctx("c", 2.0)) == ACT
    cfg = known_world([{"kind": "switched_rule", "table": {"a": "ACT"},
                        "high": {"b": "THINK(planner,1)"}, "threshold": 2}]).policies[0]
    grid = tunable_grid(cfg)
    assert grid == [{"threshold": 2.0, "a": "ACT", "high:b": "THINK(planner,1)"}]
    assert make_decider(cfg, grid[0]).high == {"b": PLANNER1}
    with pytest.raises(UserError, match="write both tables or neither"):
        known_world([{"kind": "switched_rule", "table": {"a": "ACT"}}])


def test_observed_latency_is_the_latency_feature_uncapped():
    scn = load_scenario("scenarios/latency_inflation.yaml")
    cfg = world_config(scn)
    seen: list[tuple[float, float]] = []

    class Probe:
        name = "probe"

        def reset(self, episode=None):
            pass

        def decide(self, ctx):
            obs = ctx.obs_values()
            seen.append((ctx.observed_latency(), obs[cfg.feature_names().index(
                "recent_llm_latency")]))
            return action_index("planner", 1)

    World(cfg, episode_seed_key("test", 0, 0), [Probe()]).run()
    assert seen[0] == (0.0, 0.0) and len(seen) >= 3
    assert all(x == pytest.approx(10 * f) for x, f in seen) and seen[1][0] > 0.5


def test_a_tuned_switched_rule_is_at_least_its_single_table_on_validation():
    scn = known_world([{"kind": "switched_rule", "actions": ACTIONS3, "search": "exhaustive",
                        "threshold": [0.5, 1.0]}], **MIX)
    plan = make_plan(scn)
    assert search_tables(plan) == {"switched_rule": 9 + 2 * (1 + 3 * 2 * 2 * 2)}
    res = run_scenario(scn)
    p = res.tuned["switched_rule"]
    assert p["threshold"] in (0.5, 1.0) and set(p) == {
        "threshold", "routine", "ambiguous", "high:routine", "high:ambiguous"}
    means = validation_means(scn, itertools.product([ACT, PLANNER1, PLANNER2], repeat=2),
                             worlds=list(plan.mix.values()))
    # (the single best table, here also the best per world: both tables equal it)
    best = table_params(("routine", "ambiguous"), max(means, key=means.get))
    assert {k: v for k, v in p.items() if k in best} == best
    assert all(v in ACTION_NAMES for k, v in p.items() if k != "threshold")


def test_privileged_and_blind_observations():
    scn = load_scenario("scenarios/latency_inflation.yaml")
    full = world_config(scn).feature_names()
    assert full[-4:] == ["recent_llm_latency", "recent_llm_wait", "llm_queue", "time_left"]
    priv = world_config(scn, variant="privileged")
    assert priv.feature_names() == full + ["latency_inflation"]
    blind = world_config(scn, variant="blind").feature_names()
    assert blind == full[:-4]
    slow = scenario_from_dict({**scn.model_dump(mode="json"),
                               "llm": {**scn.model_dump(mode="json")["llm"],
                                       "latency": {**scn.model_dump(mode="json")["llm"]["latency"],
                                                   "inflation": 3.0}}})
    got = []

    class Probe:
        name = "probe"

        def reset(self, episode=None):
            pass

        def decide(self, ctx):
            got.append(ctx.obs_values()[-1])
            return ACT

    World(world_config(slow, variant="privileged"), episode_seed_key("test", 0, 0),
          [Probe()]).run()
    assert got and all(v == pytest.approx(0.3) for v in got)  # from step 0


def test_written_switched_tables_tune_the_threshold_only_and_tune_on_conditions():
    # low: ACT everywhere; high: the known best table. Threshold 0 plays high from the first
    # decision (0 >= 0), 100 never: the tuning must pick 0.
    entry = {"kind": "switched_rule", "table": {"routine": "ACT"},
             "high": {"ambiguous": "THINK(planner,2)"}, "threshold": [100.0, 0.0],
             "tune_on": "conditions"}
    scn = known_world([entry], conditions=[{"name": "a"}, {"name": "b", "set": {
        "llm.latency.inflation": 3.0}}])
    plan = make_plan(scn)
    assert plan.rule_worlds(plan.policies[0]) == ["a", "b"] and not plan.mix
    assert search_tables(plan) == {"switched_rule": 2}
    res = run_scenario(scn)
    assert res.tuned["switched_rule"] == {"threshold": 0.0, "routine": "ACT", "ambiguous": "ACT",
                                          "high:routine": "ACT",
                                          "high:ambiguous": "THINK(planner,2)"}


@pytest.mark.slow  # (torch's import and 25 worlds: about 5 s)
def test_the_mix_is_the_grid_training_draws_from():
    from rarrl_des.rl.spec import spec_for  # (rl: only this test needs it)
    from rarrl_des.rl.train import training_worlds  # (torch: likewise)

    d = load_scenario("scenarios/latency_inflation.yaml").model_dump(mode="json")
    d["policies"] = [{"kind": "stage_rule", "tune_on": "mix"}, {"kind": "ppo"}]
    d["evaluation"]["reference"] = "stage_rule"
    scn = scenario_from_dict(d)  # randomises inflation and CV: 5 x 5 worlds
    plan = make_plan(scn)
    nominal = condition_scenarios(scn)[0][1]  # (what rl.cache hands the training)
    trained = training_worlds(nominal, spec_for(scn.policies[1], scn))
    assert len(plan.mix) == len(trained) == 25
    assert [w.world_hash() for w in plan.mix.values()] == [w.world_hash() for w in trained]
    assert len({w.world_hash() for w in trained}) == 25


def test_a_tuned_rule_replays_with_its_tuned_tables():
    """``rarrl-des trace RUN_DIR`` replays a tuned stage or switched rule (its tuned tables
    name every stage, which its one candidate did not) to the run's episode."""
    from rarrl_des.experiment.replay import replay_episode  # (only this test replays)

    scn = known_world([{"kind": "stage_rule", "actions": ACTIONS3},
                       {"kind": "switched_rule", "actions": ACTIONS3, "threshold": 0.5}], **MIX)
    res = run_scenario(scn)
    for label in ("stage_rule", "switched_rule"):
        trace, chosen = replay_episode(scn, label, params=res.tuned[label], seed=0, episode=1)
        row = res.episodes[(res.episodes["policy"] == label) & (res.episodes["seed"] == 0)
                           & (res.episodes["episode"] == 1)].iloc[0]
        assert chosen == res.tuned[label] and trace.records[0].return_ == row["return_"]
    with pytest.raises(UserError, match="not a table of 'stage_rule'.*unknown stages"):
        replay_episode(scn, "stage_rule", params={"nowhere": "ACT"})
