"""Best-validation weights (issue 12): every training that validates keeps the weights of its
best ``val_return`` (ties: the earlier) as ``policy_best.pt``; ``select: best_validation``
plays them from the same training as ``select: last`` (one training, one cache folder)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pandas as pd
import pytest
import torch
from conftest import SCENARIOS

from rarrl_des import api
from rarrl_des.errors import ScenarioError
from rarrl_des.experiment.preview import trainings
from rarrl_des.experiment.replay import replay_episode
from rarrl_des.rl import train as train_mod
from rarrl_des.rl.cache import ensure_trained, training_jobs
from rarrl_des.rl.env import make_env
from rarrl_des.rl.spec import BEST_WEIGHTS_NAME, spec_for
from rarrl_des.rl.train import BestSoFar, load_policy, ppo_config, train_policy, validation_return
from rarrl_des.rl.trainer import PPOTrainer
from rarrl_des.scenario import condition_scenarios, load_scenario, scenario_from_dict, world_config

#: A small PPO (2 envs x 64 steps a rollout) so that ten updates take a few CPU seconds.
SMALL_PPO = dict(num_envs=2, n_steps=64, minibatch_size=64)
#: Ten updates: validations after 5 and 10; on runtime_delivery with seed 0 and the even start
#: the first is the better one (checked in the tests), so the best weights are not the last.
STEPS = 128 * 10
#: The start these trainings use: with the default (uniform, D65) the validation returns of so
#: short a training rise at every validation, and the selection has nothing to choose.
EVEN = {"think_prior": "even"}


def _scenario(policies: list[dict]) -> object:
    d = load_scenario(SCENARIOS / "runtime_delivery.yaml").model_dump(mode="json")
    d["policies"] = [{"kind": "never"}, *policies]
    d["evaluation"].update(seeds=1, episodes=4, validation_seeds=1, validation_episodes=3,
                           workers=1, reference="never")
    d["conditions"] = []
    return scenario_from_dict(d, source=SCENARIOS / "runtime_delivery.yaml")


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, map_location="cpu", weights_only=True)


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_best_so_far_keeps_the_first_of_equal_returns_and_skips_nan():
    net = torch.nn.Linear(2, 1)
    best = BestSoFar()
    assert not best.offer(net, {"update": 1, "val_return": math.nan})
    assert best.row is None and best.selection(3) is None
    with torch.no_grad():
        net.weight.fill_(1.0)
    assert best.offer(net, {"update": 2, "global_step": 20, "val_return": 0.5,
                            "val_tsr": 1.0, "val_tokens": 9.0})
    with torch.no_grad():
        net.weight.fill_(2.0)  # the kept copy is a copy, not the live tensor
    assert not best.offer(net, {"update": 3, "val_return": 0.5})  # a tie: the earlier stays
    assert best.row["update"] == 2 and torch.all(best.state["weight"] == 1.0)
    assert not best.offer(net, {"update": 4, "val_return": 0.4})
    assert best.offer(net, {"update": 5, "global_step": 50, "val_return": 0.6,
                            "val_tsr": 0.5, "val_tokens": 3.0})
    assert best.row["update"] == 5 and torch.all(best.state["weight"] == 2.0)
    sel = best.selection(7)
    assert (sel.update, sel.global_step, sel.val_return, sel.of_updates) == (5, 50, 0.6, 7)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    scn = _scenario([{"kind": "ppo", "train_steps": STEPS, **EVEN}])
    spec = spec_for(scn.policies[1], scn)
    out = tmp_path_factory.mktemp("select") / "t"
    return scn, spec, train_policy(scn, spec, out, **SMALL_PPO)


@pytest.mark.slow
def test_the_best_file_holds_the_weights_of_the_best_validation_row(trained):
    scn, spec, (path, log) = trained
    val = log["val_return"]
    best_row = int(val.idxmax())  # idxmax: the first of equal maxima
    assert log["selected"].tolist() == [i == best_row for i in range(len(log))]
    assert best_row != len(log) - 1  # (the fixture's point: the best is not the last)
    # the CSV says the same, to the last digit
    csv = pd.read_csv(path.parent / "train_log.csv")
    assert csv["selected"].tolist() == log["selected"].tolist()
    assert csv["val_return"].iloc[best_row] == val.iloc[best_row]
    # the sidecar names the row
    meta = json.loads((path.parent / "policy_best.json").read_text())
    row = log.iloc[best_row]
    assert meta["selection"] == {
        "rule": "best_validation", "update": int(row["update"]),
        "global_step": int(row["global_step"]), "val_return": row["val_return"],
        "val_tsr": row["val_tsr"], "val_tokens": row["val_tokens"],
        "of_updates": int(log["update"].iloc[-1])}
    assert meta["training_steps"] == int(row["global_step"])
    assert json.loads((path.parent / "policy.json").read_text())["selection"] is None
    # the best weights, loaded and validated again, give the logged numbers exactly
    nominal = condition_scenarios(scn)[0][1]
    best, _ = load_policy(path.with_name(BEST_WEIGHTS_NAME), scn)
    again = validation_return(best, world_config(nominal), nominal.evaluation.base_seed)
    assert again == (row["val_return"], row["val_tsr"], row["val_tokens"])
    last, _ = load_policy(path, scn)
    assert not _same(best.state_dict(), last.state_dict())


@pytest.mark.slow
def test_keeping_the_best_changes_no_weight_of_policy_pt(trained):
    scn, spec, (path, _) = trained
    nominal = condition_scenarios(scn)[0][1]
    plain = PPOTrainer(lambda i: make_env(nominal, split="train", seed=spec.seed * 1000 + i),
                       ppo_config(spec, **SMALL_PPO)).train()
    assert _same(plain.state_dict(), _weights(path))


@pytest.fixture
def small_training(monkeypatch):
    """``train_policy`` with ``SMALL_PPO``, counting the trainings (their folders)."""
    calls: list[Path] = []
    real = train_mod.train_policy

    def counted(scn, spec, out_dir, **kw):
        calls.append(Path(out_dir))
        return real(scn, spec, out_dir, **kw, **SMALL_PPO)

    monkeypatch.setattr(train_mod, "train_policy", counted)
    return calls


@pytest.mark.slow
def test_last_and_best_validation_share_one_training_and_a_run_replays_the_best(
        tmp_path, monkeypatch, small_training):
    monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path / "cache"))
    scn = _scenario([{"kind": "ppo", "name": "last", "train_steps": STEPS, "train_seeds": 2},
                     {"kind": "ppo", "name": "best", "train_steps": STEPS, "train_seeds": 2,
                      "select": "best_validation"}])
    assert len(trainings(scn)) == 2  # the preview: one training per seed, not per entry
    paths = ensure_trained(training_jobs(scn))
    assert len(small_training) == 2
    assert len(list((tmp_path / "cache" / "checkpoints").iterdir())) == 2
    assert [p.name for p in paths] == ["policy.pt"] * 2 + [BEST_WEIGHTS_NAME] * 2
    assert [p.parent for p in paths[:2]] == [p.parent for p in paths[2:]]
    run = api.run_scenario(scn, tmp_path / "run", workers=1)
    assert len(small_training) == 2  # the run trained nothing more
    learned = json.loads((tmp_path / "run" / "run.json").read_text())["learned"]
    recs = {(r["policy"], r["train_seed"]): r for r in learned}
    for seed, (last, best) in enumerate(zip(paths[:2], paths[2:], strict=True)):
        r = recs[("best", seed)]
        sidecar = json.loads(best.with_suffix(".json").read_text())
        assert (r["checkpoint"], r["select"]) == (str(best), "best_validation")
        assert r["sha256"] == sidecar["weights_sha256"][:16]
        assert r["selected_step"] == sidecar["selection"]["global_step"]
        assert recs[("last", seed)]["checkpoint"] == str(last)
    # the replay of a best-validation episode is the run's episode (its weights, not the last)
    e = pd.read_parquet(tmp_path / "run" / "episodes.parquet")
    rows = e[(e["policy"] == "best") & (e["train_seed"] == 0)]
    assert len(rows) == 4
    for _, row in rows.iterrows():
        tr, _ = replay_episode(load_scenario(tmp_path / "run" / "scenario.resolved.yaml"),
                               "best", seed=int(row["seed"]), episode=int(row["episode"]),
                               condition=row["condition"], learned=learned)
        rec = tr.records[0].as_dict()
        for col in ("success", "tokens", "time_s", "ri", "steps", "return_"):
            assert rec[col] == row[col], col
    assert "select: best_validation" in (tmp_path / "run" / "report.md").read_text()
    assert set(run.summary["policy"]) == {"never", "last", "best"}


@pytest.mark.slow
def test_a_cached_folder_without_the_best_file_trains_again_only_for_best_validation(
        tmp_path, monkeypatch, small_training):
    monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path / "cache"))
    last = _scenario([{"kind": "ppo", "train_steps": STEPS}])
    best = _scenario([{"kind": "ppo", "train_steps": STEPS, "select": "best_validation"}])
    (path,) = ensure_trained(training_jobs(last))
    before = {n: (path.parent / n).read_bytes() for n in ("policy.pt", BEST_WEIGHTS_NAME)}
    for name in (BEST_WEIGHTS_NAME, "policy_best.json"):  # as trained before this change
        (path.parent / name).unlink()
    notes: list[str] = []
    assert ensure_trained(training_jobs(last), note=notes.append) == [path]
    assert notes == [] and len(small_training) == 1  # select: last needs no best file
    assert [t.status for t in trainings(best)] == ["to train"]
    assert ensure_trained(training_jobs(best), note=notes.append) == [
        path.with_name(BEST_WEIGHTS_NAME)]
    assert len(small_training) == 2 and len(notes) == 1
    assert f"{path.parent} has no {BEST_WEIGHTS_NAME}" in notes[0] and "training it again" in notes[0]
    # trained again, the same training gives the same files' weights
    assert (path.parent / "policy.pt").read_bytes() == before["policy.pt"]
    assert (path.parent / BEST_WEIGHTS_NAME).read_bytes() == before[BEST_WEIGHTS_NAME]


def test_select_is_not_part_of_the_cache_key():
    scn = _scenario([{"kind": "ppo", "name": "a"},
                     {"kind": "ppo", "name": "b", "select": "best_validation"}])
    a, b = training_jobs(scn)
    assert a.spec == b.spec
    assert a.checkpoint().parent == b.checkpoint().parent
    assert (a.checkpoint().name, b.checkpoint().name) == ("policy.pt", BEST_WEIGHTS_NAME)


@pytest.mark.parametrize("extra, message", [
    ({"select": "best"}, "select"),
    ({"select": "best_validation", "checkpoint": "x.pt"}, "with checkpoint, name the file"),
    ({"select": "best_validation", "history_encoder": "gru"}, "gru history encoder"),
])
def test_a_bad_select_is_a_scenario_error_naming_the_field(extra, message):
    d = load_scenario(SCENARIOS / "runtime_delivery.yaml").model_dump(mode="json")
    d["policies"] = [{"kind": "ppo", **extra}]
    with pytest.raises(ScenarioError, match=message) as e:
        scenario_from_dict(d, source=SCENARIOS / "runtime_delivery.yaml")
    assert "runtime_delivery.yaml" in str(e.value) and "policies" in str(e.value)


def test_a_bad_select_in_a_file_ends_the_cli_with_one_line_and_exit_2(tmp_path):
    text = (SCENARIOS / "runtime_delivery.yaml").read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("kind: ppo", "kind: ppo\n    select: newest", 1))
    assert bad.read_text() != text
    env = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1"}
    r = subprocess.run([sys.executable, "-m", "rarrl_des.cli", "run", str(bad)],
                       capture_output=True, text=True, env=env, timeout=120)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert "bad.yaml" in lines[0] and "select" in lines[0] and "Traceback" not in r.stderr


def test_early_stop_patience_is_in_the_cache_key_and_none_keeps_the_old_keys():
    from rarrl_des.rl.spec import TrainSpec

    # the keys of trainings without early stop (and with the even start, D65) are those from
    # before it existed (computed with the code of 88d3893): no cached training is invalidated
    assert TrainSpec(kind="ppo", variant="full", steps=2048, seed=0,
                     think_prior="even").key("abc") == "b7848b259a40f3d7"
    assert TrainSpec(kind="constrained_ppo", variant="no_budget", steps=4096, seed=3,
                     cost_limit=1.5, randomize=(("llm.latency.inflation", 1.0, 3.0),),
                     think_prior="even").key("abc") == "ffa5bfc89aa149bb"
    scn = _scenario([{"kind": "ppo"}, {"kind": "ppo", "name": "es", "early_stop_patience": 2}])
    a, b = training_jobs(scn)
    assert b.spec.early_stop_patience == 2 and a.checkpoint().parent != b.checkpoint().parent


#: Twenty updates: validations after 5, 10, 15 and 20.
LONG = 128 * 20


@pytest.mark.slow
def test_early_stop_ends_after_patience_validations_without_a_new_best(tmp_path):
    scn = _scenario([{"kind": "ppo", "train_steps": LONG, **EVEN}])
    spec = spec_for(scn.policies[1], scn)
    full = train_policy(scn, spec, tmp_path / "full", **SMALL_PPO).log
    stopped_spec = replace(spec, early_stop_patience=1)
    path, log = train_policy(scn, stopped_spec, tmp_path / "stop", **SMALL_PPO)
    # where it must stop, from the full training's validation returns: the first validation
    # that is not a new best
    val = full["val_return"].dropna()
    stop = next(i for k, i in enumerate(val.index) if k > 0 and val.loc[i] <= val.iloc[:k].max())
    assert stop < len(full) - 1  # (the fixture's point: it does stop early)
    same = [c for c in full.columns if c not in ("sps", "selected")]  # (sps: a clock)
    pd.testing.assert_frame_equal(log[same], full[same].iloc[: stop + 1])  # the same until then
    assert log["selected"].tolist() == [i == int(log["val_return"].idxmax())
                                        for i in range(len(log))]
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["stopped_early_at_update"] == int(full["update"].iloc[stop])
    assert meta["training_steps"] == int(full["global_step"].iloc[stop])
    assert json.loads((tmp_path / "full" / "policy.json").read_text())[
        "stopped_early_at_update"] is None
