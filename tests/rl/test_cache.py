"""The training cache: several training seeds per learned entry, trained in parallel, with the
same checkpoints on every backend; a run plays every seed's policy on the same episodes."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pandas as pd
import pytest
import torch
from conftest import SCENARIOS

from rarrl_des.errors import UserError
from rarrl_des.experiment import run_scenario
from rarrl_des.rl.cache import TrainJob, ensure_trained, training_jobs
from rarrl_des.rl.spec import spec_for, with_train_seeds
from rarrl_des.rl.train import train_policy
from rarrl_des.scenario import load_scenario, scenario_from_dict

#: One PPO update (8 envs x 256 steps): the checkpoints differ by seed, training is quick.
STEPS = 2048


def _scenario(train_seeds: int = 2, steps: int = STEPS):
    """runtime_delivery with ``never`` and one RARRL entry trained with ``train_seeds`` seeds."""
    d = load_scenario(SCENARIOS / "runtime_delivery.yaml").model_dump(mode="json")
    d["policies"] = [{"kind": "never"},
                     {"kind": "ppo", "train_steps": steps, "train_seeds": train_seeds}]
    d["evaluation"].update(seeds=1, episodes=6, validation_seeds=1, validation_episodes=4,
                           workers=1, reference="never")
    d["conditions"] = []
    return scenario_from_dict(d, source=SCENARIOS / "runtime_delivery.yaml")


def _state_hash(path) -> str:
    sd = torch.load(path, map_location="cpu", weights_only=True)
    sd = sd.get("state_dict", sd)
    h = hashlib.sha256()
    for k in sorted(sd):
        h.update(k.encode())
        h.update(sd[k].detach().cpu().numpy().tobytes())
    return h.hexdigest()


def test_a_learned_entry_with_three_train_seeds_gives_three_jobs_with_their_own_checkpoints():
    scn = _scenario(train_seeds=3)
    jobs = training_jobs(scn)
    assert [j.train_seed for j in jobs] == [0, 1, 2]
    assert [j.spec.seed for j in jobs] == [0, 1, 2]
    assert len({j.checkpoint() for j in jobs}) == 3


def test_with_train_seeds_sets_every_learned_entry_and_leaves_baselines_alone():
    scn = with_train_seeds(_scenario(train_seeds=1), 5)
    assert [getattr(p, "train_seeds", None) for p in scn.policies] == [None, 5]


@pytest.mark.slow
def test_checkpoints_are_identical_serial_and_on_the_process_pool(tmp_path, monkeypatch):
    scn = _scenario(train_seeds=2)
    hashes = {}
    for backend, workers in (("serial", 1), ("process", 2)):
        monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path / backend))
        paths = ensure_trained(training_jobs(scn), workers=workers, backend=backend)
        assert [p.parent.parent for p in paths] == [tmp_path / backend / "checkpoints"] * 2
        hashes[backend] = [_state_hash(p) for p in paths]
    assert hashes["serial"] == hashes["process"]
    assert hashes["serial"][0] != hashes["serial"][1]  # the seeds train different policies


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["process", "ray"])
def test_training_on_the_pool_shows_progress_after_each_update_and_the_same_weights(
        tmp_path, monkeypatch, backend):
    """Two trainings of 3 updates on 2 workers: the progress advances after updates (more
    than once per training; the first advance is part of a training), ends at the total
    exactly, and the checkpoints are the serial ones; the step files' folder is gone."""
    from rarrl_des import _pool

    if backend == "ray":
        pytest.importorskip("ray")

    monkeypatch.setattr(_pool, "IDLE_S", 0.05)  # the parent polls often: no update is missed
    made: list[str] = []  # the temporary folders the parent makes
    real_mkdtemp = tempfile.mkdtemp
    monkeypatch.setattr(tempfile, "mkdtemp",
                        lambda *a, **kw: made.append(real_mkdtemp(*a, **kw)) or made[-1])
    scn = _scenario(train_seeds=2, steps=3 * STEPS)
    advances: list[int] = []

    def factory(description, total):
        assert (description, total) == ("training 2 policies", 2 * 3 * STEPS)
        return lambda n, info=None: advances.append(n)

    hashes = {}
    for name, workers in (("serial", 1), (backend, 2)):
        monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path / name))
        paths = ensure_trained(training_jobs(scn), factory if workers > 1 else None,
                               workers=workers, backend=name)
        hashes[name] = [_state_hash(p) for p in paths]
    assert hashes["serial"] == hashes[backend]
    assert sum(advances) == 2 * 3 * STEPS
    assert len([n for n in advances if n]) > 2 and 0 < advances[0] < 3 * STEPS, advances
    assert all(n % STEPS == 0 for n in advances)  # whole updates
    step_dirs = [Path(d) for d in made if Path(d).name.startswith("rarrl-des-progress-")]
    assert len(step_dirs) == 1 and not step_dirs[0].exists()  # made once, removed at the end


