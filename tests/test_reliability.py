"""Reliability: every bad input gets a clear answer, nothing is lost or half-written, long
runs stay bounded (docs/reliability.md lists every case).

Most command-line cases run ``rarrl_des.cli.main`` in-process (fast); the ones about signals,
kill -9 and a pickle that carries code run a real ``rarrl-des`` subprocess.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pandas as pd
import pytest
import yaml
from conftest import BASELINES, ROOT, SCENARIOS, default_sigint, save_random_checkpoint

from rarrl_des import cli
from rarrl_des.errors import EpisodeError, UserError

BASE = {"task": {"kind": "delivery"}, "policies": [{"kind": "never"}]}
SMALL = {"seeds": 1, "episodes": 2, "validation_seeds": 1, "validation_episodes": 2}
SHOCK = SCENARIOS / "budget_shock.yaml"
DELIVERY = SCENARIOS / "runtime_delivery.yaml"
TWO = "policies=[{kind: never}, {kind: always}]"


# --- helpers ----------------------------------------------------------------------------


def scenario_file(folder: Path, data, name: str = "s.yaml") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / name
    p.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False))
    return p


def merged(**sections):
    d = json.loads(json.dumps(BASE))
    d["evaluation"] = dict(SMALL)
    for k, v in sections.items():
        if isinstance(v, dict) and isinstance(d.get(k), dict):
            d[k] = {**d[k], **v}
        else:
            d[k] = v
    return d


def main_cli(monkeypatch, capsys, *args: str) -> tuple[int, str, str]:
    """Run ``rarrl_des.cli.main`` in this process: (exit code, stdout, stderr)."""
    monkeypatch.setattr(sys, "argv", ["rarrl-des", *map(str, args)])
    old = signal.getsignal(signal.SIGTERM)
    code = 0
    try:
        cli.main()
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    finally:
        signal.signal(signal.SIGTERM, old)
    out, err = capsys.readouterr()
    return code, out, err


def one_line(code: int, err: str, expect: int = 2, after_progress: bool = False) -> str:
    """The one error line (``after_progress``: a progress bar may be printed above it)."""
    assert code == expect, (code, err)
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    while lines and lines[0].startswith("plan: "):  # the run's plan, said before any work
        lines = lines[1:]
    if after_progress:
        lines = [ln for ln in lines if not ln.startswith("plan: ")]
        assert all(" seeds" in ln for ln in lines[:-1]), err
        lines = lines[-1:]
    assert len(lines) == 1, err
    assert lines[0].startswith("error: "), lines[0]
    return lines[0]


def nothing_written(out: Path) -> None:
    """Neither the run directory nor any temporary folder of it exists."""
    assert not out.exists(), sorted(out.iterdir())
    assert not list(out.parent.glob(f".{out.name}.*")), list(out.parent.glob(f".{out.name}.*"))


def run_cli(*args: str, cwd: Path | None = None, timeout: float = 120,
            **kw) -> subprocess.CompletedProcess:
    env = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1", **kw.pop("env", {})}
    return subprocess.run([sys.executable, "-m", "rarrl_des.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd or ROOT, env=env,
                          timeout=timeout, **kw)


def spawn_cli(*args: str, env: dict | None = None) -> subprocess.Popen:
    """A ``rarrl-des`` subprocess in its own process group (Ctrl-C goes to the group)."""
    e = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1", **(env or {})}
    return subprocess.Popen([sys.executable, "-m", "rarrl_des.cli", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT, env=e, start_new_session=True,
                            preexec_fn=default_sigint)


def wait_for(cond, timeout: float, proc: subprocess.Popen | None = None, what: str = "") -> None:
    t0 = time.monotonic()
    while not cond():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"process ended (rc {proc.returncode}) before {what}: "
                                 f"{proc.stderr.read() if proc.stderr else ''}")
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def children(pid: int) -> set[int]:
    out = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.add(int(stat.parent.name))
    return out


def ctrl_c_once(proc: subprocess.Popen, cond, timeout: float, what: str,
                before=lambda: True) -> tuple[float, set[int]]:
    """Once ``cond()`` holds (and ``before()`` too, asserted), Ctrl-C to ``proc``'s process
    group; ``(seconds until it ended, its children just before)``. Killed if it outlives 30 s."""
    try:
        wait_for(cond, timeout, proc, what)
        assert before()
        kids = children(proc.pid)
        t0 = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout=30)
        return time.monotonic() - t0, kids
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


# --- scenario files: one line naming the file and the field, exit 2, nothing written ------

SCENARIO_CASES = [
    # (id, file content, expected words, field)
    ("not-yaml", "task: [1, 2\n", "not valid YAML at line 2", None),
    ("not-a-mapping", "- 1\n- 2\n", "a scenario must be a YAML mapping, got list", None),
    ("empty-file", "", "a scenario must be a YAML mapping, got NoneType", None),
    ("unknown-key", merged(task={"kind": "delivery", "p_naw": 0.1}),
     "unknown key (did you mean 'p_nav'?)", "task.p_naw"),
    ("unknown-top-key", merged(polices=[{"kind": "never"}]),
     "unknown key (did you mean 'policies'?)", "polices"),
    ("wrong-type", merged(task={"kind": "delivery", "horizon": "long"}), "valid integer", "task.horizon"),
    ("wrong-type-mapping", merged(llm=[1, 2]), "valid dictionary", "llm"),
    ("probability-above-1", merged(task={"kind": "delivery", "p_nav": 1.5}),
     "less than or equal to 1", "task.p_nav"),
    ("probability-below-0", merged(reasoning={"eta_planner": -0.1}),
     "greater than or equal to 0", "reasoning.eta_planner"),
    ("probability-nan", merged(task={"kind": "delivery", "p_fp": float("nan")}),
     "finite number", "task.p_fp"),
    ("negative-duration", merged(robot={"durations": {"navigate": {"mean_s": -1.0}}}),
     "greater than or equal to 0", "robot.durations.navigate.mean_s"),
    ("infinite-duration", merged(robot={"durations": {"navigate": {"mean_s": float("inf")}}}),
     "finite number", "robot.durations.navigate.mean_s"),
    ("negative-rate", merged(llm={"faults": {"rpm": -5}}), "greater than 0", "llm.faults.rpm"),
    ("negative-latency", merged(llm={"latency": {"mean_s": -0.5}}), "greater than 0",
     "llm.latency.mean_s"),
    ("p95-not-above-mean", merged(llm={"latency": {"mean_s": 1.0, "p95_s": 0.9}}),
     "must be above mean_s", "llm.latency"),
    ("p95-beyond-lognormal", merged(llm={"latency": {"mean_s": 0.82, "p95_s": 5.0}}),
     "no lognormal has mean 0.82 and p95 5.0", "llm.latency"),
    ("concurrency-0", merged(llm={"concurrency": 0}), "greater than or equal to 1", "llm.concurrency"),
    ("budget-0", merged(budget={"tokens": 0}), "greater than 0", "budget.tokens"),
    ("budget-negative", merged(budget={"tokens": -100}), "greater than 0", "budget.tokens"),
    ("shock-fraction-above-1", merged(budget={"shocks": [{"fraction": 1.5}]}),
     "less than or equal to 1", "budget.shocks[0].fraction"),
    ("shock-fraction-below-0", merged(budget={"shocks": [{"fraction": -0.5}]}),
     "greater than or equal to 0", "budget.shocks[0].fraction"),
    ("horizon-0", merged(task={"kind": "delivery", "horizon": 0}),
     "greater than or equal to 1", "task.horizon"),
    ("horizon-too-large", merged(task={"kind": "delivery", "horizon": 10**9}),
     "less than or equal to 1000000", "task.horizon"),
    ("size-too-large", merged(task={"kind": "navigation", "legs": [5, 5_000_000_000]}),
     "less than or equal to 10000", "task.legs[1]"),
    ("empty-policy-list", merged(policies=[]), "at least 1 item", "policies"),
    ("unknown-policy-kind", merged(policies=[{"kind": "sometimes"}]),
     "unknown kind 'sometimes'", "policies[0]"),
    ("duplicate-policy-names", merged(policies=[{"kind": "never"}, {"kind": "never"}]),
     "duplicate policy names ['never']", None),
    ("unknown-reference-policy", merged(evaluation={**SMALL, "reference": "nope"}),
     "evaluation.reference 'nope' is not one of the policies", None),
    ("unknown-task-kind", merged(task={"kind": "cooking"}), "unknown kind 'cooking'", "task"),
    ("range-reversed", merged(task={"kind": "navigation", "legs": [9, 3]}),
     "low 9 is above high 3", "task.legs"),
    ("bad-condition-override", merged(conditions=[{"name": "slow", "set": {"llm.latency.inflaton": 2}}]),
     "did you mean 'inflation'", "conditions[slow].set: llm.latency.inflaton"),
    ("alias-bomb", "a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n"
     + "".join(f"{b}: &{b} [{', '.join(['*' + a] * 10)}]\n" for a, b in zip("abcdefg", "bcdefgh", strict=True))
     + "task: {kind: delivery}\npolicies: [{kind: never}]\n",
     "more than 100,000 values once YAML aliases are expanded", None),
    # Strict YAML (issue 14 item 9): PyYAML kept the last of two keys and read yes as 1.
    ("duplicate-key", "task: {kind: delivery}\npolicies: [{kind: never}]\ntask: {kind: navigation}\n",
     "not valid YAML at line 3: duplicate key 'task' (first at line 1)", None),
    ("duplicate-key-in-flow", "task: {kind: delivery, horizon: 5, horizon: 50}\npolicies: [{kind: never}]\n",
     "not valid YAML at line 1: duplicate key 'horizon' (first at line 1)", None),
    ("yes-as-an-integer", "task:\n  kind: delivery\n  horizon: yes\npolicies: [{kind: never}]\n",
     "Input should be a number, not the boolean true (line 3: YAML reads 'yes' as a boolean)",
     "task.horizon"),
    ("on-as-a-number-in-a-list", "task: {kind: delivery}\npolicies:\n  - kind: fixed\n    k: [3, on]\n",
     "Input should be a number, not the boolean true (line 4: YAML reads 'on' as a boolean)",
     "policies[0].k[1]"),
    ("true-as-a-probability", merged(task={"kind": "delivery", "p_nav": True}),
     "Input should be a number, not the boolean true", "task.p_nav"),
    ("nested-20000-deep", "task: {kind: delivery}\npolicies: [{kind: never}]\nx: "
     + "[" * 20_000 + "]" * 20_000 + "\n", "not valid YAML at line 3: nested more than 64 levels deep",
     None),
    # Magnitudes where the model stops making sense (issue 14 item 4): each ran, then crashed.
    ("nul-in-name", merged(name="a\x00b"),
     "'a\\x00b' names the output folder: no path separators or control characters", "name"),
    ("gamma-std-1e-300", merged(llm={"latency": {"dist": "gamma", "std_s": 1e-300}}),
     "std_s (1e-300) must be between 0.001 and 100 times mean_s (0.82)", "llm.latency"),
    ("heavy-tail-scale-1e308", merged(llm={"latency": {"heavy_tail": {"p": 0.1, "scale": 1e308}}}),
     "less than or equal to 1000", "llm.latency.heavy_tail.scale"),
    ("negative-train-seed", merged(policies=[{"kind": "ppo", "train_seed": -1}]),
     "greater than or equal to 0", "policies[0].train_seed"),
]


@pytest.mark.parametrize("content,words,field", [c[1:] for c in SCENARIO_CASES],
                         ids=[c[0] for c in SCENARIO_CASES])
def test_bad_scenario_file_on_the_command_line(tmp_path, monkeypatch, capsys, content, words, field):
    p = scenario_file(tmp_path, content)
    out = tmp_path / "run"
    line = one_line(*main_cli(monkeypatch, capsys, "run", p, "--out", out)[::2])
    assert line.startswith(f"error: {p.resolve()}: ") or line.startswith(f"error: {p}: "), line
    assert words in line, line
    if field:
        assert f": {field}: " in line, line
    nothing_written(out)


SET_CASES = [
    ("task.p_naw=0.1", "--set: task.p_naw: no key 'p_naw' at task.p_naw (did you mean 'p_nav'?)"),
    ("nokey.x=1", "--set: nokey.x: no key 'nokey'"),
    ("policies[9].k=3", "there is no item [9] at policies[9]"),
    ("task.horizon=abc", "after --set: task.horizon: Input should be a valid integer"),
    ("llm.latency.inflation=fast", "after --set: llm.latency.inflation: Input should be a valid number"),
    ("budget.tokens=-5", "after --set: budget.tokens: Input should be greater than 0"),
    ("task.p_nav=.nan", "after --set: task.p_nav: Input should be a finite number"),
    ("task.horizon", "expected KEY=VALUE"),
    ("task..x=1", "bad override path 'task..x'"),
    ("task.horizon=yes", "after --set: task.horizon: Input should be a number, not the boolean true"),
    # Magnitudes where the model stops making sense (issue 14 item 4): each ran, then crashed.
    ("llm.latency.mean_s=1e308", "after --set: llm.latency.mean_s: Input should be less than or equal to 86400"),
    ("robot.durations.navigate.mean_s=1e308",
     "after --set: robot.durations.navigate.mean_s: Input should be less than or equal to 86400"),
    ("evaluation.base_seed=9223372036854775808",
     "after --set: evaluation.base_seed: Input should be less than or equal to 4611686018427387904"),
    ("llm.latency.inflation=1e308", "after --set: llm.latency.inflation: Input should be less than or equal to 1000"),
    ("robot.inflation=1e308", "after --set: robot.inflation: Input should be less than or equal to 1000"),
    ("llm.latency.token_linear={tpot_s: 1.0e+308}",
     "after --set: llm.latency.token_linear.tpot_s: Input should be less than or equal to 86400"),
    ("llm.faults={backoff_base_s: 1.0e+308}",
     "after --set: llm.faults.backoff_base_s: Input should be less than or equal to 86400"),
    ("llm.tokens.completion_cv=1e308", "after --set: llm.tokens.completion_cv: Input should be less than or equal to 100"),
    ("llm.tokens.completion_cv=1e-300",
     "after --set: llm.tokens.completion_cv: Input should be greater than or equal to 0.001"),
    ("llm.latency={dist: gamma, cv_scale: 1.0e-300}",
     "llm.latency: these values cannot be computed (ZeroDivisionError: float division by zero)"),
]


@pytest.mark.parametrize("override,words", SET_CASES, ids=[c[0] for c in SET_CASES])
def test_bad_set_on_the_command_line(tmp_path, monkeypatch, capsys, override, words):
    out = tmp_path / "run"
    line = one_line(*main_cli(monkeypatch, capsys, "run", SHOCK, "--set", override, "--out", out)[::2])
    assert line.startswith(f"error: {SHOCK}: "), line
    assert words in line, line
    nothing_written(out)


def test_unreadable_scenario_files(tmp_path, monkeypatch, capsys):
    line = one_line(*main_cli(monkeypatch, capsys, "run", tmp_path / "nope.yaml")[::2])
    assert f"{tmp_path / 'nope.yaml'}: no such scenario file" in line
    line = one_line(*main_cli(monkeypatch, capsys, "validate", tmp_path)[::2])
    assert "is a directory" in line
    binary = tmp_path / "b.yaml"
    binary.write_bytes(b"\xff\xfe\x00task")
    line = one_line(*main_cli(monkeypatch, capsys, "validate", binary)[::2])
    assert str(binary) in line and "cannot read" in line


@pytest.mark.slow
def test_values_at_the_bounds_run_to_the_end(tmp_path, monkeypatch, capsys):
    """Every bound is a value the model still computes: all of them at once run, and the run
    directory (table, episodes, figures, report) is written."""
    extremes = merged(
        name="x" * 200,
        llm={"latency": {"dist": "gamma", "mean_s": 864.0, "std_s": 86_400.0, "inflation": 1000.0,
                         "cv_scale": 100.0, "heavy_tail": {"p": 0.5, "scale": 1000.0},
                         "token_linear": {"tpot_s": 86_400.0}},
             "tokens": {"completion_cv": 100.0},
             "faults": {"timeout_s": 86_400.0, "p_transient": 0.5, "backoff_base_s": 86_400.0,
                        "max_backoff_s": 86_400.0}},
        robot={"durations": {"navigate": {"mean_s": 86_400.0, "cv": 100.0}}, "inflation": 1000.0,
               "cv_scale": 100.0},
        evaluation={**SMALL, "base_seed": 2**62},
        policies=[{"kind": "never"}, {"kind": "always"}],
    )
    lows = merged(llm={"latency": {"dist": "gamma", "std_s": 0.00082}, "tokens": {"completion_cv": 0.001}},
                  policies=[{"kind": "never"}, {"kind": "always"}])
    for i, data in enumerate((extremes, lows)):
        out = tmp_path / f"run{i}"
        code, _, err = main_cli(monkeypatch, capsys, "run", scenario_file(tmp_path, data), "--out", out)
        assert code == 0, err
        assert {"summary.csv", "report.md", "timeline.png"} <= {q.name for q in out.iterdir()}
        summary = pd.read_csv(out / "summary.csv")
        assert summary["time_s"].map(math.isfinite).all(), summary["time_s"]


BAD_NAMES = ["../../escaped", "a/b", "..", "a\x00b", "ABSOLUTE"]


@pytest.mark.parametrize("name", BAD_NAMES, ids=["dotdot-slash", "slash", "dotdot", "nul", "absolute"])
def test_a_name_that_is_no_file_name_never_decides_where_output_goes(tmp_path, monkeypatch, capsys,
                                                                      name):
    """run, train and sweep name their default folder after the scenario or the sweep: a name
    with a path separator, NUL, ``..`` (issue 14 item 8) is refused before anything is written."""
    if name == "ABSOLUTE":
        name = str(tmp_path / "abs" / "place")
    work = tmp_path / "work" / "deeper"
    bad = scenario_file(work, merged(name=name))
    good = scenario_file(work, merged(), "good.yaml")
    sweep_named = scenario_file(work, {"name": name, "base": "good.yaml",
                                       "grid": {"llm.latency.inflation": [1.0]}}, "sweep_named.yaml")
    sweep_base = scenario_file(work, {"base": "s.yaml", "grid": {"llm.latency.inflation": [1.0]}},
                               "sweep_base.yaml")
    monkeypatch.chdir(work)
    for args in (["run", bad], ["train", bad, "--policy", "ppo"], ["validate", bad],
                 ["sweep", sweep_named], ["sweep", sweep_base]):
        line = one_line(*main_cli(monkeypatch, capsys, *args)[::2])
        assert ": name: " in line and "names the output folder" in line, (args, line)
    assert sorted(q.name for q in work.iterdir()) == sorted(
        q.name for q in (bad, good, sweep_named, sweep_base))
    assert sorted(q.name for q in tmp_path.iterdir()) == ["work"]
    assert sorted(q.name for q in (tmp_path / "work").iterdir()) == ["deeper"]


def test_debug_shows_the_traceback(tmp_path, monkeypatch, capsys):
    p = scenario_file(tmp_path, "- 1\n")
    monkeypatch.setattr(sys, "argv", ["rarrl-des", "--debug", "validate", str(p)])
    with pytest.raises(UserError, match="must be a YAML mapping"):
        cli.main()


@pytest.mark.slow
def test_a_few_cases_as_a_real_process(tmp_path):
    """The same answers from a real ``rarrl-des`` process: exit code 2, one line, no traceback."""
    p = scenario_file(tmp_path, merged(task={"kind": "delivery", "p_nav": 1.5}))
    r = run_cli("run", p, "--out", tmp_path / "run")
    line = one_line(r.returncode, r.stderr)
    assert f"{p.resolve()}: task.p_nav: Input should be less than or equal to 1" in line
    r = run_cli("run", SHOCK, "--set", "llm.latency.inflaton=2", "--out", tmp_path / "run")
    assert "did you mean 'inflation'" in one_line(r.returncode, r.stderr)
    r = run_cli("--debug", "run", p)
    assert r.returncode == 1 and "Traceback" in r.stderr and "ScenarioError" in r.stderr
    nothing_written(tmp_path / "run")


# --- files a scenario names: latency traces ---------------------------------------------

TRACE_CASES = [
    ("no-numeric-column", "name,city\na,b\nc,d\n", "no numeric column"),
    ("negative", "latency_s\n0.5\n-0.2\n0.7\n", "line 3: negative latency '-0.2'"),
    ("nan", "latency_s\n0.5\nnan\n0.7\n", "line 3: missing or NaN value 'nan'"),
    ("infinite", "latency_s\n0.5\n0.6\ninf\n", "line 4: infinite value 'inf'"),
    ("non-numeric", "latency_s\n0.5\nslow\n", "line 3: non-numeric value 'slow'"),
    ("too-few", "latency_s\n0.5\n", "only 1 latency sample(s); need at least 2"),
    ("empty", "# nothing\n", "file is empty"),
    ("binary", b"\x00\x01\x02", "not a text file"),
]


def trace_scenario(folder: Path, trace: str = "trace.csv") -> Path:
    return scenario_file(folder, merged(llm={"latency": {"dist": "empirical", "path": trace}}))


@pytest.mark.parametrize("content,words", [c[1:] for c in TRACE_CASES], ids=[c[0] for c in TRACE_CASES])
def test_bad_latency_trace_names_the_trace_and_the_scenario(tmp_path, monkeypatch, capsys, content, words):
    sub = tmp_path / "study"
    p = trace_scenario(sub)
    trace = sub / "trace.csv"
    trace.write_bytes(content if isinstance(content, bytes) else content.encode())
    monkeypatch.chdir(tmp_path)  # the trace resolves against the scenario's folder, not the cwd
    out = tmp_path / "run"
    for command in (["validate", p], ["run", p, "--out", out]):
        line = one_line(*main_cli(monkeypatch, capsys, *command)[::2])
        assert line.startswith(f"error: {p.resolve()}: llm.latency.path: {trace}: "), line
        assert words in line, line
    nothing_written(out)


def test_missing_trace_and_trace_paths_relative_to_the_scenario(tmp_path, monkeypatch, capsys):
    sub = tmp_path / "study"
    p = trace_scenario(sub, "data/trace.csv")
    monkeypatch.chdir(tmp_path)
    line = one_line(*main_cli(monkeypatch, capsys, "run", p, "--out", tmp_path / "run")[::2])
    assert f"{p.resolve()}: llm.latency.path: {sub / 'data' / 'trace.csv'}: latency file not found" in line
    (sub / "data").mkdir()
    (sub / "data" / "trace.csv").write_text("latency_s\n0.5\n0.9\n1.2\n")
    (tmp_path / "data").mkdir()  # a trace beside the cwd must not be picked up instead
    (tmp_path / "data" / "trace.csv").write_text("latency_s\n-1\n")
    code, out, err = main_cli(monkeypatch, capsys, "validate", p)
    assert code == 0 and ": ok (delivery" in out, err


# --- checkpoints named by a scenario ----------------------------------------------------


def save_fitting_checkpoint(scn, folder: Path):
    """A (random) checkpoint whose observation spec is ``scn``'s: what training would write."""
    return save_random_checkpoint(scn, folder)


