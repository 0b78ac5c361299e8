"""Issue 16: the run plan says what tuning costs (the grids and the stage rule's table search),
and the sweep plan says roughly how long a sweep takes, with the same measured rates."""

from __future__ import annotations

from conftest import SCENARIOS

from rarrl_des.experiment.plan import make_plan
from rarrl_des.experiment.preview import EPISODE_CPU_S, preview
from rarrl_des.experiment.run import tune
from rarrl_des.scenario import load_scenario

SHOCK = SCENARIOS / "budget_shock.yaml"
#: Three candidate actions, one sweep, four delivery stages: at most 3 + 2 x 1 x 4 x 2 = 19 tables.
SMALL = ["policies=[{kind: always}, {kind: fixed, k: [3, 5]}, {kind: stage_rule, actions: [ACT, "
         "'THINK(planner,1)', 'THINK(verifier,1)'], max_sweeps: 1}]",
         "evaluation.reference=always", "evaluation.validation_seeds=1",
         "evaluation.validation_episodes=3"]


def test_the_plan_counts_the_stage_rule_search_and_the_grids():
    plan = make_plan(load_scenario(SHOCK, SMALL), seeds=1, episodes=2, workers=1)
    pv = preview(plan)
    assert pv.searches == {"stage_rule": 19} and pv.validation_episodes == 3
    assert pv.tuning_episodes == 2 * 3 and pv.search_episodes == 19 * 3
    lines = pv.lines()
    assert any(ln.startswith("tuning fixed: 6 validation episodes, ~") for ln in lines), lines
    assert any(ln.startswith("tuning stage_rule: up to 19 tables x 3 validation episodes, ~")
               for ln in lines), lines
    assert pv.tuning_s == (6 + 57) * EPISODE_CPU_S > 0
    assert "tuning ~" in lines[-1] and pv.episodes_s > pv.tuning_s

    # The run's own tuning bars have the totals the plan said (the search's is its most).
    bars: dict[str, int] = {}
    tune(plan, lambda desc, total: bars.__setitem__(desc, total) or (lambda n: None))
    assert bars == {"tuning stage_rule on validation seeds (at most 19 tables)": 57,
                    "tuning on validation seeds": 6}


def test_a_written_stage_rule_table_is_not_searched():
    scn = load_scenario(SHOCK, ["policies=[{kind: always}, {kind: stage_rule, table: {pick: ACT}}]",
                                "evaluation.reference=always"])
    pv = preview(make_plan(scn, seeds=1, episodes=2, workers=1))
    assert pv.searches == {} and pv.tuning_s == 0
    assert not any(ln.startswith("tuning") for ln in pv.lines())
    assert "tuning ~" not in pv.lines()[-1]
