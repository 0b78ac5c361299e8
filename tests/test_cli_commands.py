"""The CLI commands wired on top of the core: report, train (short), and their errors."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pandas as pd
import pytest
from conftest import BASELINES, SCENARIOS


def cli(*args: str, env: dict | None = None, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rarrl_des.cli", *args], capture_output=True,
                          text=True, env={**os.environ, **(env or {})}, cwd=cwd, timeout=600)


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "bs"
    r = cli("run", str(SCENARIOS / "budget_shock.yaml"), "--set", BASELINES, "--seeds", "2",
            "--episodes", "10", "--out", str(out))
    assert r.returncode == 0, r.stderr
    return out


def _files(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


@pytest.mark.slow
def test_report_writes_a_new_report_beside_the_run(small_run, tmp_path):
    before_files = _files(small_run)
    before = pd.read_csv(small_run / "summary.csv")
    assert set(before["reference"]) == {"always"}
    out = tmp_path / "rep"
    r = cli("report", str(small_run), "--reference", "heuristic", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert _files(small_run) == before_files  # the run directory is never rewritten
    after = pd.read_csv(out / "summary.csv")
    assert set(after["reference"]) == {"heuristic"}
    # Same statistics, only the paired tests change: the reference row has no p-value.
    pd.testing.assert_series_equal(before["tsr"], after["tsr"])
    ref = after[after["policy"] == "heuristic"]
    assert ref["p_tsr"].isna().all()
    assert after[after["policy"] == "always"]["p_tsr"].notna().all()
    text = (out / "report.md").read_text()
    assert "heuristic (ref)" in text
    # Provenance: the run's own command and seeds are kept, then this report's command.
    run = json.loads((small_run / "run.json").read_text())
    assert run["command"].startswith("rarrl-des run ") and run["command"] in text
    assert "test seeds 0..1 x 10 episodes" in text and "rarrl-des report " in text
    for f in ("tsr_vs_tokens.png", "tsr_by_condition.png", "timeline.png"):
        assert (out / f).is_file(), f
    # Without --out: a new folder beside the run, never the run itself.
    r = cli("report", str(small_run), "--reference", "never")
    assert r.returncode == 0, r.stderr
    beside = [p for p in small_run.parent.iterdir() if p.name.startswith("bs-report-")]
    assert len(beside) == 1 and (beside[0] / "report.md").is_file()
    assert _files(small_run) == before_files


@pytest.mark.slow
@pytest.mark.parametrize("damage", ["infinite", "truncated", "no column", "text success",
                                    "negative tokens", "duplicated rows", "unknown policy"])
def test_report_on_damaged_episodes_is_one_line_and_writes_nothing(small_run, tmp_path, damage):
    run = tmp_path / "run"
    shutil.copytree(small_run, run)
    episodes = run / "episodes.parquet"
    if damage == "infinite":
        df = pd.read_parquet(episodes)
        df.loc[3, "time_s"] = float("inf")
        df.to_parquet(episodes, index=False)
    elif damage == "truncated":
        episodes.write_bytes(episodes.read_bytes()[:500])
    elif damage == "no column":
        pd.read_parquet(episodes).drop(columns=["tokens"]).to_parquet(episodes, index=False)
    else:  # issue 30 item 13: values a run cannot have written
        df = pd.read_parquet(episodes)
        if damage == "text success":
            df["success"] = df["success"].map({True: "yes", False: "no"})
        elif damage == "negative tokens":
            df.loc[5, "tokens"] = -40
        elif damage == "duplicated rows":
            df = pd.concat([df, df.iloc[[2]]], ignore_index=True)
        else:
            df.loc[df["policy"] == "never", "policy"] = "oracle"
        df.to_parquet(episodes, index=False)
    before = _files(run)
    out = tmp_path / "rep"
    r = cli("report", str(run), "--out", str(out))
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "episodes.parquet" in lines[0]
    assert {"infinite": "time_s", "truncated": "cannot read", "no column": "tokens",
            "text success": "column success: holds", "negative tokens": "column tokens: 1 "
            "negative", "duplicated rows": "1 episodes appear twice",
            "unknown policy": "['oracle'] are not the run's"}[damage] in lines[0]
    assert not out.exists() and _files(run) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no temporary folder left


@pytest.mark.slow
def test_report_errors_are_one_line(small_run, tmp_path):
    r = cli("report", str(tmp_path))
    assert r.returncode == 2 and "not a run directory" in r.stderr
    assert "Traceback" not in r.stderr
    r = cli("report", str(small_run), "--reference", "nobody")
    assert r.returncode == 2 and "not a policy of this run" in r.stderr


@pytest.mark.slow  # trains a policy
def test_train_writes_checkpoint_log_and_curve(tmp_path):
    out = tmp_path / "train"
    r = cli("train", str(SCENARIOS / "runtime_delivery.yaml"), "--steps", "2048", "--out", str(out))
    assert r.returncode == 0, r.stderr
    for f in ("policy.pt", "policy.json", "policy_best.pt", "policy_best.json", "train_log.csv",
              "learning_curve.png"):
        assert (out / f).is_file(), f
    # one update: its validation is the best, and the command says where the best was
    assert "best validation return" in r.stderr and "at update 1 of 1, step 2,048" in r.stderr
    meta = json.loads((out / "policy.json").read_text())
    assert meta["policy_kind"] == "ppo" and meta["action_n"] == 7
    log = pd.read_csv(out / "train_log.csv")
    assert {"global_step", "return_mean", "tsr", "tokens_mean", "approx_kl", "clipfrac",
            "entropy", "explained_variance", "sps", "selected"} <= set(log.columns)
    assert log["selected"].tolist() == [True]
    # Refuses to overwrite, and a bad policy name is a one-line error.
    r = cli("train", str(SCENARIOS / "runtime_delivery.yaml"), "--steps", "2048", "--out", str(out))
    assert r.returncode == 2 and "already exists" in r.stderr
    r = cli("train", str(SCENARIOS / "runtime_delivery.yaml"), "--policy", "dqn")
    assert r.returncode == 2 and "--policy" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.slow  # trains a policy
def test_train_writes_into_the_cache_that_run_reads(tmp_path):
    """`train S` then `run S` trains nothing twice; the rounding of --steps is stated;
    `run --checkpoint DIR` uses a given checkpoint (and trains nothing)."""
    scn = str(SCENARIOS / "runtime_delivery.yaml")
    policies = "policies=[{kind: always}, {kind: ppo, train_steps: 3000}]"
    env = {"RARRL_DES_CACHE": str(tmp_path / "cache")}
    r = cli("train", scn, "--steps", "3000", "--set", policies, env=env)
    assert r.returncode == 0, r.stderr
    assert "2,048 steps (asked 3,000: whole rollouts of 2,048 steps)" in r.stderr
    entries = list((tmp_path / "cache" / "checkpoints").iterdir())
    assert len(entries) == 1 and (entries[0] / "policy.pt").is_file()
    r = cli("validate", scn, "--set", policies, env=env)
    assert r.returncode == 0, r.stderr
    assert f"plan: learned policy ppo: cached ({entries[0].name})" in r.stderr
    assert "to train" not in r.stderr
    r = cli("train", scn, "--steps", "3000", "--set", policies, env=env)
    assert r.returncode == 0 and "already trained" in r.stderr
    # A given checkpoint, with an empty cache: nothing is trained, run.json names it.
    out = tmp_path / "run"
    r = cli("run", scn, "--set", policies, "--checkpoint", str(entries[0]), "--seeds", "1",
            "--episodes", "2", "--out", str(out), env={"RARRL_DES_CACHE": str(tmp_path / "c2")})
    assert r.returncode == 0, r.stderr
    assert "(given)" in r.stderr and "training" not in r.stderr
    learned = json.loads((out / "run.json").read_text())["learned"]
    assert learned[0]["checkpoint"] == str(entries[0] / "policy.pt")
    assert learned[0]["steps"] == 2048 and learned[0]["seed"] == 0
    assert not (tmp_path / "c2").exists()
    r = cli("run", scn, "--set", policies, "--checkpoint", "nobody=x", "--out", str(out))
    assert r.returncode == 2 and "not a learned policy" in r.stderr


@pytest.mark.slow
def test_trace_of_a_run_directory_replays_the_recorded_episode(small_run, tmp_path):
    """The replay uses the run's tuned parameters: its totals equal the episodes.parquet row."""
    episodes = pd.read_parquet(small_run / "episodes.parquet")
    tuned = json.loads((small_run / "run.json").read_text())["tuned"]
    assert set(tuned) == {"fixed", "heuristic"}
    for policy, seed, episode, condition in [("fixed", 1, 7, "shock"),
                                             ("heuristic", 0, 3, "no_shock")]:
        r = cli("trace", str(small_run), "--policy", policy, "--seed", str(seed), "--episode",
                str(episode), "--condition", condition)
        assert r.returncode == 0, r.stderr
        row = episodes[(episodes["policy"] == policy) & (episodes["seed"] == seed)
                       & (episodes["episode"] == episode)
                       & (episodes["condition"] == condition)].iloc[0]
        assert f"parameters: {row['params']} (tuned in the run)" in r.stderr
        end = [ln for ln in r.stdout.splitlines() if ln.startswith("robot 0: ")][0]
        assert (f"after {row['steps']} steps, {row['time_s']:.2f} s, {row['tokens']} tokens, "
                f"{row['n_calls']} LLM calls ({row['n_failed_calls']} failed), "
                f"return {row['return_']:+.3f}") in end
        assert r.stdout.splitlines()[0].split()[:4] == ["t", "start-end", "(s)", "step"]
        assert (condition == "shock") == ("budget shock at t=" in r.stdout)
    # A scenario file: --params chooses, and the parameters used are said.
    r = cli("trace", str(SCENARIOS / "budget_shock.yaml"), "--set", BASELINES, "--policy",
            "fixed", "--params", "k=5", "--seed", "1", "--episode", "7", "--condition", "shock")
    assert r.returncode == 0 and "parameters: k=5 (given with --params)" in r.stderr
    row = episodes[(episodes["policy"] == "fixed") & (episodes["seed"] == 1)
                   & (episodes["episode"] == 7) & (episodes["condition"] == "shock")].iloc[0]
    assert f"{row['tokens']} tokens" in r.stdout
    r = cli("trace", str(small_run), "--policy", "fixed", "--params", "k=3")
    assert r.returncode == 2 and "replayed as it ran" in r.stderr
    r = cli("trace", str(small_run), "--policy", "fixed", "--seed", "-1")
    assert r.returncode == 2 and "Traceback" not in r.stderr


