"""``studies.think_by_stage``: a run's decisions counted by stage and action, from exact
replays; known answers from baselines whose choice per stage is fixed, and the counts add up
to the steps of the run's episodes."""

from __future__ import annotations

import pandas as pd
import pytest
from conftest import SCENARIOS, save_random_checkpoint

from rarrl_des import api
from rarrl_des.errors import UserError
from rarrl_des.scenario import load_scenario
from rarrl_des.studies.think_by_stage import think_by_stage, think_shares

SMALL = ["evaluation.validation_episodes=3", "evaluation.validation_seeds=1",
         "evaluation.reference=never"]
pytestmark = pytest.mark.slow  # a run of 3 policies x 2 conditions first (~8 s)

RULE = ('{kind: stage_rule, table: {search: "THINK(planner,2)", inspect: "THINK(verifier,1)", '
        'pick: ACT, deliver: ACT}}')


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("think_by_stage")
    base = load_scenario(SCENARIOS / "runtime_delivery.yaml", SMALL)
    ckpt = save_random_checkpoint(base, folder / "ckpt")[0]
    scn = load_scenario(SCENARIOS / "runtime_delivery.yaml", [
        *SMALL, f"policies=[{{kind: never}}, {RULE}, {{kind: ppo, name: rl, checkpoint: {ckpt}}}]",
        "conditions=[{name: nominal}, {name: slow, set: {llm.latency.inflation: 3.0}}]"])
    api.run_scenario(scn, folder / "run", seeds=2, episodes=3, workers=1)
    return folder / "run"


def test_known_answers_and_counts_equal_the_runs_steps(run):
    episodes = pd.read_parquet(run / "episodes.parquet")
    for policy in ("never", "stage_rule", "rl"):
        c = think_by_stage(run, policy)
        steps = episodes[episodes["policy"] == policy].groupby("condition")["steps"].sum()
        assert c.groupby("condition")["n"].sum().to_dict() == steps.to_dict()
    never = think_by_stage(run, "never")
    assert set(never["action"]) == {"ACT"} and (never["train_seed"] == -1).all()
    rule = think_by_stage(run, "stage_rule", conditions=["slow"], episodes=2)
    chosen = {"search": "THINK(planner,2)", "inspect": "THINK(verifier,1)"}
    for r in rule.itertuples():  # the table's action, or ACT where the budget cannot pay it
        assert r.action in (chosen.get(r.stage, "ACT"), "ACT"), r
    assert {"THINK(planner,2)", "THINK(verifier,1)"} <= set(rule["action"])
    shares = think_shares(think_by_stage(run, "rl"))
    per_stage = shares.groupby(["condition", "stage"])["share"].sum()
    assert per_stage.round(12).eq(1.0).all()


def test_unknown_policy_or_condition_is_one_line(run):
    with pytest.raises(UserError, match="not a policy"):
        think_by_stage(run, "nope")
    with pytest.raises(UserError, match="not a condition"):
        think_by_stage(run, "never", conditions=["x9"])
