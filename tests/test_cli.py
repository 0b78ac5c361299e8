"""The command line, as a user runs it (a subprocess of ``rarrl_des.cli.main``)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from conftest import BASELINES, ROOT, SCENARIOS

from rarrl_des.scenario import load_scenario

SHOCK = str(SCENARIOS / "budget_shock.yaml")
FAST = ["--set", BASELINES, "--set", "evaluation.validation_episodes=10"]


def cli(*args: str, cwd: Path | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1"}
    env.pop("CI", None)
    return subprocess.run([sys.executable, "-m", "rarrl_des.cli", *args], capture_output=True,
                          text=True, cwd=cwd or ROOT, env=env, timeout=timeout)


def one_line_error(r: subprocess.CompletedProcess) -> str:
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("error: ")
    return lines[0]


@pytest.mark.slow
def test_validate_ok():
    r = cli("validate", SHOCK)
    assert r.returncode == 0, r.stderr
    assert "ok (delivery; policies: never, always" in r.stdout
    assert "conditions: no_shock, shock" in r.stdout


def test_validate_error_is_one_line_with_exit_code_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("task: {kind: delivery, p_naw: 0.1}\npolicies: [{kind: never}]\n")
    line = one_line_error(cli("validate", str(bad)))
    assert str(bad) in line and "task.p_naw: unknown key (did you mean 'p_nav'?)" in line


@pytest.mark.slow
def test_validate_error_traceback_with_debug(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("- not a mapping\n")
    r = cli("--debug", "validate", str(bad))
    assert r.returncode != 0
    assert "Traceback" in r.stderr and "ScenarioError" in r.stderr


@pytest.mark.slow
def test_validate_bad_set_and_missing_file(tmp_path):
    line = one_line_error(cli("validate", SHOCK, "--set", "llm.latency.inflaton=2"))
    assert "budget_shock.yaml" in line and "did you mean 'inflation'" in line
    line = one_line_error(cli("validate", SHOCK, "--set", "llm.latency.inflation=fast"))
    assert "llm.latency.inflation" in line
    line = one_line_error(cli("validate", str(tmp_path / "nope.yaml")))
    assert "no such scenario file" in line


def tiny_training() -> list[str]:
    """``--set``s that train the scenario's learned policies for a few steps only."""
    out = []
    for i, p in enumerate(load_scenario(SHOCK).policies):
        if p.is_learned:
            out += ["--set", f"policies[{i}].train_steps=2048"]
    return out


@pytest.mark.slow
def test_run_writes_a_run_directory_and_refuses_to_overwrite(tmp_path, monkeypatch):
    """The shipped scenario as is (learned policies trained briefly into a fresh cache)."""
    monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "run"
    r = cli("run", SHOCK, "--seeds", "1", "--episodes", "5", "--out", str(out), *tiny_training(),
            "--set", "evaluation.validation_episodes=10")
    assert r.returncode == 0, r.stderr
    for name in ("summary.csv", "episodes.parquet", "report.md", "scenario.resolved.yaml"):
        assert (out / name).is_file(), name
    assert list(out.glob("*.png"))
    summary = pd.read_csv(out / "summary.csv")
    assert set(summary["condition"]) == {"no_shock", "shock"}
    policies = [p.label for p in load_scenario(SHOCK).policies]
    assert list(summary["policy"]) == policies * 2
    assert (summary["n_episodes"] == 5).all() and (summary["n_seeds"] == 1).all()
    for col in ("policy", "condition", "n_episodes", "n_seeds", "tsr", "tsr_std", "tsr_se", "el",
                "time_s", "llm_time_s", "llm_wait_s", "tokens", "rf", "ri", "re"):
        assert col in summary.columns, col
    assert len(pd.read_parquet(out / "episodes.parquet")) == 2 * 5 * len(policies)
    assert not list(tmp_path.glob(".run.*"))  # no temporary folder left behind
    before = (out / "summary.csv").stat().st_mtime_ns

    line = one_line_error(cli("run", SHOCK, "--seeds", "1", "--episodes", "5", "--out", str(out), *FAST))
    assert "already exists" in line and "--overwrite" in line
    assert (out / "summary.csv").stat().st_mtime_ns == before

    r = cli("run", SHOCK, "--seeds", "1", "--episodes", "3", "--out", str(out), "--overwrite", *FAST)
    assert r.returncode == 0, r.stderr
    assert (pd.read_csv(out / "summary.csv")["n_episodes"] == 3).all()


def test_refusing_an_existing_out_dir_runs_nothing(tmp_path):
    from rarrl_des.api import run_scenario
    from rarrl_des.errors import UserError

    (tmp_path / "run").mkdir()
    started = []
    with pytest.raises(UserError, match="already exists"):
        run_scenario(load_scenario(SHOCK, [BASELINES]), tmp_path / "run", seeds=1, episodes=2,
                     progress=lambda desc, total: started.append(desc))
    assert started == []


@pytest.mark.slow
def test_trace_prints_the_steps():
    r = cli("trace", SHOCK, "--policy", "never")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].split()[:5] == ["t", "start-end", "(s)", "step", "robot"]  # the header
    steps = [ln for ln in lines[1:] if ln.lstrip()[:1].isdigit()]
    assert steps and all(" ACT " in ln for ln in steps)
    assert steps[0].lstrip().startswith("0.00-") and steps[0].split()[2:4] == ["1", "0"]
    assert "parameters: none (the first candidate)" in r.stderr
    assert any(ln.startswith("robot 0: ") for ln in r.stdout.splitlines())
    again = cli("trace", SHOCK, "--policy", "never")
    assert again.stdout == r.stdout  # the same episode, the same log