@pytest.mark.slow  # runs the scenario twice
def test_eval_set_changes_only_the_evaluation_worlds(small_run, tmp_path):
    """--eval-set: baselines tuned on the scenario as it is (the plain run's choice), every
    condition evaluated under the change (the same episodes as --set for untuned policies)."""
    common = [str(SCENARIOS / "budget_shock.yaml"), "--set", BASELINES, "--seeds", "2",
              "--episodes", "10"]
    slow = "llm.latency.inflation=4"
    r = cli("run", *common, "--eval-set", slow, "--out", str(tmp_path / "e"))
    assert r.returncode == 0, r.stderr
    assert f"plan: evaluated with --eval-set {slow}" in r.stderr
    r = cli("run", *common, "--set", slow, "--out", str(tmp_path / "s"))
    assert r.returncode == 0, r.stderr
    run_e = json.loads((tmp_path / "e" / "run.json").read_text())
    assert run_e["eval_overrides"] == [slow]
    assert run_e["tuned"] == json.loads((small_run / "run.json").read_text())["tuned"]
    e, s, plain = (pd.read_parquet(p / "episodes.parquet")
                   for p in (tmp_path / "e", tmp_path / "s", small_run))
    for pol in ("never", "always"):  # untuned: evaluated in the changed world either way
        cols = ["condition", "seed", "episode", "success", "time_s", "tokens"]
        pd.testing.assert_frame_equal(e[e.policy == pol][cols].reset_index(drop=True),
                                      s[s.policy == pol][cols].reset_index(drop=True))
    always = plain[plain.policy == "always"]["time_s"].mean()
    assert e[e.policy == "always"]["time_s"].mean() > always  # a slower LLM: longer episodes
    assert "--eval-set" in (tmp_path / "e" / "report.md").read_text()