def ppo_scenario(folder: Path, **sections) -> Path:
    return scenario_file(folder, merged(policies=[{"kind": "never"},
                                                  {"kind": "ppo", "checkpoint": "ck/policy.pt"}],
                                        **sections))


@pytest.fixture
def ckpt_study(tmp_path):
    """A scenario with a ``ppo`` entry and a fitting checkpoint at ``ck/policy.pt``."""
    from rarrl_des.scenario import load_scenario

    p = ppo_scenario(tmp_path / "study")
    pt, js = save_fitting_checkpoint(load_scenario(p), tmp_path / "study" / "ck")
    return p, pt, js


@pytest.mark.slow
def test_a_fitting_checkpoint_runs(ckpt_study, tmp_path, monkeypatch, capsys):
    p, _pt, _js = ckpt_study
    out = tmp_path / "run"
    code, _out, err = main_cli(monkeypatch, capsys, "run", p, "--out", out)
    assert code == 0, err
    assert set(pd.read_csv(out / "summary.csv")["policy"]) == {"never", "ppo"}


def _truncate(pt: Path, js: Path) -> None:
    pt.write_bytes(pt.read_bytes()[:100])


def _garbage_unhashed(pt: Path, js: Path) -> None:
    pt.write_bytes(b"\x00garbage" * 50)
    meta = json.loads(js.read_text())
    meta["weights_sha256"] = None
    js.write_text(json.dumps(meta))


