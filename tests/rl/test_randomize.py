"""training.randomize: training episodes drawn from a grid of worlds (domain randomisation)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SCENARIOS

from rarrl_des.errors import ScenarioError
from rarrl_des.rl.cache import ensure_trained, training_jobs
from rarrl_des.rl.env import make_env
from rarrl_des.rl.spec import spec_for
from rarrl_des.rl.train import training_worlds
from rarrl_des.scenario import load_scenario, scenario_from_dict, world_config
from rarrl_des.scenario.policy_schema import RANDOMIZE_POINTS

RANDOMIZE = {"llm.latency.inflation": [1.0, 3.0], "llm.latency.cv_scale": [1.0, 3.0]}


def _scenario(randomize=None):
    d = load_scenario(SCENARIOS / "runtime_delivery.yaml").model_dump(mode="json")
    d["policies"] = [{"kind": "ppo", "train_steps": 2048}]
    d["evaluation"]["reference"] = None
    d["conditions"] = []
    if randomize is not None:
        d["training"] = {"randomize": randomize}
    return scenario_from_dict(d, source=SCENARIOS / "runtime_delivery.yaml")


def test_the_grid_has_every_combination_of_evenly_spaced_values():
    scn = _scenario(RANDOMIZE)
    worlds = training_worlds(scn, spec_for(scn.policies[0], scn))
    assert len(worlds) == RANDOMIZE_POINTS ** 2
    pairs = {(w.llm.latency.inflation, w.llm.latency.cv_scale) for w in worlds}
    grid = np.linspace(1.0, 3.0, RANDOMIZE_POINTS)
    assert pairs == {(a, b) for a in grid for b in grid}
    plain = _scenario()
    assert training_worlds(plain, spec_for(plain.policies[0], plain)) == [plain]


def test_randomize_is_in_the_cache_key_and_not_in_the_world_hash():
    a, b = _scenario(), _scenario(RANDOMIZE)
    assert a.world_hash() == b.world_hash()
    assert spec_for(a.policies[0], a).key("w") != spec_for(b.policies[0], b).key("w")


def test_training_episodes_play_the_grids_worlds_reproducibly():
    scn = _scenario({"llm.latency.inflation": [1.0, 3.0]})
    worlds = [world_config(w) for w in training_worlds(scn, spec_for(scn.policies[0], scn))]

    def llm_time(env, episodes=40):
        out = []
        for _ in range(episodes):
            env.reset()
            done, t = False, 0.0
            while not done:
                _, _, term, trunc, info = env.step(1)  # THINK(planner, 1) when feasible
                t += info["llm_time_s"]
                done = term or trunc
            out.append(t)
        return out

    a = llm_time(make_env(scn, seed=3, worlds=worlds))
    assert a == llm_time(make_env(scn, seed=3, worlds=worlds))
    plain = llm_time(make_env(scn, seed=3))
    assert np.mean(a) > 1.3 * np.mean(plain)  # mean inflation 2 (1, 1.5, ..., 3)


def test_a_bad_randomize_path_fails_before_anything_is_trained(tmp_path, monkeypatch):
    monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path))
    monkeypatch.setattr("rarrl_des.rl.cache._train",
                        lambda *a, **k: pytest.fail("trained before the check"))
    with pytest.raises(ScenarioError, match="training.randomize"):
        ensure_trained(training_jobs(_scenario({"llm.latency.inflaton": [1.0, 3.0]})))
    with pytest.raises(ScenarioError, match="inflation"):
        ensure_trained(training_jobs(_scenario({"llm.latency.inflation": [-1.0, 3.0]})))


def test_low_above_high_is_a_scenario_error():
    with pytest.raises(ScenarioError, match="randomize"):
        _scenario({"llm.latency.inflation": [3.0, 1.0]})


@pytest.mark.slow
def test_a_randomized_training_runs_and_is_cached_apart(tmp_path, monkeypatch):
    monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path))
    (plain,) = ensure_trained(training_jobs(_scenario()))
    (rand,) = ensure_trained(training_jobs(_scenario({"llm.latency.inflation": [1.0, 3.0]})))
    assert plain != rand and rand.is_file()
    assert plain.read_bytes() != rand.read_bytes()


def _two_entries(entry_randomize):
    """The scenario's ``training.randomize`` with a plain ppo entry and one that sets its own."""
    d = _scenario(RANDOMIZE).model_dump(mode="json")
    d["policies"] = [{"kind": "ppo", "train_steps": 2048},
                     {"kind": "ppo", "name": "own", "train_steps": 2048,
                      "randomize": entry_randomize}]
    return scenario_from_dict(d, source=SCENARIOS / "runtime_delivery.yaml")


def test_an_entrys_randomize_replaces_the_scenarios():
    nominal = _two_entries({})  # {}: this entry trains on the nominal world only
    inherit, own = (spec_for(p, nominal) for p in nominal.policies)
    assert inherit.randomize == (("llm.latency.cv_scale", 1.0, 3.0), ("llm.latency.inflation", 1.0, 3.0))
    assert own.randomize == ()
    plain = _scenario()
    assert own.key("w") == spec_for(plain.policies[0], plain).key("w")  # the nominal training
    (p_own,) = [p for p in nominal.policies if p.label == "own"]
    assert training_worlds(nominal, own) == [nominal]
    assert p_own.randomize == {}
    narrow = _two_entries({"llm.latency.inflation": [1.0, 2.0]})
    spec = spec_for(narrow.policies[1], narrow)
    assert spec.randomize == (("llm.latency.inflation", 1.0, 2.0),)
    assert len(training_worlds(narrow, spec)) == RANDOMIZE_POINTS


def test_a_bad_entry_randomize_names_the_entry(tmp_path, monkeypatch):
    monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path))
    monkeypatch.setattr("rarrl_des.rl.cache._train",
                        lambda *a, **k: pytest.fail("trained before the check"))
    with pytest.raises(ScenarioError, match=r"policies\[own\]\.randomize"):
        ensure_trained(training_jobs(_two_entries({"llm.latency.inflaton": [1.0, 3.0]})))
    with pytest.raises(ScenarioError, match="randomize"):
        _two_entries({"llm.latency.inflation": [3.0, 1.0]})
