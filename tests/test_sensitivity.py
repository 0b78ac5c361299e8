"""Global sensitivity analysis (``rarrl-des sensitivity``): known answers through the study's
code path, a parameter that cannot matter, backends, resuming, bad study files, the shipped
study at --quick size."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import ROOT, default_sigint

pytest.importorskip("SALib")

from rarrl_des import sensitivity as SA  # noqa: E402
from rarrl_des.errors import UserError  # noqa: E402
from rarrl_des.sensitivity.outputs import parse_params  # noqa: E402

BASE = """\
name: tiny
task: {kind: delivery, horizon: 20, deadline_s: 12}
budget: {tokens: 4000}
policies: [{kind: never}, {kind: always}]
evaluation: {seeds: 2, episodes: 6}
"""
#: One robot, no background load: the endpoint's slots cannot matter.
SIM_STUDY = """\
base: base.yaml
parameters:
  - {path: llm.concurrency, range: [1, 4], integer: true}
  - {path: llm.latency.inflation, range: [1.0, 3.0]}
  - {path: llm.latency.cv_scale, range: [0.5, 2.0]}
outputs:
  - {policy: always, metric: time_s}
  - {policy: always, metric: llm_time_s}
  - {policy: always, metric: tsr}
method: morris
morris: {trajectories: 4, levels: 4}
"""
TAU = 2 * np.pi
ISHIGAMI = f"""\
base: base.yaml
parameters:
  - {{path: llm.latency.inflation, range: [1.0, {1 + TAU!r}]}}
  - {{path: llm.latency.cv_scale, range: [1.0, {1 + TAU!r}]}}
  - {{path: task.deadline_s, range: [10.0, {10 + TAU!r}]}}
outputs:
  - {{policy: never, metric: return}}