def _sidecar(edit):
    def apply(pt: Path, js: Path) -> None:
        meta = json.loads(js.read_text())
        edit(meta)
        js.write_text(json.dumps(meta))
    return apply


CHECKPOINT_CASES = [
    ("weights-missing", lambda pt, js: pt.unlink(), "policy.pt: file not found"),
    ("sidecar-missing", lambda pt, js: js.unlink(), "policy.json: file not found"),
    ("truncated", _truncate, "weights do not match the SHA-256 in policy.json (truncated or replaced)"),
    ("corrupt", _garbage_unhashed, "not a readable weights-only state_dict"),
    ("sidecar-not-json", lambda pt, js: js.write_text("{not json"), "not valid JSON"),
    ("sidecar-unknown-field", _sidecar(lambda m: m.update(surprise=1)), "surprise: Extra inputs"),
    ("action-spec", _sidecar(lambda m: m.update(action_n=3, action_names=["ACT", "A", "B"])),
     "trained for actions ['ACT', 'A', 'B']"),
    ("observation-spec", _sidecar(lambda m: m.update(obs_dim=m["obs_dim"] + 2, obs_features=[])),
     "features, this scenario gives"),
]


@pytest.mark.parametrize("damage,words", [c[1:] for c in CHECKPOINT_CASES],
                         ids=[c[0] for c in CHECKPOINT_CASES])