@pytest.mark.slow
def test_checkpoints_are_identical_on_ray(tmp_path, monkeypatch):
    pytest.importorskip("ray")
    scn = _scenario(train_seeds=2)
    hashes = {}
    for backend, workers in (("serial", 1), ("ray", 2)):
        monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path / backend))
        paths = ensure_trained(training_jobs(scn), workers=workers, backend=backend)
        hashes[backend] = [_state_hash(p) for p in paths]
    assert hashes["serial"] == hashes["ray"]


@pytest.mark.slow
def test_a_trained_job_is_not_trained_again(tmp_path, monkeypatch):
    monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path))
    scn = _scenario(train_seeds=1)
    (path,) = ensure_trained(training_jobs(scn))
    mtime = path.stat().st_mtime_ns
    job = TrainJob(scn, scn.policies[1], 0)
    assert ensure_trained([job]) == [path]
    assert path.stat().st_mtime_ns == mtime


@pytest.mark.slow
def test_every_training_seed_plays_the_same_episodes_and_the_summary_pools_them(tmp_path,
                                                                               monkeypatch):
    monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path))
    res = run_scenario(_scenario(train_seeds=2))
    ep = res.episodes
    assert sorted(ep.loc[ep["policy"] == "ppo", "train_seed"].unique()) == [0, 1]
    assert (ep.loc[ep["policy"] == "never", "train_seed"] == -1).all()
    key = ["seed", "episode"]
    by_seed = {s: g[key].reset_index(drop=True) for s, g in
               ep[ep["policy"] == "ppo"].groupby("train_seed")}
    pd.testing.assert_frame_equal(by_seed[0], by_seed[1])
    row = res.summary.set_index("policy").loc["ppo"]
    assert row["n_episodes"] == 12 and row["n_train_seeds"] == 2
    assert row["tsr"] == pytest.approx(ep.loc[ep["policy"] == "ppo", "success"].mean())


@pytest.mark.slow
def test_one_training_seed_plays_as_before(tmp_path, monkeypatch):
    """A 1-seed learned entry: its rows carry train_seed 0, the baselines' summary has no
    training-seed columns."""
    monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path))
    res = run_scenario(_scenario(train_seeds=1))
    ep = res.episodes
    assert set(ep.loc[ep["policy"] == "ppo", "train_seed"]) == {0}
    row = res.summary.set_index("policy")
    assert row.loc["ppo", "n_train_seeds"] == 1
    assert pd.isna(row.loc["never", "n_train_seeds"])


@pytest.mark.slow
def test_train_command_trains_several_seeds_into_one_folder_each(tmp_path):
    env = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1"}
    out = tmp_path / "trained"
    r = subprocess.run([sys.executable, "-m", "rarrl_des.cli", "train",
                        str(SCENARIOS / "runtime_delivery.yaml"), "--steps", str(STEPS),
                        "--train-seeds", "2", "--workers", "2", "--out", str(out)],
                       capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr
    for s in (0, 1):
        for name in ("policy.pt", "policy.json", "train_log.csv", "learning_curve.png"):
            assert (out / f"s{s}" / name).is_file(), (s, name)
    assert _state_hash(out / "s0" / "policy.pt") != _state_hash(out / "s1" / "policy.pt")


# -- a cache that is not usable, damaged entries, killed trainings (issue 14, item 7) ----------


def test_a_cache_that_is_a_file_fails_before_anything_is_trained(tmp_path, monkeypatch):
    blocker = tmp_path / "cache"
    blocker.write_text("not a folder")
    monkeypatch.setenv("RARRL_DES_CACHE", str(blocker))

    def no_training(*a, **k):
        raise AssertionError("trained before the cache was checked")

    monkeypatch.setattr("rarrl_des.rl.cache._train", no_training)
    with pytest.raises(UserError, match="training cache") as e:
        ensure_trained(training_jobs(_scenario(train_seeds=1)))
    assert str(blocker) in str(e.value) and "RARRL_DES_CACHE" in str(e.value)


@pytest.mark.slow
@pytest.mark.parametrize("damage", ["truncate", "no_log", "other_world"])
def test_a_damaged_cache_entry_is_trained_again_with_a_note(tmp_path, monkeypatch, damage):
    monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path))
    scn = _scenario(train_seeds=1)
    (path,) = ensure_trained(training_jobs(scn))
    good = _state_hash(path)
    if damage == "truncate":
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif damage == "no_log":
        (path.parent / "train_log.csv").unlink()
    else:  # a checkpoint of another observation (the no_history variant) in its place
        other = with_train_seeds(scn, 1).model_dump(mode="json")
        other["policies"][1]["variant"] = "no_history"
        (opath,) = ensure_trained(training_jobs(scenario_from_dict(
            other, source=SCENARIOS / "runtime_delivery.yaml")))
        for name in ("policy.pt", "policy.json"):
            (path.parent / name).write_bytes((opath.parent / name).read_bytes())
    notes = []
    assert ensure_trained(training_jobs(scn), note=notes.append) == [path]
    assert len(notes) == 1 and str(path.parent) in notes[0] and "damaged" in notes[0]
    assert _state_hash(path) == good  # the same training again: the same weights
    assert ensure_trained(training_jobs(scn), note=notes.append) == [path] and len(notes) == 1