method: sobol
sobol: {{n: 128}}
"""


def write(folder: Path, name: str, text: str) -> Path:
    p = folder / name
    p.write_text(textwrap.dedent(text))
    return p


@pytest.fixture(scope="module")
def sim_study(tmp_path_factory):
    """The tiny study, run once serially (the reference)."""
    d = tmp_path_factory.mktemp("sens")
    write(d, "base.yaml", BASE)
    path = write(d, "study.yaml", SIM_STUDY)
    res = SA.run_study(SA.load_study(path), d / "reference")
    return d, path, res


def one_line(e: pytest.ExceptionInfo, *parts: str) -> str:
    msg = str(e.value)
    assert "\n" not in msg, msg
    for p in parts:
        assert p in msg, msg
    return msg


def value(indices: pd.DataFrame, output: str, parameter: str, index: str) -> tuple[float, float]:
    r = indices[(indices["output"] == output) & (indices["parameter"] == parameter)
                & (indices["index"] == index)]
    assert len(r) == 1
    return float(r["value"].iloc[0]), float(r["conf"].iloc[0])


# --- known answers ----------------------------------------------------------------------


@pytest.mark.slow  # 640 cells through the sweep store
def test_ishigami_recovers_its_analytic_indices_through_the_study_path(tmp_path):
    write(tmp_path, "base.yaml", BASE)
    study = SA.load_study(write(tmp_path, "ishigami.yaml", ISHIGAMI))
    assert len(study.cells) == 128 * 5
    res = SA.run_study(study, tmp_path / "out", evaluate=SA.ishigami_cell)
    ind = res["indices"]
    names = study.parameters
    for i, name in enumerate(names):
        for idx, truth in (("S1", SA.ISHIGAMI_S1[i]), ("ST", SA.ISHIGAMI_ST[i])):
            v, conf = value(ind, "never.return", name, idx)
            assert abs(v - truth) <= conf, f"{name} {idx}: {v} +- {conf}, analytic {truth}"
            assert conf < 0.25  # an interval that says something (n = 128)
    # the ranking: x2 has the largest S1, x1 the largest ST, x3 none alone but some in total
    s1 = {n: value(ind, "never.return", n, "S1")[0] for n in names}
    st = {n: value(ind, "never.return", n, "ST")[0] for n in names}
    assert max(s1, key=s1.get) == "llm.latency.cv_scale"
    assert max(st, key=st.get) == "llm.latency.inflation"
    assert st["task.deadline_s"] > 0.15 and abs(s1["task.deadline_s"]) < 0.1
    assert (tmp_path / "out" / "sobol.png").stat().st_size > 0


@pytest.mark.slow
def test_a_parameter_that_cannot_matter_gets_zero_and_inflation_ranks_first(sim_study):
    d, path, res = sim_study
    ind, samples = res["indices"], res["samples"]
    assert len(samples) == 4 * 4 and set(samples["llm.concurrency"]) <= {1, 2, 3, 4}
    assert samples["llm.concurrency"].nunique() > 1
    for out in ("always.time_s", "always.llm_time_s", "always.tsr"):
        # common random numbers: one robot gets the same episodes whatever the slots
        assert value(ind, out, "llm.concurrency", "mu_star") == (0.0, 0.0)
        assert value(ind, out, "llm.concurrency", "sigma")[0] == 0.0
    for out in ("always.time_s", "always.llm_time_s"):
        mu = {p: value(ind, out, p, "mu_star") for p in SA.load_study(path).parameters}
        assert max(mu, key=lambda p: mu[p][0]) == "llm.latency.inflation"
        lo = mu["llm.latency.inflation"][0] - mu["llm.latency.inflation"][1]
        assert lo > mu["llm.latency.cv_scale"][0] + mu["llm.latency.cv_scale"][1]
    folder = d / "reference"
    for name in ("samples.parquet", "indices.csv", "morris.png", "sensitivity.md", "study.json"):
        assert (folder / name).stat().st_size > 0, name
    assert list(pd.read_csv(folder / "indices.csv").columns) == ["output", "parameter", "index",
                                                                 "value", "conf"]
    pd.testing.assert_frame_equal(pd.read_parquet(folder / "samples.parquet"), samples)
    assert "| `llm.latency.inflation` |" in (folder / "sensitivity.md").read_text()


# --- backends and resuming --------------------------------------------------------------


@pytest.mark.slow  # spawns a process pool
def test_process_backend_gives_identical_indices(sim_study, tmp_path):
    d, path, ref = sim_study
    res = SA.run_study(SA.load_study(path), tmp_path / "p", backend="process", workers=2)
    pd.testing.assert_frame_equal(res["samples"], ref["samples"])
    assert ((tmp_path / "p" / "indices.csv").read_bytes()
            == (d / "reference" / "indices.csv").read_bytes())


@pytest.mark.slow
def test_ray_backend_gives_identical_indices(sim_study, tmp_path):
    pytest.importorskip("ray")
    d, path, ref = sim_study
    SA.run_study(SA.load_study(path), tmp_path / "r", backend="ray", workers=2)
    assert ((tmp_path / "r" / "indices.csv").read_bytes()
            == (d / "reference" / "indices.csv").read_bytes())


RUNNER = ("import sys; from rarrl_des.sensitivity import load_study, run_study; "
          "run_study(load_study(sys.argv[1]), sys.argv[2])")


@pytest.mark.slow
def test_a_killed_study_resumes_without_redoing_finished_cells(sim_study, tmp_path):
    d, path, ref = sim_study
    slow = write(d, "slow.yaml", SIM_STUDY.replace("base: base.yaml", "base: base_slow.yaml"))
    write(d, "base_slow.yaml", BASE.replace("episodes: 6", "episodes: 40"))
    reference = SA.run_study(SA.load_study(slow), tmp_path / "ref")
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-c", RUNNER, str(slow), str(out)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"}, preexec_fn=default_sigint)
    cells = out / "sweep" / "cells"
    t0 = time.monotonic()
    while not (cells.is_dir() and list(cells.glob("*.parquet"))):
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        assert time.monotonic() - t0 < 120, "no cell was stored in time"
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    kept = sorted(cells.glob("*.parquet"))
    assert 1 <= len(kept) < 16, "the study was not interrupted mid-way: make the cells slower"
    assert not (out / "indices.csv").exists()
    stamps = {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in kept}
    logs: list[str] = []
    res = SA.run_study(SA.load_study(slow), out, log=logs.append)
    assert f"{len(kept)} of 16 cells already finished" in logs[0]
    assert stamps == {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in kept}  # not redone
    pd.testing.assert_frame_equal(res["samples"], reference["samples"])
    assert (out / "indices.csv").read_bytes() == (tmp_path / "ref" / "indices.csv").read_bytes()


@pytest.mark.slow
def test_a_folder_holding_another_study_is_refused(sim_study, tmp_path):
    d, path, _ = sim_study
    out = tmp_path / "o"
    other = write(d, "other.yaml", SIM_STUDY.replace("trajectories: 4", "trajectories: 2"))
    SA.run_study(SA.load_study(other), out)
    with pytest.raises(UserError) as e:
        SA.run_study(SA.load_study(path), out)
    one_line(e, str(out), "holds another study", "--overwrite")
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("mine")
    with pytest.raises(UserError) as e:
        SA.run_study(SA.load_study(path), tmp_path / "mine")
    one_line(e, "is not a study folder")
    assert (tmp_path / "mine" / "notes.txt").read_text() == "mine"


# --- bad study files --------------------------------------------------------------------

GOOD = {
    "base": "base.yaml",
    "parameters": [{"path": "llm.latency.inflation", "range": [1.0, 3.0]},
                   {"path": "llm.concurrency", "range": [1, 4], "integer": True}],
    "outputs": [{"policy": "always", "metric": "time_s"}],
}


def _with(**changes) -> dict:
    d = json.loads(json.dumps(GOOD))
    d.update(changes)
    return d


@pytest.mark.parametrize("body, parts", [
    (_with(parameters=[{"path": "llm.latency.inflaton", "range": [1, 3]},
                       {"path": "llm.concurrency", "range": [1, 4]}]),
     ["parameters[0].path", "llm.latency.inflaton"]),
    (_with(parameters=[{"path": "llm.latency.inflation", "range": [2, 2]},
                       {"path": "llm.concurrency", "range": [1, 4]}]),
     ["parameters[0]: range: empty"]),
    (_with(parameters=[{"path": "llm.latency.inflation", "range": [3, 1]},
                       {"path": "llm.concurrency", "range": [1, 4]}]), ["range: empty"]),
    (_with(parameters=[{"path": "llm.latency.inflation", "range": [1, 3]}]),
     ["parameters", "at least 2"]),
    (_with(morris={"trajectories": 1}), ["morris.trajectories", "greater than or equal to 2"]),
    (_with(method="sobol", sobol={"n": 4}), ["sobol.n", "greater than or equal to 8"]),
    (_with(method="sobol", sobol={"n": 100}), ["sobol", "not a power of 2"]),
    (_with(morris={"levels": 5}), ["morris", "odd"]),
    (_with(method="fast"), ["method", "morris", "sobol"]),
    (_with(outputs=[{"policy": "always", "metric": "tsrr"}]), ["outputs[0].metric"]),
    (_with(outputs=[{"policy": "ppo", "metric": "tsr"}]), ["outputs[0].policy", "'ppo'"]),
    (_with(outputs=[], decisions=[{"policy": "always", "stage": "pick"}]),
     ["decisions[0].stage", "not a tuned stage rule"]),
    (_with(outputs=[], decisions=[{"policy": "never"}]), ["decisions[0]", "fixed rule"]),
    (_with(outputs=[]), ["outputs", "at least one"]),
    (_with(paramters=[]), ["paramters", "unknown key", "did you mean 'parameters'"]),
    (_with(parameters=[{"path": "llm.latency.inflation", "range": [0.0, 3.0]},
                       {"path": "llm.concurrency", "range": [1, 4]}]),
     ["cell ", "llm.latency.inflation"]),
])
def test_bad_study_files_are_one_line_naming_file_and_field(tmp_path, monkeypatch, body, parts):
    write(tmp_path, "base.yaml", BASE)
    p = tmp_path / "study.yaml"
    p.write_text(json.dumps(body))
    import rarrl_des.sweep.run as sweep_run  # (patched: no cell may run)

    monkeypatch.setattr(sweep_run, "_run_cell", lambda *a: pytest.fail("a cell ran"))
    with pytest.raises(UserError) as e:
        SA.run_study(SA.load_study(p), tmp_path / "out")
    one_line(e, str(p), *parts)
    assert not (tmp_path / "out").exists()


def test_a_study_too_large_is_refused_before_sampling(tmp_path, monkeypatch):
    write(tmp_path, "base.yaml", BASE)
    body = _with(morris={"trajectories": 1000},
                 parameters=[{"path": f"task.{k}", "range": [0.1, 0.2]}
                             for k in ("p_nav", "p_fp", "p_fn", "p_manip", "p_break")]
                 + [{"path": "llm.latency.inflation", "range": [1, 2]},
                    {"path": "llm.latency.cv_scale", "range": [1, 2]},
                    {"path": "task.deadline_s", "range": [5, 9]},
                    {"path": "reward.lam_tokens", "range": [0, 1]},
                    {"path": "reward.lam", "range": [0, 1]},
                    {"path": "llm.concurrency", "range": [1, 3], "integer": True}])
    p = write(tmp_path, "big.yaml", json.dumps(body))
    monkeypatch.setattr(SA.study, "sample", lambda *a: pytest.fail("sampled"))
    with pytest.raises(UserError) as e:
        SA.load_study(p)
    one_line(e, str(p), "morris: 12,000 cells, more than the 10,000")


def test_cli_bad_study_file_exit_code_2_and_no_folder(tmp_path):
    write(tmp_path, "base.yaml", BASE)
    p = write(tmp_path, "s.yaml", json.dumps(_with(morris={"trajectories": 1})))
    r = subprocess.run([sys.executable, "-m", "rarrl_des.cli", "sensitivity", str(p), "--out",
                        str(tmp_path / "out")], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 2, r.stderr
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "morris.trajectories" in lines[0]
    assert not (tmp_path / "out").exists()


def test_parse_params_reads_a_stage_table():
    assert parse_params("search=THINK(planner+verifier,2), inspect=ACT, pick=THINK(verifier,1)"
                        ) == {"search": "THINK(planner+verifier,2)", "inspect": "ACT",
                              "pick": "THINK(verifier,1)"}
    assert parse_params("k=3") == {"k": "3"} and parse_params("") == {}


# --- the shipped study ------------------------------------------------------------------


@pytest.mark.slow
def test_the_shipped_study_runs_at_quick_size(tmp_path):
    study = ROOT / "scenarios" / "sensitivity" / "runtime_delivery.yaml"
    assert len(SA.load_study(study).parameters) == 8
    out = tmp_path / "q"
    r = subprocess.run([sys.executable, "-m", "rarrl_des.cli", "sensitivity", str(study),
                        "--quick", "--out", str(out)], capture_output=True, text=True,
                       cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "plan: study runtime_delivery: Morris, 2 trajectories" in r.stderr
    samples = pd.read_parquet(out / "samples.parquet")
    assert len(samples) == 2 * 9
    assert set(samples["stage_rule.pick"]) <= {0, 1}
    assert set(samples["stage_rule.pick.action"]) <= {"ACT", "THINK(planner,2)",
                                                      "THINK(verifier,2)"}
    assert set(samples["fixed.k"]) <= {1, 2, 3, 5}
    ind = pd.read_csv(out / "indices.csv")
    assert set(ind["output"]) == {"always.time_s", "always.tsr", "never.tsr", "stage_rule.tsr",
                                  "stage_rule.return", "stage_rule.pick", "fixed.k"}
    assert len(ind) == 7 * 8 * 3
    for name in ("morris.png", "decisions.png", "sensitivity.md"):
        assert (out / name).stat().st_size > 0


@pytest.mark.slow  # trains one small policy
def test_learned_policies_are_trained_once_and_deployed_unchanged(tmp_path, monkeypatch):
    monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path / "cache"))
    write(tmp_path, "base.yaml", BASE.replace(
        "policies: [{kind: never}, {kind: always}]",
        "policies: [{kind: never}, {kind: ppo, train_steps: 2048}]"))
    path = write(tmp_path, "study.yaml", """\
        base: base.yaml
        parameters:
          - {path: llm.latency.inflation, range: [1.0, 3.0]}
          - {path: llm.latency.cv_scale, range: [0.5, 2.0]}
        outputs:
          - {policy: ppo, metric: tsr}
        morris: {trajectories: 2}
        """)
    study = SA.load_study(path)
    plan = SA.study_plan(study)
    assert any("deployed unchanged in every cell" in line for line in plan), plan
    assert any("1 learned policies: 0 cached, 1 to train" in line for line in plan), plan
    res = SA.run_study(study, tmp_path / "out")
    trained = list((tmp_path / "cache" / "checkpoints").iterdir())
    assert len(trained) == 1  # once, for the base scenario, not once per cell
    cells = json.loads((tmp_path / "out" / "sweep" / "sweep.json").read_text())["cells"]
    assert len(cells) == 6 and res["samples"]["ppo.tsr"].notna().all()
    pinned = SA.run.deploy_learned(study)
    for c in pinned.cells():
        ppo = [p for p in c.scenario.policies if p.is_learned][0]
        assert ppo.checkpoint_files == [str(trained[0] / "policy.pt")]


@pytest.mark.slow  # two CLI processes
def test_validate_takes_a_study_file(tmp_path):
    write(tmp_path, "base.yaml", BASE)
    good = write(tmp_path, "s.yaml", SIM_STUDY)
    r = subprocess.run([sys.executable, "-m", "rarrl_des.cli", "validate", str(good)],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "ok (a sensitivity study of delivery: 3 parameters, 16 cells)" in r.stdout
    assert "plan: study s: Morris, 4 trajectories on 4 levels" in r.stderr
    bad = write(tmp_path, "b.yaml", SIM_STUDY.replace("range: [1.0, 3.0]", "range: [3.0, 3.0]"))
    r = subprocess.run([sys.executable, "-m", "rarrl_des.cli", "validate", str(bad)],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2 and "parameters[1]: range: empty" in r.stderr


def _fails_when_slow(scn):
    if scn.llm.latency.inflation > 2.0:
        raise RuntimeError("boom")
    return SA.ishigami_cell(scn)


@pytest.mark.slow  # a study load and 8 stored cells: over 2 s on a loaded machine
def test_a_failing_cell_keeps_the_others_and_writes_no_indices(tmp_path):
    write(tmp_path, "base.yaml", BASE)
    p = write(tmp_path, "s.yaml", ISHIGAMI.replace("method: sobol", "method: morris")
              .replace("sobol: {n: 128}", "morris: {trajectories: 2}"))
    study = SA.load_study(p)
    with pytest.raises(UserError) as e:
        SA.run_study(study, tmp_path / "out", evaluate=_fails_when_slow)
    assert e.value.exit_code == 1
    one_line(e, "cells failed", "RuntimeError: boom", "failures.csv")
    samples = pd.read_parquet(tmp_path / "out" / "samples.parquet")
    failed = samples["llm.latency.inflation"] > 2.0
    assert 0 < failed.sum() < len(samples)
    assert samples.loc[failed, "never.return"].isna().all()
    assert samples.loc[~failed, "never.return"].notna().all()
    assert not (tmp_path / "out" / "indices.csv").exists()