@pytest.mark.slow
def test_trace_unknown_policy_is_a_user_error():
    line = one_line_error(cli("trace", SHOCK, "--policy", "nope"))
    assert "--policy 'nope': not a policy of this scenario" in line


@pytest.mark.slow
def test_error_text_is_printed_verbatim(tmp_path):
    """Error text is never read as rich markup: '[slow]' must not vanish as a style tag."""
    bad = tmp_path / "c.yaml"
    bad.write_text("task: {kind: delivery}\npolicies: [{kind: never}]\n"
                   "conditions: [{name: slow, set: {llm.latency.inflaton: 2}}]\n")
    line = one_line_error(cli("validate", str(bad)))
    assert "conditions[slow].set: llm.latency.inflaton" in line


def _cli_without_click(*args: str) -> subprocess.CompletedProcess:
    """The CLI in a process where ``import click`` fails, as after the README's user install
    (click is not a dependency; typer 0.29+ carries its own copy)."""
    code = ("import sys; sys.modules['click'] = None; sys.argv = ['rarrl-des', *sys.argv[1:]]; "
            "from rarrl_des.cli import main; main()")
    env = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1"}
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          cwd=ROOT, env=env, timeout=120)


@pytest.mark.parametrize("args", [
    ("run", SHOCK, "--episodes", "0"),
    ("run", SHOCK, "--workers", "0"),
    ("run", SHOCK, "--no-such-option"),
    ("trace", SHOCK),
])
def test_usage_error_without_click_is_exit_2_without_traceback(args):
    r = _cli_without_click(*args)
    assert "ModuleNotFoundError" not in r.stderr
    line = one_line_error(r)
    assert line.startswith(f"error: rarrl-des {args[0]}: ") and line.endswith(f"(see rarrl-des {args[0]} --help)")


def test_help_starts_without_the_heavy_libraries():
    """``rarrl-des --help`` loads typer and rich, not pandas, scipy, matplotlib or torch (the
    commands import them when they run): about 0.4 s of imports instead of 2-4 s."""
    code = ("import sys, rarrl_des.cli; print(sorted(m for m in "
            "('pandas', 'scipy', 'matplotlib', 'torch', 'pyarrow') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
    r = cli("--help")
    assert r.returncode == 0 and "run" in r.stdout and "report" in r.stdout


@pytest.mark.slow
def test_help_has_no_type_noise():
    for command in ("run", "trace", "train", "report", "validate", "sweep", "reproduce"):
        r = cli(command, "--help")
        assert r.returncode == 0, r.stderr
        assert "<bool>" not in r.stdout and "list[str]" not in r.stdout, (command, r.stdout)
    assert "--set KEY=VALUE" in cli("run", "--help").stdout


@pytest.mark.slow
def test_validate_recognises_a_sweep_file(tmp_path):
    sweep = ROOT / "scenarios" / "sweeps" / "latency_sweep.yaml"
    r = cli("validate", str(sweep))
    assert r.returncode == 0, r.stderr
    assert "ok (a sweep of delivery" in r.stdout
    assert "plan: 12 cells, 3,600 test episodes in all" in r.stderr  # 5 policies x 3 seeds x 20 x 12 cells
    bad = tmp_path / "bad_sweep.yaml"
    bad.write_text(sweep.read_text().replace("base: ../runtime_delivery.yaml",
                                             f"base: {ROOT / 'scenarios' / 'runtime_delivery.yaml'}")
                   .replace("llm.latency.inflation", "llm.latency.inflaton"))
    line = one_line_error(cli("validate", str(bad)))
    assert "inflaton" in line and "Field required" not in line


@pytest.mark.slow
def test_calibrate_writes_under_runs_by_default(tmp_path):
    trace = tmp_path / "data" / "lat.csv"
    trace.parent.mkdir()
    trace.write_text("latency_s\n" + "\n".join(f"{0.5 + 0.01 * i:.3f}" for i in range(60)) + "\n")
    r = cli("calibrate", str(trace), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in trace.parent.iterdir()) == ["lat.csv"]  # nothing beside it
    made = list((tmp_path / "runs").iterdir())
    assert len(made) == 1 and made[0].name.startswith("calibrate-lat-")
    assert (made[0] / "latency_block.yaml").is_file()


@pytest.mark.slow
def test_a_sweep_too_big_is_refused_before_any_cell_is_built(tmp_path):
    big = tmp_path / "big.yaml"
    values = ", ".join(str(1 + i / 1000) for i in range(1000))
    big.write_text(f"name: big\nbase: {ROOT / 'scenarios' / 'runtime_delivery.yaml'}\n"
                   f"grid:\n  llm.latency.inflation: [{values}]\n"
                   f"  evaluation.base_seed: [{', '.join(str(i) for i in range(1000))}]\n")
    for command in ("validate", "sweep"):
        line = one_line_error(cli(command, str(big), cwd=tmp_path, timeout=60))
        assert "grid: 1,000,000 cells, more than the 10,000 a sweep may have" in line
    assert not (tmp_path / "runs").exists()


@pytest.mark.slow
def test_reproduce_with_an_unknown_backend_is_one_line_and_writes_nothing(tmp_path):
    out = tmp_path / "rep"
    line = one_line_error(cli("reproduce", "--backend", "nope", "--out", str(out)))
    assert "--backend 'nope'" in line and "ray" in line
    assert not out.exists()


def test_no_command_prints_the_help_with_exit_2():
    r = cli()
    assert r.returncode == 2 and "Traceback" not in r.stderr + r.stdout
    assert "Usage: " in r.stderr + r.stdout and "reproduce" in r.stderr + r.stdout
