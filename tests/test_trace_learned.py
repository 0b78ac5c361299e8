"""Issue 16: ``trace RUN_DIR`` of a learned policy replays the run's episode exactly, sampled
(``deterministic: false``, drawing from the episode's ``policy`` stream, D52) or greedy, with
the checkpoint the run used; when that checkpoint is gone or has other weights the replay is
refused with one line instead of showing a different episode."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pandas as pd
import pytest
from conftest import SCENARIOS, save_random_checkpoint

from rarrl_des import api
from rarrl_des.errors import UserError
from rarrl_des.experiment.replay import replay_episode
from rarrl_des.scenario import load_scenario

SMALL = ["evaluation.validation_episodes=3", "evaluation.validation_seeds=1",
         "evaluation.reference=never"]


def cli(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1"}
    return subprocess.run([sys.executable, "-m", "rarrl_des.cli", *args], capture_output=True,
                          text=True, env=env, timeout=300)


@pytest.fixture(scope="module")
def learned_run(tmp_path_factory):
    """budget_shock with a greedy and a sampled learned policy (one random checkpoint), run
    into a folder: 2 conditions x 2 seeds x 4 episodes."""
    folder = tmp_path_factory.mktemp("learned_trace")
    base = load_scenario(SCENARIOS / "budget_shock.yaml", SMALL)
    ckpt = save_random_checkpoint(base, folder / "ckpt")[0]
    policies = (f"policies=[{{kind: never}}, {{kind: ppo, name: rl, checkpoint: {ckpt}}}, "
                f"{{kind: ppo, name: rl_s, deterministic: false, checkpoint: {ckpt}}}]")
    scn = load_scenario(SCENARIOS / "budget_shock.yaml", [*SMALL, policies])
    api.run_scenario(scn, folder / "run", seeds=2, episodes=4, workers=1)
    return folder / "run"


def _row(run, policy, condition, seed, episode) -> pd.Series:
    e = pd.read_parquet(run / "episodes.parquet")
    return e[(e["policy"] == policy) & (e["condition"] == condition) & (e["seed"] == seed)
             & (e["episode"] == episode)].iloc[0]


@pytest.mark.slow
def test_a_sampled_learned_policy_replays_its_recorded_episodes(learned_run):
    scn = load_scenario(learned_run / "scenario.resolved.yaml")
    learned = json.loads((learned_run / "run.json").read_text())["learned"]
    e = pd.read_parquet(learned_run / "episodes.parquet")
    sampled = e[e["policy"] == "rl_s"]
    assert sampled["ri"].sum() > 0  # it thinks: the draws matter
    for _, row in sampled.iterrows():
        tr, _ = replay_episode(scn, "rl_s", seed=int(row["seed"]), episode=int(row["episode"]),
                               condition=row["condition"], learned=learned)
        rec = tr.records[0].as_dict()
        for col in ("success", "tokens", "time_s", "ri", "steps", "return_"):
            assert rec[col] == row[col], (col, row["condition"], row["seed"], row["episode"])


@pytest.mark.slow
def test_trace_of_a_run_prints_the_sampled_episode_and_refuses_other_weights(learned_run, tmp_path):
    for policy in ("rl_s", "rl"):
        row = _row(learned_run, policy, "shock", 1, 2)
        r = cli("trace", str(learned_run), "--policy", policy, "--seed", "1", "--episode", "2",
                "--condition", "shock")
        assert r.returncode == 0, r.stderr
        end = [ln for ln in r.stdout.splitlines() if ln.startswith("robot 0: ")][0]
        assert (f"after {row['steps']} steps, {row['time_s']:.2f} s, {row['tokens']} tokens, "
                f"{row['n_calls']} LLM calls") in end, (policy, end)
    # The run's checkpoint with other weights than it had: refused, one line, exit 2.
    copy = tmp_path / "run"
    shutil.copytree(learned_run, copy)
    record = json.loads((copy / "run.json").read_text())
    for rec in record["learned"]:
        rec["sha256"] = "0" * 16
    (copy / "run.json").write_text(json.dumps(record))
    r = cli("trace", str(copy), "--policy", "rl_s")
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert "has other weights than the run used" in lines[0] and "0000000000000000" in lines[0]


@pytest.mark.slow
def test_a_replay_without_the_runs_checkpoint_is_refused(learned_run):
    scn = load_scenario(learned_run / "scenario.resolved.yaml")
    learned = json.loads((learned_run / "run.json").read_text())["learned"]
    gone = [dict(r, checkpoint=str(learned_run / "nowhere" / "policy.pt")) for r in learned]
    with pytest.raises(UserError, match="the run's checkpoint .* is gone"):
        replay_episode(scn, "rl_s", learned=gone)
    with pytest.raises(UserError, match="records no checkpoint"):
        replay_episode(scn, "rl_s", learned=[])
    with pytest.raises(UserError, match=r"--train-seed 3: 'rl_s' is trained with seeds \[0\]"):
        replay_episode(scn, "rl_s", train_seed=3, learned=learned)
    with pytest.raises(UserError, match="not a learned policy"):
        replay_episode(scn, "never", train_seed=0)