def test_reproduce_plan_counts_the_training_seeds_reproduce_trains(tmp_path, monkeypatch):
    """The plan ``rarrl-des reproduce`` prints counts the trainings the reproduction runs: 5
    training seeds per learned entry (the plan once built its studies with one seed)."""
    from rarrl_des.cli.tools import _reproduce_plan
    from rarrl_des.studies.reproduce import TRAIN_SEEDS, study_scenarios
    from rarrl_des.studies.study import training_groups

    monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path / "cache"))
    scns = study_scenarios(tmp_path, False, ["budget_shock"])
    learned = [p for s in scns for p in s.policies if p.is_learned and not p.checkpoint]
    assert learned and all(p.train_seeds == TRAIN_SEEDS for p in learned)
    n = sum(len(g) for g in training_groups(scns))
    line = _reproduce_plan(tmp_path, False, 2, ["budget_shock"])[1]
    assert line.startswith(f"{n} learned policies: 0 cached, {n} to train"), line


def test_reproduce_plan_estimates_the_studies_from_their_measured_times(tmp_path, monkeypatch):
    from rarrl_des.cli.tools import _reproduce_plan
    from rarrl_des.studies.reproduce import STUDIES, STUDY_WALL_S

    monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path / "cache"))
    assert set(STUDY_WALL_S) == set(STUDIES)
    total = sum(STUDY_WALL_S.values())
    # two at a time: half the sum (the ceiling's time is shorter than that)
    assert STUDY_WALL_S["ceiling"] < total / 2
    assert _reproduce_plan(tmp_path, False, 2, None)[-1].startswith(
        f"studies: ~{total / 2 / 60:.0f} min on 2 workers")
    # one study: its own time, whatever the workers
    assert _reproduce_plan(tmp_path, False, 8, ["ceiling"])[-1].startswith(
        f"studies: ~{STUDY_WALL_S['ceiling'] / 60:.0f} min on 8 workers")
    assert "not estimated" in _reproduce_plan(tmp_path, True, 2, ["ceiling"])[0]
