"""The run path: conditions resolved once, worlds built once, timelines recorded while the
episodes ran (not re-simulated), the plan crossing to a worker process, the public API."""

from __future__ import annotations

import inspect
import pickle
import sys

import pandas as pd
import pytest
from conftest import BASELINES, SCENARIOS, save_random_checkpoint

import rarrl_des
from rarrl_des import api
from rarrl_des.experiment import make_plan, run_scenario, trace_episode
from rarrl_des.experiment.run import process_plan
from rarrl_des.scenario import build as scenario_build
from rarrl_des.scenario import load, load_scenario

SHOCK = SCENARIOS / "budget_shock.yaml"
SMALL = [BASELINES, "evaluation.validation_episodes=3", "evaluation.validation_seeds=1"]


@pytest.fixture(scope="module")
def learned_shock(tmp_path_factory):
    """budget_shock (2 conditions) with its baselines and two learned policies of different
    variants (random checkpoints): one batched (deterministic), one sampled."""
    folder = tmp_path_factory.mktemp("learned")
    base = load_scenario(SHOCK, SMALL)
    full = save_random_checkpoint(base, folder / "full")[0]
    nb = save_random_checkpoint(base, folder / "nb", variant="no_budget")[0]
    policies = (BASELINES[:-1] + f", {{kind: ppo, name: rl, checkpoint: {full}}}"
                f", {{kind: ppo, name: rl_nb, variant: no_budget, deterministic: false,"
                f" checkpoint: {nb}}}]")
    return load_scenario(SHOCK, [*SMALL, policies])


class Counter:
    """Counts the calls of a package function wherever a module imported it."""

    def __init__(self, monkeypatch, func) -> None:
        self.calls: list[tuple] = []
        original = func

        def counted(*a, **k):
            self.calls.append((id(a[0]), k.get("variant", a[1] if len(a) > 1 else "full")))
            return original(*a, **k)

        for name, mod in list(sys.modules.items()):
            if name.startswith("rarrl_des") and getattr(mod, func.__name__, None) is original:
                monkeypatch.setattr(mod, func.__name__, counted)


@pytest.mark.slow
def test_conditions_resolve_once_and_worlds_build_once_per_condition_and_variant(
        learned_shock, tmp_path, monkeypatch):
    conds = Counter(monkeypatch, load.condition_scenarios)
    worlds = Counter(monkeypatch, scenario_build.world_config)
    res = api.run_scenario(learned_shock, tmp_path / "run", seeds=2, episodes=3, workers=1)
    assert len(res.summary) == 2 * 6  # 2 conditions x 6 policies
    assert len(conds.calls) == 1
    assert len(worlds.calls) == 4 and len(set(worlds.calls)) == 4  # 2 conditions x 2 variants
    assert {v for _, v in worlds.calls} == {"full", "no_budget"}


@pytest.mark.slow
def test_recorded_timelines_are_the_episodes_a_replay_gives(learned_shock, tmp_path):
    """One recorded episode per policy (last condition, first test seed, episode 0), recorded
    while it was evaluated: the same steps as replaying it, batched learned policy included,
    and the sampled one too (it draws from the episode's own policy stream, D52)."""
    res = api.run_scenario(learned_shock, tmp_path / "run", seeds=2, episodes=3)
    assert list(res.traces) == [p.label for p in learned_shock.policies]
    for label, t in res.traces.items():
        assert (t.condition, t.split, t.seed, t.episode) == ("shock", "test", 0, 0)
        recs, steps = trace_episode(learned_shock, label, seed=0, episode=0, condition="shock",
                                    params=res.tuned.get(label))
        assert t.steps == steps and [r.as_dict() for r in t.records] == [r.as_dict() for r in recs]
    row = res.episodes.query("policy == 'rl' and condition == 'shock' and seed == 0 and episode == 0")
    assert row["steps"].item() == len(res.traces["rl"].steps)
    assert (tmp_path / "run" / "timeline.png").is_file()


@pytest.mark.slow
def test_recording_changes_no_result_and_in_memory_runs_record_nothing(learned_shock, tmp_path):
    import torch

    torch.manual_seed(0)  # the sampled policy draws from torch's generator
    mem = run_scenario(learned_shock, seeds=1, episodes=2)
    torch.manual_seed(0)
    disk = api.run_scenario(learned_shock, tmp_path / "run", seeds=1, episodes=2)
    assert mem.traces == {}
    pd.testing.assert_frame_equal(mem.summary, disk.summary)
    pd.testing.assert_frame_equal(mem.episodes, disk.episodes)


@pytest.mark.slow
def test_writing_a_run_directory_simulates_only_the_episodes_of_the_run(tmp_path, monkeypatch):
    from rarrl_des.sim import world as sim_world

    built = [0]
    init = sim_world.World.__init__

    def counting(self, *a, **k):
        built[0] += 1
        init(self, *a, **k)

    monkeypatch.setattr(sim_world.World, "__init__", counting)
    scn = load_scenario(SHOCK, SMALL)
    api.run_scenario(scn, tmp_path / "run", seeds=2, episodes=3)
    tuning = (2 + 4) * 1 * 3  # fixed: 2 candidates, heuristic: 4; 1 validation seed x 3
    evaluation = 2 * 4 * 2 * 3  # conditions x policies x seeds x episodes
    assert built[0] == tuning + evaluation


def test_a_plan_crosses_to_a_worker_without_its_world_configs():
    plan = make_plan(load_scenario(SHOCK, SMALL))
    assert len(plan._worlds) == 2  # built up front: 2 conditions x the "full" variant
    copy = pickle.loads(pickle.dumps(plan))
    assert copy.key == plan.key and copy._worlds == {}
    assert list(copy.conditions) == ["no_shock", "shock"]
    assert copy.world("shock").feature_names() == plan.world("shock").feature_names()
    assert process_plan(copy) is copy and process_plan(pickle.loads(pickle.dumps(plan))) is copy


def test_the_public_api():
    assert rarrl_des.run_scenario is api.run_scenario
    assert rarrl_des.load_scenario is api.load_scenario is load_scenario
    assert rarrl_des.make_env is api.make_env
    assert set(api.__all__) <= set(rarrl_des.__all__)
    params = inspect.signature(api.run_scenario).parameters
    assert list(params) == ["scenario", "out_dir", "seeds", "episodes", "workers", "progress",
                            "overwrite", "command", "eval_overrides", "on_plan", "slo_e2el_ms",
                            "train_backend", "train_address"]
    assert all(params[p].kind is inspect.Parameter.KEYWORD_ONLY for p in list(params)[2:])
    with pytest.raises(AttributeError):
        rarrl_des.no_such_name  # noqa: B018