def test_bad_checkpoint_on_the_command_line(ckpt_study, tmp_path, monkeypatch, capsys, damage, words):
    p, pt, js = ckpt_study
    damage(pt, js)
    out = tmp_path / "run"
    line = one_line(*main_cli(monkeypatch, capsys, "run", p, "--out", out)[::2])
    assert line.startswith(f"error: {p.resolve()}: policies[1].checkpoint (ppo): "), line
    assert words in line, line
    nothing_written(out)


def test_checkpoint_for_another_observation_layout(ckpt_study, tmp_path, monkeypatch, capsys):
    """Trained with a 5-step history, used in a scenario that observes 3 steps."""
    _p, pt, _js = ckpt_study
    other = ppo_scenario(tmp_path / "study", observation={"history_k": 3}, name="other")
    line = one_line(*main_cli(monkeypatch, capsys, "run", other, "--out", tmp_path / "run")[::2])
    assert f"{other.resolve()}: policies[1].checkpoint (ppo): checkpoint {pt}: " in line
    assert re.search(r"trained on observations of \d+ features, this scenario gives \d+", line), line
    nothing_written(tmp_path / "run")


def test_missing_checkpoint_file(tmp_path, monkeypatch, capsys):
    p = ppo_scenario(tmp_path / "study")
    line = one_line(*main_cli(monkeypatch, capsys, "run", p, "--out", tmp_path / "run")[::2])
    assert f"{p.resolve()}: policies[1].checkpoint (ppo): " in line
    assert f"{tmp_path / 'study' / 'ck' / 'policy.pt'}: file not found" in line


