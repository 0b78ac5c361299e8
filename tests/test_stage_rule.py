"""The stage rule: its decider, the greedy coordinate search, and tuning on a world whose best
table is known (by design, and by exhaustive enumeration on the same validation episodes)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from rarrl_des.errors import UserError
from rarrl_des.experiment import run_scenario
from rarrl_des.policies.stage_rule import (
    StageRuleDecider,
    coordinate_search,
    search_budget,
    table_params,
)
from rarrl_des.scenario import scenario_from_dict, world_config
from rarrl_des.sim.actions import ACT, ACTION_NAMES, N_ACTIONS, action_index
from rarrl_des.sim.rng import episode_seed_key
from rarrl_des.sim.world import World

PLANNER2 = action_index("planner", 2)


def test_search_finds_the_argmax_of_a_separable_score():
    """A score that is a sum over stages: one sweep finds the argmax, the second confirms."""
    values = np.array([[0.0, 0.3, 0.1], [0.0, -1.0, -2.0], [0.0, 0.2, 0.5]])  # stage x action
    calls: list[int] = []

    def score(tables):
        calls.append(len(tables))
        return [float(sum(values[s, a] for s, a in enumerate(t))) for t in tables]

    found = coordinate_search(3, [0, 1, 2], score, max_sweeps=5)
    assert found.table == (1, 0, 2)
    assert found.score == pytest.approx(0.8)
    assert found.sweeps == 2
    # The 3 uniform tables (ACT everywhere is best), then 2 new tables per stage in sweep 1,
    # and in sweep 2 at stages 0 and 1 (stage 2's options were all scored in sweep 1).
    assert found.evaluations == sum(calls) == 3 + 3 * 2 + 2 * 2
    assert found.evaluations <= search_budget(3, 3, 5) == 3 + 2 * 5 * 3 * 2


def test_search_also_climbs_from_the_best_uniform_table():
    # Thinking pays at every stage only together (a shared plan, say): from ACT everywhere no
    # single change helps; the climb from the best uniform table finds it.
    values = {(0, 0): 0.5, (1, 0): 0.0, (0, 1): 0.0, (1, 1): 1.0}
    found = coordinate_search(2, [0, 1], lambda ts: [values[t] for t in ts])
    assert found.table == (1, 1) and found.evaluations == 4
    from_act = coordinate_search(2, [0, 1], lambda ts: [values[t] for t in ts], start=(0, 0))
    assert from_act.table == (0, 0)  # a local search: stuck where no single change helps


def test_ties_keep_the_current_table_and_then_the_first_candidate():
    """Equal scores never move the search: a flat score stays at the first uniform table."""
    found = coordinate_search(2, [0, 1, 2], lambda ts: [1.0] * len(ts))
    assert found.table == (0, 0) and found.sweeps == 1 and found.evaluations == 3 + 4
    # Two candidates tied above the current one: the first in ``candidates`` wins.
    found = coordinate_search(1, [0, 2, 1], lambda ts: [float(t[0] > 0) for t in ts])
    assert found.table == (2,)


def test_search_respects_the_sweep_cap():
    values = {(0, 0): 0.0, (1, 0): 0.1, (1, 1): 0.2, (0, 1): 0.3}

    def score(ts):
        return [values[t] for t in ts]

    # From ACT everywhere: sweep 1 reaches (1, 1); sweep 2 moves stage 0 back to (0, 1);
    # sweep 3 changes nothing.
    capped = coordinate_search(2, [0, 1], score, max_sweeps=1, start=(0, 0))
    assert (capped.table, capped.sweeps) == ((1, 1), 1)
    full = coordinate_search(2, [0, 1], score, start=(0, 0))
    assert (full.table, full.sweeps, full.evaluations) == ((0, 1), 3, 4)
    with pytest.raises(ValueError, match="stages"):
        coordinate_search(2, [0, 1], score, start=(0,))


class Ctx:
    def __init__(self, stage_name):
        self.stage_name = stage_name


def test_decider_reads_the_stage_name_only():
    d = StageRuleDecider.from_params({"search": "THINK(planner,2)", "pick": "ACT"})
    assert d.decide(Ctx("search")) == PLANNER2
    assert d.decide(Ctx("pick")) == ACT
    assert d.decide(Ctx("deliver")) == ACT  # not named: act
    assert table_params(("a", "b"), (0, 6)) == {"a": "ACT", "b": "THINK(planner+verifier,2)"}


def known_world(policies):
    """Decomposition (p_ambiguous 0.5, six sub-goals) where routine sub-goals never fail and one wrong ambiguous choice ends
    the task: thinking pays only on ambiguous sub-goals, and only the planner helps there
    (``p_exec = 0``: nothing for the verifier to catch); a plan guides one step only. Level 2
    is stronger (g2 = 1 > g1 = 0.3) at a small token price, so the best table is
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
        "evaluation": {"seeds": 1, "episodes": 20, "validation_seeds": 2,
                       "validation_episodes": 60},
    })


