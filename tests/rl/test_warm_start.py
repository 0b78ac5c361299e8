"""The learner keys of issue 24: ``init: stage_rule`` (the rule behaviour-cloned into the
network), ``train_steps: auto`` with ``early_stop_margin``, and the entropy schedule."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import SCENARIOS

from rarrl_des.errors import ScenarioError, UserError
from rarrl_des.policies.learned import run_batched
from rarrl_des.policies.stage_rule import StageRuleDecider
from rarrl_des.rl import trainer as trainer_mod
from rarrl_des.rl import warm_start
from rarrl_des.rl.env import make_env
from rarrl_des.rl.networks import OrchestrationPolicy
from rarrl_des.rl.rollout import env_history_spec
from rarrl_des.rl.spec import rule_source, spec_for
from rarrl_des.rl.train import BestSoFar, train_policy
from rarrl_des.scenario import condition_scenarios, load_scenario, scenario_from_dict, world_config
from rarrl_des.scenario.policy_schema import AUTO_MARGIN, AUTO_MAX_STEPS, AUTO_PATIENCE
from rarrl_des.sim.rng import episode_seed_key
from rarrl_des.sim.world import World

RULE = {"navigate": "ACT", "inspect": "THINK(verifier,2)"}


def _inspection(policies: list[dict], **evaluation) -> object:
    d = load_scenario(SCENARIOS / "runtime_inspection.yaml").model_dump(mode="json")
    d["policies"] = [{"kind": "stage_rule", "table": RULE}, *policies]
    d["evaluation"].update(reference="stage_rule", **evaluation)
    d["conditions"] = []
    return scenario_from_dict(d, source=SCENARIOS / "runtime_inspection.yaml")


def test_train_steps_auto_resolves_to_the_capped_early_stopping_training():
    scn = _inspection([{"kind": "ppo", "train_steps": "auto"},
                       {"kind": "ppo", "name": "own", "train_steps": "auto",
                        "early_stop_patience": 7, "early_stop_margin": 0.0}])
    auto, own = scn.policies[1], scn.policies[2]
    assert (auto.train_steps, auto.early_stop_patience, auto.early_stop_margin) == (
        AUTO_MAX_STEPS, AUTO_PATIENCE, AUTO_MARGIN)
    assert (own.train_steps, own.early_stop_patience, own.early_stop_margin) == (
        AUTO_MAX_STEPS, 7, 0.0)


def test_new_keys_leave_the_default_cache_key_alone_and_enter_it_when_set():
    scn = _inspection([{"kind": "ppo"}])
    base = spec_for(scn.policies[1], scn)
    h = "w"
    keys = {base.key(h)}
    for extra in ({"init": "stage_rule"}, {"ent_coef": 0.05}, {"ent_coef": 0.05,
                  "ent_coef_final": 0.0}, {"early_stop_margin": 0.01},
                  {"validation_episodes": 200}):
        s = _inspection([{"kind": "ppo", **extra}])
        keys.add(spec_for(s.policies[1], s).key(h))
    assert len(keys) == 6
    s = _inspection([{"kind": "ppo", "validation_episodes": 32}])
    assert spec_for(s.policies[1], s).key(h) == base.key(h)  # the default: the old key


def test_the_rule_source_names_the_written_table_and_the_validation_episodes():
    scn = _inspection([{"kind": "ppo", "init": "stage_rule"}], validation_seeds=3)
    src = json.loads(rule_source(scn))
    assert src["table"] == RULE and src["validation"][1:] == [3, scn.evaluation.validation_episodes]
    assert spec_for(scn.policies[1], scn).init_rule == rule_source(scn)


def test_bad_learner_keys_are_refused_naming_the_field():
    with pytest.raises(ScenarioError, match="ent_coef_final"):
        _inspection([{"kind": "ppo", "ent_coef_final": 0.0}])
    with pytest.raises(ScenarioError, match="init"):
        _inspection([{"kind": "ppo", "init": "rule"}])
    d = load_scenario(SCENARIOS / "fleet_contention.yaml").model_dump(mode="json")
    d["policies"] = [{"kind": "ppo", "init": "stage_rule"}]
    d["evaluation"]["reference"] = None
    with pytest.raises(ScenarioError, match="init: stage_rule clones one robot"):
        scenario_from_dict(d)


def test_a_margin_keeps_the_weights_but_does_not_count_as_an_improvement():
    net = torch.nn.Linear(2, 1)
    best = BestSoFar()
    assert best.offer(net, {"val_return": 0.10, "update": 5.0}, margin=0.01)
    assert not best.offer(net, {"val_return": 0.105, "update": 10.0}, margin=0.01)
    assert best.row["update"] == 10.0  # kept: it is the best so far
    assert best.offer(net, {"val_return": 0.12, "update": 15.0}, margin=0.01)


def _clone(scn) -> OrchestrationPolicy:
    nominal = condition_scenarios(scn)[0][1]

    def make(i: int):
        return make_env(nominal, split="train", seed=123 + i)

    env = make(0)
    torch.manual_seed(0)
    policy = OrchestrationPolicy(env.observation_space.shape[0], history=env_history_spec(env))
    samples = warm_start.rule_samples(make, RULE, 0.99, False, episodes=150)
    stats = warm_start.clone_rule(policy, samples, seed=0)
    return policy, samples, stats


@pytest.mark.slow
def test_the_cloned_network_plays_the_rule_exactly_on_validation_episodes():
    scn = _inspection([{"kind": "ppo", "init": "stage_rule"}])
    policy, samples, stats = _clone(scn)
    # every sample's action is the rule's (the stage the env exposes decides it)
    assert set(np.unique(samples["actions"])) <= {0, 4}
    assert stats["clone_agreement"] == 1.0 and 0.85 < stats["clone_p_rule"] < 0.97
    cfg = world_config(condition_scenarios(scn)[0][1])
    seeds = [episode_seed_key("validation", 0, e) for e in range(40)]
    learned = [r for ep in run_batched(cfg, seeds, policy) for r in ep]
    rule = [r for k in seeds for r in World(cfg, k, [StageRuleDecider.from_params(RULE)]).run()]
    assert [(r.return_, r.tokens, r.success) for r in learned] == [
        (r.return_, r.tokens, r.success) for r in rule]


def test_the_discounted_returns_of_the_rule_samples_end_at_the_last_reward():
    scn = _inspection([{"kind": "ppo"}])
    nominal = condition_scenarios(scn)[0][1]
    s = warm_start.rule_samples(lambda i: make_env(nominal, split="train", seed=5), RULE, 1.0,
                                False, episodes=3)
    assert len(s["obs"]) == len(s["returns"]) == len(s["actions"]) == len(s["masks"])
    # gamma 1: the first return of an episode is its undiscounted return, a world record
    env = make_env(nominal, split="train", seed=5)
    env.reset()
    total, done = 0.0, False
    while not done:
        a = 4 if env.context.stage_name == "inspect" and env.action_masks()[4] else 0
        _, r, term, trunc, info = env.step(a)
        total, done = total + r, term or trunc
    assert s["returns"][0] == pytest.approx(total, rel=1e-6)


def test_the_entropy_weight_moves_linearly_over_the_updates(monkeypatch, tmp_path: Path):
    seen: list[float] = []
    real = trainer_mod.ppo_update

    def spy(policy, optimizer, batch, n, cfg, generator):
        seen.append(cfg.ent_coef)
        return real(policy, optimizer, batch, n, cfg, generator)

    monkeypatch.setattr(trainer_mod, "ppo_update", spy)
    scn = _inspection([{"kind": "ppo", "train_steps": 4 * 128, "ent_coef": 0.3,
                        "ent_coef_final": 0.0}], validation_episodes=2)
    spec = spec_for(scn.policies[1], scn)
    train_policy(scn, spec, tmp_path / "t", num_envs=2, n_steps=64, minibatch_size=64)
    assert seen == pytest.approx([0.3, 0.2, 0.1, 0.0])


def test_the_training_validates_on_the_entry_s_validation_episodes(monkeypatch, tmp_path: Path):
    from rarrl_des.rl import train as train_mod

    asked = []
    real = train_mod.validation_return

    def spy(policy, cfg, base_seed, episodes=32):
        asked.append(episodes)
        return real(policy, cfg, base_seed, episodes)

    monkeypatch.setattr(train_mod, "validation_return", spy)
    scn = _inspection([{"kind": "ppo", "train_steps": 2 * 128, "validation_episodes": 3}])
    log = train_policy(scn, spec_for(scn.policies[1], scn), tmp_path / "t", num_envs=2,
                       n_steps=64, minibatch_size=64).log
    assert asked == [3] and log["val_return"].notna().sum() == 1


@pytest.mark.slow
def test_the_learner_screen_plays_baselines_and_both_weights_on_validation(tmp_path: Path):
    from rarrl_des.studies.learner_screen import screen

    small = load_scenario(SCENARIOS / "runtime_inspection.yaml",
                          overrides=["evaluation.validation_episodes=10"])
    path = tmp_path / "inspection.yaml"
    path.write_text(small.to_yaml())
    rows = screen(path, ["{kind: ppo, train_steps: 2048, init: stage_rule}"], [0], 4, tmp_path)
    assert [r["policy"] for r in rows[:3]] == ["never", "always", "stage_rule"]
    assert rows[2]["table"] == RULE  # the inspection rule the tuning finds (verify at inspect)
    learned = rows[3]
    assert learned["steps"] == 2048 and set(learned) >= {"policy.pt", "policy_best.pt"}
    # a clone of the rule, one update later, still plays the rule on these 8 episodes
    assert learned["policy.pt"]["return"] == rows[2]["return"]
    assert json.loads((tmp_path / "screen.jsonl").read_text().splitlines()[3]) == learned


def test_train_command_builds_the_spec_of_the_matching_scenario_entry(monkeypatch):
    """`rarrl-des train --init stage_rule --ent-coef ...` keys the training as `run` keys the
    entry with the same keys, so `run` reuses it; bad options are user errors (one line,
    exit 2 through the command's entry point)."""
    import importlib

    from typer.testing import CliRunner

    from rarrl_des.cli import app

    train_cmd = importlib.import_module("rarrl_des.cli.train")

    seen = []
    monkeypatch.setattr(train_cmd, "_train_one", lambda scn, spec, *a, **k: seen.append(spec))
    path = SCENARIOS / "runtime_inspection.yaml"
    r = CliRunner().invoke(app, ["train", str(path), "--steps", "8192", "--init", "stage_rule",
                                 "--ent-coef", "0.05", "--ent-coef-final", "0",
                                 "--early-stop-patience", "3", "--early-stop-margin", "0.01",
                                 "--validation-episodes", "64"])
    assert r.exit_code == 0, r.output
    scn = load_scenario(path, overrides=[
        "policies=[{kind: stage_rule}, {kind: ppo, train_steps: 8192, init: stage_rule, "
        "ent_coef: 0.05, ent_coef_final: 0, early_stop_patience: 3, early_stop_margin: 0.01, "
        "validation_episodes: 64}]",
        "evaluation.reference=stage_rule"])
    nominal = condition_scenarios(scn)[0][1]
    assert seen[0].key(nominal.world_hash()) == spec_for(scn.policies[1], scn).key(
        nominal.world_hash())
    bad = CliRunner().invoke(app, ["train", str(path), "--ent-coef-final", "0"])
    assert isinstance(bad.exception, UserError) and "--ent-coef-final" in str(bad.exception)


def test_randomize_ranges_of_one_value_train_in_that_world_not_the_nominal_one(monkeypatch):
    from dataclasses import replace

    from rarrl_des.rl import train as train_mod
    from rarrl_des.rl.train import ppo_config

    seen = []
    real = train_mod.make_env
    monkeypatch.setattr(train_mod, "make_env", lambda w, **k: seen.append(w) or real(w, **k))
    scn = _inspection([{"kind": "ppo"}])
    nominal = condition_scenarios(scn)[0][1]
    spec = replace(spec_for(scn.policies[1], scn),
                   randomize=(("llm.latency.inflation", 2.0, 2.0),))
    cfg = ppo_config(spec, num_envs=1, n_steps=8, minibatch_size=8)
    train_mod._trainer(nominal, spec, cfg, lambda d: True, nominal).close()
    assert seen and all(w.llm.latency.inflation == 2.0 for w in seen)
    assert nominal.llm.latency.inflation == 1.0