class _RunsCode:
    """Unpickling this runs ``exec(code)``."""

    def __init__(self, code: str) -> None:
        self.code = code

    def __reduce__(self):
        return (exec, (self.code,))


@pytest.mark.slow
def test_a_checkpoint_pickle_that_carries_code_is_refused_and_never_run(ckpt_study, tmp_path):
    import torch

    p, pt, js = ckpt_study
    marker = tmp_path / "payload_ran"
    evil = torch.load(pt, weights_only=True)
    evil["__payload__"] = _RunsCode(f"open({str(marker)!r}, 'w').write('pwned')")
    torch.save(evil, pt)
    meta = json.loads(js.read_text())
    meta["weights_sha256"] = hashlib.sha256(pt.read_bytes()).hexdigest()  # the sidecar vouches
    js.write_text(json.dumps(meta))
    r = run_cli("run", p, "--out", tmp_path / "run")
    line = one_line(r.returncode, r.stderr)
    assert "refused to unpickle objects other than tensors" in line and "nothing in it was run" in line
    assert "it references exec" in line
    assert not marker.exists()
    nothing_written(tmp_path / "run")
    # It is a working exploit: an unrestricted unpickler runs it.
    torch.load(pt, weights_only=False)
    assert marker.read_text() == "pwned"


# --- output directories ----------------------------------------------------------------


def test_run_directory_under_a_regular_file(tmp_path, monkeypatch, capsys):
    """Root ignores permissions: a path under a regular file is unwritable for everyone."""
    afile = tmp_path / "afile"
    afile.write_text("not a folder")
    out = afile / "run"
    started = time.monotonic()
    line = one_line(*main_cli(monkeypatch, capsys, "run", SHOCK, "--set", BASELINES, "--out", out)[::2])
    assert f"{out}: cannot write the run directory ({afile} is a file, not a folder)" in line
    assert time.monotonic() - started < 10  # refused before running anything
    assert afile.read_text() == "not a folder"
    line = one_line(*main_cli(monkeypatch, capsys, "train", SHOCK, "--steps", "10", "--out", out)[::2])
    assert f"{out}: cannot write the output folder ({afile} is a file, not a folder)" in line


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0,
                    reason="root ignores directory permissions (covered by the regular-file case)")