def mean_validation_return(cfg, table, seeds=2, episodes=60):
    d = StageRuleDecider.from_params(table_params(("routine", "ambiguous"), table))
    rets = [r.return_ for s in range(seeds) for e in range(episodes)
            for r in World(cfg, episode_seed_key("validation", s, e), [d]).run()]
    return float(np.mean(rets))


@pytest.mark.slow
def test_tuning_finds_the_known_best_table():
    """On the known world the search picks the designed table, and that table is also the
    argmax of all 49 tables on the very validation episodes the search scores."""
    scn = known_world([{"kind": "stage_rule"}])
    res = run_scenario(scn)
    assert res.tuned["stage_rule"] == {"routine": "ACT", "ambiguous": "THINK(planner,2)"}
    assert res.summary.loc[0, "params"] == "routine=ACT, ambiguous=THINK(planner,2)"
    cfg = world_config(scn)
    scores = {t: mean_validation_return(cfg, t)
              for t in itertools.product(range(N_ACTIONS), repeat=2)}
    best = max(scores, key=scores.get)
    assert best == (ACT, PLANNER2)
    # Every runner-up thinks where it cannot help (routine, or the verifier): the same
    # outcomes at more tokens, so it loses by the token price of those calls (measured: 0.026).
    ranked = sorted(scores, key=scores.get, reverse=True)
    assert all(t[1] in (PLANNER2, action_index(("planner", "verifier"), 2)) for t in ranked[1:4])
    assert scores[best] - scores[ranked[1]] > 0.015, (scores[best], scores[ranked[1]])
    # Not thinking on ambiguous sub-goals, or planning at level 1, costs far more than noise.
    assert scores[best] - max(scores[t] for t in scores if t[1] == ACT) > 0.3
    assert scores[best] - scores[(ACT, action_index("planner", 1))] > 0.1


def test_a_written_table_is_used_as_is_and_checked():
    scn = known_world([{"kind": "stage_rule", "table": {"ambiguous": "THINK(verifier,1)"}}])
    res = run_scenario(scn, seeds=1, episodes=2)
    assert res.tuned["stage_rule"] == {"routine": "ACT", "ambiguous": "THINK(verifier,1)"}
    bad = known_world([{"kind": "stage_rule", "table": {"search": "ACT"}}])
    with pytest.raises(UserError, match=r"policies\[0\]\.table: .*unknown stages \['search'\]"):
        run_scenario(bad, seeds=1, episodes=2)


def test_candidate_actions_restrict_the_search():
    scn = known_world([{"kind": "stage_rule", "actions": ["ACT", "THINK(planner,1)"]}])
    res = run_scenario(scn, seeds=1, episodes=2)
    assert res.tuned["stage_rule"] == {"routine": "ACT", "ambiguous": "THINK(planner,1)"}
    assert set(ACTION_NAMES) >= set(res.tuned["stage_rule"].values())
