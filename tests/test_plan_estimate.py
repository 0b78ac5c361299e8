"""Issue 16: the run plan says what tuning costs (the grids and the stage rule's table search),
and the sweep plan says roughly how long a sweep takes, with the same measured rates."""

from __future__ import annotations

import pytest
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


def _sweep_file(tmp_path, policies: str):
    p = tmp_path / "tiny_sweep.yaml"
    p.write_text(f"""name: tiny
base: {SHOCK}
set:
  policies: {policies}
  evaluation.reference: always
  evaluation.seeds: 1
  evaluation.episodes: 2
  evaluation.validation_seeds: 1
  evaluation.validation_episodes: 3
list:
  - {{llm.latency.inflation: 1.0}}
  - {{llm.latency.inflation: 2.0}}
  - {{llm.latency.inflation: 1.0}}
""")
    return p


def test_the_sweep_plan_sums_its_distinct_cells_and_says_a_time(tmp_path, monkeypatch):
    from rarrl_des.sweep.cells import load_sweep
    from rarrl_des.sweep.preview import sweep_preview

    monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path / "cache"))
    path = _sweep_file(tmp_path, SMALL[0].split("=", 1)[1][:-1]
                       + ", {kind: ppo, train_steps: 4096}]")
    cells = load_sweep(path).cells()
    sp = sweep_preview(cells, workers=1)
    # Cells 0 and 2 are one scenario (one run); each of the two runs: 4 policies x 2 conditions
    # x 1 seed x 2 episodes, tuning 6 grid + 57 search episodes, its own ppo to train.
    assert sp.cells == 3 and len(sp.runs) == 2
    assert sp.test_episodes == 2 * 4 * 2 * 2 and sp.tuning_episodes == 2 * (6 + 57)
    assert sp.to_train == 2
    lines = sp.lines()
    assert lines[0].startswith("3 cells, 32 test episodes in all, up to 126 validation "
                               "episodes of tuning;"), lines
    assert lines[1].startswith("2 learned policies to train"), lines
    assert lines[2].startswith("estimated time: ~") and "on 1 worker " in lines[2]
    assert sp.seconds == sum(pv.training_s + pv.episodes_s for pv in sp.runs) > 0
    two = sweep_preview(cells, workers=2)
    assert two.seconds == sp.seconds / 2 and "on 2 workers" in two.lines()[-1]


@pytest.mark.slow
def test_validate_and_sweep_print_the_sweep_time(tmp_path):
    import os
    import subprocess
    import sys

    path = _sweep_file(tmp_path, "[{kind: always}, {kind: fixed, k: [3, 5]}]")
    env = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1"}
    r = subprocess.run([sys.executable, "-m", "rarrl_des.cli", "validate", str(path)],
                       capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "plan: 3 cells, 16 test episodes in all, 12 validation episodes of tuning;" in r.stderr
    assert "plan: estimated time: ~1 s on 1 worker" in r.stderr


def test_a_relative_cost_limit_trains_no_ppo_partner(tmp_path, monkeypatch):
    """C_max relative to Full Reasoning needs no RARRL run: the plan lists only the
    constrained policy (a partner PPO is listed only when C_max is RARRL's own cost)."""
    from rarrl_des.experiment.preview import trainings
    monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path))
    rel = load_scenario(SHOCK, ["policies=[{kind: always}, {kind: constrained_ppo, "
                                "cost_limit: {relative_to_full: 0.5}}]"])
    own = load_scenario(SHOCK, ["policies=[{kind: always}, {kind: constrained_ppo}]"])
    assert [t.label for t in trainings(rel)] == ["constrained_ppo"]
    assert [t.label for t in trainings(own)] == ["ppo for constrained_ppo's cost limit",
                                                 "constrained_ppo"]