def test_run_directory_in_a_read_only_folder(tmp_path, monkeypatch, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        line = one_line(*main_cli(monkeypatch, capsys, "run", SHOCK, "--set", TWO,
                                  "--out", ro / "run")[::2])
        assert "cannot write the run directory" in line and "Permission denied" in line
    finally:
        ro.chmod(0o700)


@pytest.mark.slow
def test_existing_run_directory_is_refused_unless_overwrite(tmp_path, monkeypatch, capsys):
    p = scenario_file(tmp_path, merged())
    out = tmp_path / "run"
    code, _o, err = main_cli(monkeypatch, capsys, "run", p, "--out", out)
    assert code == 0, err
    (out / "keep.txt").write_text("old results")
    line = one_line(*main_cli(monkeypatch, capsys, "run", p, "--out", out)[::2])
    assert f"{out}: run directory already exists (pass --overwrite to replace it)" in line
    assert (out / "keep.txt").read_text() == "old results"
    code, _o, err = main_cli(monkeypatch, capsys, "run", p, "--out", out, "--overwrite")
    assert code == 0, err  # a run directory this tool wrote is replaced
    assert not (out / "keep.txt").exists() and (out / "summary.csv").is_file()
    assert not list(tmp_path.glob(".run.*"))
    # A training never replaces a run (issue 30 item 1), and the refusal does not suggest
    # --overwrite, which would not be honoured.
    line = one_line(*main_cli(monkeypatch, capsys, "train", p, "--steps", "10", "--out", out)[::2])
    assert f"{out}: is a run directory of rarrl-des, not a training folder; not replaced" in line
    assert "pass --overwrite" not in line and (out / "summary.csv").is_file()


@pytest.mark.parametrize("command", ["run", "train"])
def test_overwrite_never_deletes_a_folder_this_tool_did_not_write(tmp_path, monkeypatch, capsys,
                                                                   command):
    """Issue 14 item 2: ``--overwrite`` on a user's folder (or on ``.``) is refused."""
    p = scenario_file(tmp_path, merged())
    mine = tmp_path / "thesis"
    mine.mkdir()
    (mine / "thesis.tex").write_text("x")
    extra = ["--steps", "10"] if command == "train" else []
    line = one_line(*main_cli(monkeypatch, capsys, command, p, "--out", mine, "--overwrite",
                              *extra)[::2])
    assert "was not written by rarrl-des" in line
    assert (mine / "thesis.tex").read_text() == "x"
    monkeypatch.chdir(tmp_path)
    line = one_line(*main_cli(monkeypatch, capsys, command, p, "--out", ".", "--overwrite",
                              *extra)[::2])
    assert "was not written by rarrl-des" in line
    assert Path(p).is_file() and (mine / "thesis.tex").is_file()
    afile = tmp_path / "a_file"
    afile.write_text("keep")
    line = one_line(*main_cli(monkeypatch, capsys, command, p, "--out", afile, "--overwrite",
                              *extra)[::2])
    assert "is not a folder written by rarrl-des" in line and afile.read_text() == "keep"
    assert not list(tmp_path.glob(".a_file.*"))


def test_a_run_directory_that_appears_during_the_run_is_not_replaced(tmp_path):
    from rarrl_des.report.rundir import commit_out_dir, prepare_out_dir

    out = tmp_path / "run"
    tmp = prepare_out_dir(out, overwrite=False)
    (tmp / "summary.csv").write_text("new")
    out.mkdir()
    (out / "other.txt").write_text("someone else's")
    with pytest.raises(UserError, match="appeared while the run was going on"):
        commit_out_dir(tmp, out, overwrite=False)
    assert (out / "other.txt").read_text() == "someone else's" and not tmp.exists()


def test_stale_temporary_folders_of_dead_runs_are_removed(tmp_path):
    from rarrl_des.api import run_scenario
    from rarrl_des.scenario import load_scenario

    dead = subprocess.Popen(["true"])
    dead.wait()
    out = tmp_path / "run"
    stale = tmp_path / f".run.tmp-{dead.pid}-abc"
    stale.mkdir()
    (stale / "summary.csv").write_text("half")
    mine = tmp_path / f".run.tmp-{os.getpid()}-live"  # a live process's folder is left alone
    mine.mkdir()
    run_scenario(load_scenario(scenario_file(tmp_path, merged())), out)
    assert not stale.exists() and mine.exists() and (out / "summary.csv").is_file()


def test_a_failure_while_writing_leaves_no_run_directory(tmp_path, monkeypatch):
    from rarrl_des.api import run_scenario
    from rarrl_des.report import figures
    from rarrl_des.scenario import load_scenario

    def broken(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(figures, "plot_timeline", broken)
    out = tmp_path / "run"
    with pytest.raises(OSError, match="No space left"):
        run_scenario(load_scenario(scenario_file(tmp_path, merged())), out)
    nothing_written(out)


# --- an exception inside one episode -------------------------------------------------------


def test_an_exception_in_an_episode_names_where_it_happened(tmp_path, monkeypatch, capsys):
    from rarrl_des.experiment import jobs as experiment  # where a job's episodes run

    calls = [0]

    class Boom(experiment.World):
        def run(self):
            calls[0] += 1
            if calls[0] == 2:
                raise ZeroDivisionError("boom")
            return super().run()

    monkeypatch.setattr(experiment, "World", Boom)
    p = scenario_file(tmp_path, merged())
    out = tmp_path / "run"
    line = one_line(*main_cli(monkeypatch, capsys, "run", p, "--out", out)[::2], expect=1,
                    after_progress=True)
    assert line == (f"error: {p.resolve()}: episode failed: policy 'never', condition 'default', "
                    "split 'test', seed 0, episode 1: ZeroDivisionError: boom "
                    "(an internal error: rerun with --debug for the traceback)"), line
    nothing_written(out)
    calls[0] = 0
    monkeypatch.setattr(sys, "argv", ["rarrl-des", "--debug", "run", str(p), "--out", str(out)])
    with pytest.raises(EpisodeError) as e:
        cli.main()
    assert isinstance(e.value.__cause__, ZeroDivisionError)
    # It crosses a process boundary intact (workers send it back pickled).
    import pickle

    assert str(pickle.loads(pickle.dumps(e.value))) == str(e.value)


def test_user_errors_inside_an_episode_pass_through(tmp_path, monkeypatch):
    from rarrl_des.errors import CheckpointError
    from rarrl_des.experiment import jobs, run_scenario
    from rarrl_des.scenario import load_scenario

    def refuse(*a, **k):
        raise CheckpointError("x.pt: file not found")

    monkeypatch.setattr(jobs, "make_decider", refuse)  # where a job's episodes build deciders
    with pytest.raises(CheckpointError, match="^x.pt: file not found$"):
        run_scenario(load_scenario(scenario_file(tmp_path, merged())))


# --- simulation guards ----------------------------------------------------------------------


def test_zero_durations_tiny_latency_and_a_huge_horizon_still_end(tmp_path):
    """A route of 10,000 junctions (more steps than the horizon allows), with no time
    passing: the horizon stops every episode, in bounded time."""
    from rarrl_des.experiment import run_scenario
    from rarrl_des.scenario import load_scenario
    from rarrl_des.sim.robot import ACTION_KINDS

    durations = {k: {"mean_s": 0.0, "cv": 0.0} for k in ACTION_KINDS}
    p = scenario_file(tmp_path, merged(
        task={"kind": "navigation", "horizon": 5000, "legs": [10_000, 10_000]},
        robot={"durations": durations}, llm={"latency": {"mean_s": 1e-9}},
        policies=[{"kind": "never"}, {"kind": "always"}]))
    t0 = time.monotonic()
    res = run_scenario(load_scenario(p))
    assert time.monotonic() - t0 < 60
    e = res.episodes
    assert (e["steps"] == 5000).all() and e["truncated"].all() and not e["success"].any()
    assert e["time_s"].map(math.isfinite).all() and (e["time_s"] < 1e-3).all()


# --- Ctrl-C, SIGTERM and kill -9 -------------------------------------------------------------


def _interrupt_run(tmp_path: Path, workers: int, sig: int = signal.SIGINT, delay: float = 1.5):
    out = tmp_path / "run"
    # Far more episodes than can finish before the signal (the run is interrupted anyway).
    proc = spawn_cli("run", DELIVERY, "--set", TWO, "--seeds", "1", "--episodes", "400000",
                     "--workers", workers, "--out", out)
    try:
        # Mid-run: the temporary folder exists and the workers (if any) are busy.
        wait_for(lambda: list(tmp_path.glob(".run.tmp-*")), 60, proc, "the run to start")
        time.sleep(delay)
        kids = children(proc.pid)
        t0 = time.monotonic()
        os.killpg(proc.pid, sig)  # as a terminal's Ctrl-C: the whole process group
        _out, err = proc.communicate(timeout=30)
        stopped = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode, err, stopped, kids, out


@pytest.mark.slow
@pytest.mark.parametrize("workers,delay", [(1, 1.5), (2, 1.5), (2, 0.1)],
                         ids=["serial", "pool", "pool-while-starting"])
def test_ctrl_c_during_run_stops_promptly_and_writes_nothing(tmp_path, workers, delay):
    """Ctrl-C (SIGINT to the whole process group, as a terminal sends it), also while the
    worker processes are still starting: exit 130, one message, no traceback from any
    process, no run directory, no worker left behind."""
    rc, err, stopped, kids, out = _interrupt_run(tmp_path, workers, delay=delay)
    assert rc == 130, err
    assert stopped < 5, stopped
    assert "Traceback" not in err
    assert "interrupted: nothing was written" in err and f"{out} was not created" in err
    nothing_written(out)
    if workers > 1 and delay > 1:
        assert kids, "the run should have had worker processes"
    time.sleep(0.5)
    assert not [k for k in kids if alive(k)], "worker processes left running"


@pytest.mark.slow
def test_kill_9_of_the_parent_ends_its_workers(tmp_path):
    """Pool workers hold their queue's write end and would wait for jobs forever once the
    parent is gone: they watch it and exit."""
    out = tmp_path / "run"
    proc = spawn_cli("run", DELIVERY, "--set", TWO, "--seeds", "1", "--episodes", "20000",
                     "--workers", "2", "--out", out)
    kids: set[int] = set()
    try:
        wait_for(lambda: list(tmp_path.glob(".run.tmp-*/.episode-parts/part-*")), 120, proc,
                 "the first episode part")
        kids = children(proc.pid)
        assert kids
        os.kill(proc.pid, signal.SIGKILL)  # the parent only
        proc.wait(timeout=30)
        wait_for(lambda: not [k for k in kids if alive(k)], 15, None, "the workers to exit")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        for k in kids:
            if alive(k):
                os.kill(k, signal.SIGKILL)
    assert not out.exists()


@pytest.mark.slow
def test_sigterm_during_run_cleans_up_too(tmp_path):
    rc, err, stopped, _kids, out = _interrupt_run(tmp_path, 1, signal.SIGTERM)
    assert rc == 143 and stopped < 5, (rc, err)
    assert "interrupted: nothing was written" in err
    nothing_written(out)


@pytest.mark.slow
def test_ctrl_c_while_the_pool_trains_stops_promptly_and_removes_the_step_files(tmp_path):
    """Two policies training on 2 workers, their progress read from step files (rl.step_files):
    the plain progress lines show steps before any training has finished; Ctrl-C to the group
    then exits 130 at once, without a traceback, and leaves no worker, no run directory and
    no step-file folder behind."""
    out, tmp = tmp_path / "run", tmp_path / "tmp"
    tmp.mkdir()
    proc = spawn_cli("run", DELIVERY, "--set",
                     "policies=[{kind: never}, {kind: ppo, train_steps: 1000000, train_seeds: 2}]",
                     "--set", "evaluation.reference=never", "--workers", "2", "--out", out,
                     env={"RARRL_DES_CACHE": str(tmp_path / "cache"), "TMPDIR": str(tmp)})
    buf: list[str] = []
    reader = threading.Thread(target=lambda: buf.extend(iter(proc.stderr.readline, "")),
                              daemon=True)
    reader.start()
    stopped, kids = ctrl_c_once(
        proc, lambda: re.search(r"training 2 policies: [1-9][\d,]*/2,000,000", "".join(buf)),
        180, "a progress line with steps of the trainings under way",
        before=lambda: list(tmp.glob("rarrl-des-progress-*")))
    reader.join(timeout=5)
    err = "".join(buf)
    assert proc.returncode == 130 and stopped < 5, (proc.returncode, stopped, err[-2000:])
    assert "Traceback" not in err and "interrupted: nothing was written" in err
    time.sleep(0.5)
    assert kids and not [k for k in kids if alive(k)], "worker processes left running"
    assert not out.exists() and not list(tmp.glob("rarrl-des-progress-*"))


@pytest.mark.slow
def test_ctrl_c_during_train_writes_no_checkpoint(tmp_path):
    out = tmp_path / "trained"
    proc = spawn_cli("train", DELIVERY, "--steps", "1000000", "--out", out,
                     env={"TTY_COMPATIBLE": "1", "TTY_INTERACTIVE": "1"})
    buf: list[str] = []
    reader = threading.Thread(target=lambda: buf.extend(iter(lambda: proc.stderr.read(1), "")),
                              daemon=True)
    reader.start()
    # The live progress bar shows the first PPO update: training is under way.
    stopped, _ = ctrl_c_once(proc, lambda: re.search(r"[1-9]\d*/999424", "".join(buf)),  # whole rollouts
                             120, "the first training update")
    reader.join(timeout=5)
    err = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", "".join(buf))
    assert proc.returncode == 130, err[-2000:]
    assert stopped < 5, stopped
    assert "Traceback" not in err
    assert re.search(r"interrupted after \d+ of 999424 training steps: no checkpoint was "
                     r"written \(.*trained was not created\)", err.replace("\n", "")), err[-2000:]
    assert not out.exists() and not list(tmp_path.glob(".trained.*"))


def _complete_or_absent(out: Path, rows: int) -> bool:
    """A run directory either does not exist or is complete and loads."""
    if not out.exists():
        return False
    assert len(pd.read_parquet(out / "episodes.parquet")) == rows
    assert len(pd.read_csv(out / "summary.csv")) == 2
    assert (out / "report.md").is_file() and (out / "scenario.resolved.yaml").is_file()
    return True


@pytest.mark.slow
def test_kill_9_mid_run_then_rerun_gives_identical_results(tmp_path):
    args = ["run", DELIVERY, "--set", TWO, "--set", "conditions=[]", "--seeds", "2",
            "--episodes", "600"]
    rows = 2 * 2 * 600  # policies x seeds x episodes (one condition)
    killed = tmp_path / "killed"
    proc = spawn_cli(*args, "--out", killed)
    try:
        wait_for(lambda: list(tmp_path.glob(".killed.tmp-*/.episode-parts/part-*.parquet")), 120,
                 proc, "the first episode part")
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == -signal.SIGKILL
    assert not _complete_or_absent(killed, rows)  # killed mid-way: no run directory at all
    assert list(tmp_path.glob(".killed.tmp-*"))  # only its temporary folder, left by kill -9
    # Re-run into the same place: the stale folder is cleared, the result is the same as an
    # uninterrupted run's, byte for byte.
    r = run_cli(*args, "--out", killed, timeout=300)
    assert r.returncode == 0, r.stderr
    assert _complete_or_absent(killed, rows)
    assert not list(tmp_path.glob(".killed.*"))
    r = run_cli(*args, "--out", tmp_path / "clean", timeout=300)
    assert r.returncode == 0, r.stderr
    assert (killed / "summary.csv").read_bytes() == (tmp_path / "clean" / "summary.csv").read_bytes()
    pd.testing.assert_frame_equal(pd.read_parquet(killed / "episodes.parquet"),
                                  pd.read_parquet(tmp_path / "clean" / "episodes.parquet"))


# --- long runs: streamed records, bounded memory ---------------------------------------------


@pytest.mark.slow  # runs the same episodes twice at two job sizes
def test_streamed_records_equal_in_memory_records(tmp_path, monkeypatch):
    """Records streamed to parquet parts (small jobs) give the same table and summary as a
    run held in memory; the summary is computed without the columns it never reads."""
    from rarrl_des import api, experiment
    from rarrl_des.experiment import plan
    from rarrl_des.scenario import load_scenario

    scn = load_scenario(SHOCK, [BASELINES, "evaluation.validation_episodes=4"])
    mem = experiment.run_scenario(scn, seeds=2, episodes=7)
    monkeypatch.setattr(plan, "MAX_JOB_EPISODES", 3)
    sizes, kept = [], []
    original = experiment.EpisodeSink.__call__

    def spy(self, i, rows):
        if self.parts_dir is not None and self.parts_dir.name != ".episode-parts":
            return original(self, i, rows)  # the request records' sink: not counted here
        sizes.append(len(rows))
        original(self, i, rows)
        kept.append(len(self.tables))

    monkeypatch.setattr(experiment.EpisodeSink, "__call__", spy)
    disk = api.run_scenario(scn, tmp_path / "run", seeds=2, episodes=7)
    assert max(sizes) <= 3 and len(sizes) == 2 * 4 * 2 * 3  # conditions x policies x seeds x chunks
    assert set(kept) == {0}  # nothing held in memory: every job went to a part on disk
    assert disk.n_episodes == len(mem.episodes) and disk.n_steps == int(mem.episodes["steps"].sum())
    assert not (disk.out_dir / ".episode-parts").exists()
    pd.testing.assert_frame_equal(disk.summary, mem.summary)
    pd.testing.assert_frame_equal(disk.episodes, mem.episodes)
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "run" / "episodes.parquet"), mem.episodes)
    from rarrl_des.metrics import summarize

    reduced = mem.episodes.drop(columns=list(experiment.NOT_SUMMARIZED))
    pd.testing.assert_frame_equal(summarize(reduced, scn.reference_policy),
                                  summarize(mem.episodes, scn.reference_policy))