@pytest.mark.slow
def test_a_training_killed_outright_leaves_no_temporary_folder_at_the_next_start(tmp_path):
    scn = _scenario(train_seeds=1)
    out = tmp_path / "trained"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    stale = tmp_path / f".trained.tmp-{dead}-abc123"  # what _io.stage_dir leaves when killed
    (stale / "sub").mkdir(parents=True)
    seen = []
    train_policy(scn, spec_for(scn.policies[1], scn), out,
                 progress=lambda diag: seen.append(stale.exists()))
    assert seen and not any(seen)  # gone before the first update, not after the training
    assert (out / "policy.pt").is_file()
    assert [p.name for p in tmp_path.iterdir()] == ["trained"]


@pytest.mark.slow
def test_run_with_an_unknown_training_backend_is_one_line_before_anything_runs(tmp_path):
    env = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1",
           "RARRL_DES_CACHE": str(tmp_path / "cache")}
    r = subprocess.run([sys.executable, "-m", "rarrl_des.cli", "run",
                        str(SCENARIOS / "runtime_delivery.yaml"), "--backend", "nope",
                        "--out", str(tmp_path / "run")],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "--backend 'nope'" in lines[0], r.stderr
    assert not (tmp_path / "run").exists() and not (tmp_path / "cache").exists()


@pytest.mark.slow
def test_run_with_a_cache_that_is_a_file_is_one_error_line_before_anything_runs(tmp_path):
    """Issue 14 item 7 at the CLI: ``RARRL_DES_CACHE`` naming a file ends the run with one
    error line naming it (after the plan), exit 2, before any training or episode; the file
    and the run directory are left as they were."""
    blocker = tmp_path / "cache"
    blocker.write_text("not a folder")
    env = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1", "RARRL_DES_CACHE": str(blocker)}
    r = subprocess.run([sys.executable, "-m", "rarrl_des.cli", "run",
                        str(SCENARIOS / "runtime_delivery.yaml"), "--out", str(tmp_path / "run")],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and not ln.startswith("plan:")]
    assert len(lines) == 1 and "training cache" in lines[0] and str(blocker) in lines[0], r.stderr
    assert "Traceback" not in r.stderr + r.stdout and "training ppo" not in r.stderr
    assert blocker.read_text() == "not a folder" and not (tmp_path / "run").exists()


@pytest.mark.slow
def test_a_study_pretrains_on_ray_with_the_serial_checkpoints(tmp_path, monkeypatch):
    """``reproduce --backend ray`` trains through ``study.pretrain``: the checkpoints it
    caches are the serial ones."""
    pytest.importorskip("ray")
    from rarrl_des.studies.study import pretrain
    scn = _scenario(train_seeds=2)
    hashes = {}
    for backend, workers in (("serial", 1), ("ray", 2)):
        monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path / backend))
        pretrain([scn], workers, log=lambda m: None, backend=backend)
        ckpts = sorted((tmp_path / backend).rglob("*.pt"))
        # each training's last and best-validation weights
        assert [p.name for p in ckpts] == ["policy.pt", "policy_best.pt"] * 2, ckpts
        hashes[backend] = [(p.parent.name, _state_hash(p)) for p in ckpts]
    assert hashes["serial"] == hashes["ray"]


@pytest.mark.slow
def test_a_list_of_checkpoints_plays_as_the_training_seeds_that_wrote_them(tmp_path, monkeypatch):
    """``checkpoint: [f0, f1]`` is the entry with 2 training seeds, loaded instead of trained:
    the same episodes, labelled with the same training seeds."""
    monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path / "cache"))
    scn = _scenario(train_seeds=2)
    files = [str(p) for p in ensure_trained(training_jobs(scn))]
    trained = run_scenario(scn).episodes
    d = scn.model_dump(mode="json")
    d["policies"][1] = {"kind": "ppo", "checkpoint": files}
    loaded_scn = scenario_from_dict(d, source=SCENARIOS / "runtime_delivery.yaml")
    assert [j.checkpoint() for j in training_jobs(loaded_scn)] == [Path(f) for f in files]
    import yaml  # the resolved scenario names every file, absolute, still as a list

    resolved = yaml.safe_load(loaded_scn.to_yaml())["policies"][1]["checkpoint"]
    assert resolved == [str(Path(f).resolve()) for f in files]
    loaded = run_scenario(loaded_scn).episodes
    cols = ["policy", "train_seed", "seed", "episode", "success", "tokens", "time_s"]
    pd.testing.assert_frame_equal(trained[cols].reset_index(drop=True),
                                  loaded[cols].reset_index(drop=True))
    assert sorted(loaded[loaded["policy"] == "ppo"]["train_seed"].unique()) == [0, 1]
    d["policies"][1]["checkpoint"] = []
    from rarrl_des.errors import ScenarioError

    with pytest.raises(ScenarioError, match="at least one file"):
        scenario_from_dict(d, source=SCENARIOS / "runtime_delivery.yaml")
