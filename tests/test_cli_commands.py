"""The CLI commands wired on top of the core: report, train (short), and their errors."""

from __future__ import annotations

import json
import os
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


def test_report_recomputes_the_summary_against_another_reference(small_run):
    before = pd.read_csv(small_run / "summary.csv")
    assert set(before["reference"]) == {"always"}
    r = cli("report", str(small_run), "--reference", "heuristic")
    assert r.returncode == 0, r.stderr
    after = pd.read_csv(small_run / "summary.csv")
    assert set(after["reference"]) == {"heuristic"}
    # Same statistics, only the paired tests change: the reference row has no p-value.
    pd.testing.assert_series_equal(before["tsr"], after["tsr"])
    ref = after[after["policy"] == "heuristic"]
    assert ref["p_tsr"].isna().all()
    assert after[after["policy"] == "always"]["p_tsr"].notna().all()
    assert "heuristic (ref)" in (small_run / "report.md").read_text()


def test_report_errors_are_one_line(small_run, tmp_path):
    r = cli("report", str(tmp_path))
    assert r.returncode == 2 and "not a run directory" in r.stderr
    assert "Traceback" not in r.stderr
    r = cli("report", str(small_run), "--reference", "nobody")
    assert r.returncode == 2 and "not a policy of this run" in r.stderr


def test_train_writes_checkpoint_log_and_curve(tmp_path):
    out = tmp_path / "train"
    r = cli("train", str(SCENARIOS / "runtime_delivery.yaml"), "--steps", "2048", "--out", str(out))
    assert r.returncode == 0, r.stderr
    for f in ("policy.pt", "policy.json", "train_log.csv", "learning_curve.png"):
        assert (out / f).is_file(), f
    meta = json.loads((out / "policy.json").read_text())
    assert meta["policy_kind"] == "ppo" and meta["action_n"] == 7
    log = pd.read_csv(out / "train_log.csv")
    assert {"global_step", "return_mean", "tsr", "tokens_mean", "approx_kl", "clipfrac",
            "entropy", "explained_variance", "sps"} <= set(log.columns)
    # Refuses to overwrite, and a bad policy name is a one-line error.
    r = cli("train", str(SCENARIOS / "runtime_delivery.yaml"), "--steps", "2048", "--out", str(out))
    assert r.returncode == 2 and "already exists" in r.stderr
    r = cli("train", str(SCENARIOS / "runtime_delivery.yaml"), "--policy", "dqn")
    assert r.returncode == 2 and "--policy" in r.stderr and "Traceback" not in r.stderr