def test_job_size_does_not_change_results(monkeypatch):
    from rarrl_des import experiment
    from rarrl_des.experiment import plan
    from rarrl_des.scenario import load_scenario

    scn = load_scenario(SHOCK, [BASELINES, "evaluation.validation_episodes=5"])
    one = experiment.run_scenario(scn, seeds=1, episodes=6)
    monkeypatch.setattr(plan, "MAX_JOB_EPISODES", 2)
    two = experiment.run_scenario(scn, seeds=1, episodes=6)
    assert one.tuned == two.tuned
    pd.testing.assert_frame_equal(one.episodes, two.episodes)
    pd.testing.assert_frame_equal(one.summary, two.summary)


# --- security ---------------------------------------------------------------------------------

FORBIDDEN = [
    (r"\byaml\.(load|load_all|full_load|unsafe_load|unsafe_load_all)\(", "yaml.*load( (use yaml.safe_load)"),
    (r"Loader\s*=\s*yaml\.(Unsafe|Full)?Loader\b", "an unsafe YAML Loader"),
    (r"(?<![\w.])eval\(", "eval("),
    (r"(?<![\w.])exec\(", "exec("),
    (r"\bpickle\.loads?\(", "pickle.load"),
    (r"\b(cPickle|dill|cloudpickle|marshal|shelve)\b", "another unpickler"),
    (r"\bread_pickle\(", "pandas.read_pickle"),
    (r"allow_pickle\s*=\s*True", "numpy allow_pickle=True"),
]


def test_the_package_never_evaluates_or_unpickles_untrusted_input():
    hits = []
    for path in sorted((ROOT / "rarrl_des").rglob("*.py")):
        for n, line in enumerate(path.read_text().splitlines(), 1):
            code = line.split("#", 1)[0]
            if code.lstrip().startswith(("\"", "'", "``")):
                continue
            for pattern, what in FORBIDDEN:
                if re.search(pattern, code):
                    hits.append(f"{path.relative_to(ROOT)}:{n}: {what}: {line.strip()}")
            for m in re.finditer(r"torch\.load\((.*)", code):
                if "weights_only=True" not in m.group(1):
                    hits.append(f"{path.relative_to(ROOT)}:{n}: torch.load without weights_only=True")
    assert not hits, "\n".join(hits)
    from rarrl_des.scenario.strict_yaml import StrictLoader

    assert issubclass(StrictLoader, yaml.SafeLoader)  # scenario files are read as safe YAML


@pytest.mark.slow
def test_the_resolved_scenario_of_a_run_works_from_any_folder(tmp_path, monkeypatch, capsys):
    """Issue 14 item 11: a relative trace path is written absolute in scenario.resolved.yaml,
    so the run can be re-run from its run directory (or anywhere else)."""
    study = tmp_path / "study"
    study.mkdir()
    (study / "lat.csv").write_text("latency_s\n" + "\n".join(f"{0.5 + i / 100:.2f}" for i in range(40)))
    p = scenario_file(study, merged(llm={"latency": {"dist": "empirical", "path": "lat.csv"}}))
    out = tmp_path / "run"
    code, _o, err = main_cli(monkeypatch, capsys, "run", p, "--out", out)
    assert code == 0, err
    resolved = out / "scenario.resolved.yaml"
    assert str((study / "lat.csv").resolve()) in resolved.read_text()
    monkeypatch.chdir(out)
    code, _o, err = main_cli(monkeypatch, capsys, "run", "scenario.resolved.yaml", "--out", "again")
    assert code == 0, err
    assert (out / "again" / "summary.csv").read_text() == (out / "summary.csv").read_text()


def test_a_fifo_as_the_scenario_file_is_refused_at_once(tmp_path, monkeypatch, capsys):
    """Issue 30: reading a FIFO blocked until something wrote to it."""
    fifo = tmp_path / "scenario.yaml"
    os.mkfifo(fifo)
    line = one_line(*main_cli(monkeypatch, capsys, "validate", fifo)[::2])
    assert line == f"error: {fifo}: not a regular file, not a scenario file"


def test_two_checkpoints_for_one_label_are_refused(tmp_path, monkeypatch, capsys):
    """Issue 30: `--checkpoint ppo=A --checkpoint ppo=B` played B, silently."""
    p = ppo_scenario(tmp_path / "study")
    a, b = tmp_path / "a.pt", tmp_path / "b.pt"
    a.write_bytes(b"x")
    b.write_bytes(b"y")
    line = one_line(*main_cli(monkeypatch, capsys, "run", p, "--checkpoint", f"ppo={a}",
                              "--checkpoint", f"ppo={b}", "--out", tmp_path / "run")[::2])
    assert line.startswith(f"error: --checkpoint ppo={b}: 'ppo' was given {a.resolve()} already")
    nothing_written(tmp_path / "run")
