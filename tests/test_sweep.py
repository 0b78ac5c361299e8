"""Parameter sweeps: expansion, validation, resumability, backends, failing cells, plots."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pandas as pd
import pytest
from conftest import ROOT, SCENARIOS, default_sigint

from rarrl_des import sweep as S
from rarrl_des.errors import UserError
from rarrl_des.sweep import run as sweep_run

BASE = """\
name: tiny
task: {kind: delivery, horizon: 20}
budget: {tokens: 4000}
fleet: {robots: 2}
policies: [{kind: never}, {kind: always}]
evaluation: {seeds: 2, episodes: 6}
"""
GRID = """\
base: base.yaml
grid:
  llm.latency.inflation: [1.0, 1.5, 2.0]
  llm.concurrency: [1, 2]
"""


def write(folder: Path, name: str, text: str) -> Path:
    p = folder / name
    p.write_text(textwrap.dedent(text))
    return p


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A base scenario and a 6-cell grid sweep, run once serially (the reference)."""
    d = tmp_path_factory.mktemp("sweep")
    write(d, "base.yaml", BASE)
    path = write(d, "grid.yaml", GRID)
    frame = S.run_sweep(S.load_sweep(path), d / "reference")
    return d, path, frame


def one_line(e: pytest.ExceptionInfo, *parts: str) -> str:
    msg = str(e.value)
    assert "\n" not in msg, msg
    for p in parts:
        assert p in msg, msg
    return msg


# --- expansion --------------------------------------------------------------------------


@pytest.mark.slow
def test_grid_is_the_cartesian_product_last_key_fastest(study):
    d, path, _ = study
    sw = S.load_sweep(path)
    cells = sw.cells()
    assert sw.kind == "grid" and sw.keys == ["llm.latency.inflation", "llm.concurrency"]
    assert [c.values for c in cells] == [
        {"llm.latency.inflation": i, "llm.concurrency": c} for i in (1.0, 1.5, 2.0) for c in (1, 2)]
    for c in cells:  # the values are in the cell's scenario, the rest is the base
        assert c.scenario.llm.latency.inflation == c.values["llm.latency.inflation"]
        assert c.scenario.llm.concurrency == c.values["llm.concurrency"]
        assert c.scenario.fleet.robots == 2 and c.scenario.budget.tokens == 4000
    assert len({c.cell_id for c in cells}) == 6


def test_list_and_zip_and_set(tmp_path):
    write(tmp_path, "base.yaml", BASE)
    sw = S.load_sweep(write(tmp_path, "l.yaml", """\
        base: base.yaml
        set: {budget.tokens: 3000, budget.shocks: [{fraction: 0.5, window_s: [1, 3]}]}
        list:
          - {fleet.robots: 1}
          - {"budget.shocks[0].fraction": 0.25, llm.latency.cv_scale: 2.0}
          - {}
        """))
    cells = sw.cells()
    assert sw.kind == "list" and len(cells) == 3
    assert sw.keys == ["fleet.robots", "budget.shocks[0].fraction", "llm.latency.cv_scale"]
    assert [c.scenario.fleet.robots for c in cells] == [1, 2, 2]
    assert [c.scenario.budget.shocks[0].fraction for c in cells] == [0.5, 0.25, 0.5]
    assert all(c.scenario.budget.tokens == 3000 for c in cells)
    # the table columns hold every swept key, from the base where a cell does not set it
    assert cells[0].columns == {"fleet.robots": 1, "budget.shocks[0].fraction": 0.5,
                                "llm.latency.cv_scale": 1.0}
    assert cells[2].values == {} and cells[2].label == "(base scenario)"

    sw = S.load_sweep(write(tmp_path, "z.yaml", """\
        base: base.yaml
        zip:
          llm.latency.inflation: [1.0, 2.0, 3.0]
          budget.tokens: [1000, 2000, [3000, 4000]]
        """))
    cells = sw.cells()
    assert [(c.scenario.llm.latency.inflation, c.scenario.budget.tokens) for c in cells] == [
        (1.0, 1000), (2.0, 2000), (3.0, (3000.0, 4000.0))]
    # --episodes / --seeds reach every cell, and change its id
    more = sw.cells(episodes=3, seeds=1)
    assert all(c.scenario.evaluation.episodes == 3 and c.scenario.evaluation.seeds == 1 for c in more)
    assert {c.cell_id for c in more}.isdisjoint(c.cell_id for c in cells)


@pytest.mark.slow
def test_cell_id_is_the_content_not_the_position(study, tmp_path):
    d, path, ref = study
    cells = S.load_sweep(path).cells()
    # the same point, reached through a reordered grid and a list, is the same cell
    write(d, "reordered.yaml", "base: base.yaml\ngrid:\n  llm.concurrency: [2, 1]\n"
                               "  llm.latency.inflation: [2.0, 1.5, 1.0]\n")
    again = S.load_sweep(d / "reordered.yaml").cells()
    assert {c.cell_id for c in again} == {c.cell_id for c in cells}
    # ... and gives the same rows, though it runs first and alone (seeds from the scenario)
    one = S.run_sweep(S.load_sweep(write(d, "one.yaml", "base: base.yaml\nlist:\n"
                      "  - {llm.concurrency: 2, llm.latency.inflation: 1.5}\n")), tmp_path / "one",
                      plots=False)
    assert one["cell_id"].iloc[0] == cells[3].cell_id
    cols = [c for c in one.columns if c not in ("cell", "llm.latency.inflation")]
    pd.testing.assert_frame_equal(one[cols].reset_index(drop=True),
                                  ref[ref["cell"] == 3][cols].reset_index(drop=True))


def test_the_example_sweep_validates():
    sw = S.load_sweep(SCENARIOS / "sweeps" / "latency_sweep.yaml")
    cells = sw.cells()
    assert len(cells) == 12 and sw.base.source == (SCENARIOS / "runtime_delivery.yaml").resolve()
    assert {p.kind for p in sw.base.policies} == {"never", "always", "fixed", "heuristic",
                                                 "stage_rule"}
    assert {(c.scenario.llm.latency.inflation, c.scenario.llm.concurrency) for c in cells} == {
        (i, c) for i in (1.0, 1.5, 2.0, 3.0) for c in (1, 2, 4)}


# --- bad sweep files --------------------------------------------------------------------


@pytest.mark.parametrize("body, parts", [
    ("base: base.yaml\ngird: {llm.concurrency: [1]}\n", ["gird: unknown key (did you mean 'grid'?)"]),
    ("base: nope.yaml\ngrid: {llm.concurrency: [1]}\n", ["base:", "nope.yaml: no such scenario file"]),
    ("base: base.yaml\nzip: {llm.concurrency: [1, 2], llm.latency.inflation: [1.0]}\n",
     ["zip: the lists must have the same length", "llm.concurrency: 2", "llm.latency.inflation: 1"]),
    ("base: base.yaml\ngrid: {llm.concurrency: [1, 0]}\n",
     ["cell 1 (llm.concurrency=0)", "llm.concurrency: Input should be greater than or equal to 1"]),
    ("base: base.yaml\ngrid: {llm.latency.inflaton: [1.0]}\n",
     ["grid: llm.latency.inflaton: no key 'inflaton'", "did you mean 'inflation'"]),
    ("base: base.yaml\nlist:\n  - {llm.concurrency: 1}\n  - {llm.latency.p95_s: 0.5}\n",
     ["cell 1 (llm.latency.p95_s=0.5)", "p95_s (0.5) must be above mean_s"]),
    ("base: base.yaml\nlist:\n  - {}\n  - {llm.latency: {dist: empirical, path: missing.csv}}\n",
     ["cell 1 (llm.latency=", "missing.csv"]),  # a file a cell needs: checked up front
    ("base: base.yaml\ngrid:\n  budget.shocks[0].fraction: [0.2]\n",
     ["budget.shocks[0].fraction", "no item [0]"]),
    ("base: base.yaml\nset: {llm.concurency: 2}\ngrid: {llm.concurrency: [1]}\n",
     ["set: llm.concurency: no key 'concurency'"]),
    ("base: base.yaml\ngrid: {llm.concurrency: 2}\n", ["grid.llm.concurrency: Input should be a valid list"]),
    ("base: base.yaml\n", ["give exactly one of 'grid', 'list' or 'zip'"]),
    ("base: base.yaml\ngrid: {llm.concurrency: [1]}\nlist: [{}]\n", ["(got grid, list)"]),
    ("- just a list\n", ["a sweep file must be a YAML mapping"]),
])
def test_bad_sweep_files_are_one_line_errors_naming_file_and_field(tmp_path, body, parts):
    write(tmp_path, "base.yaml", BASE)
    bad = write(tmp_path, "bad.yaml", body)
    with pytest.raises(S.SweepError) as e:
        S.load_sweep(bad)
    one_line(e, str(bad), *parts)


def test_missing_sweep_file(tmp_path):
    with pytest.raises(S.SweepError) as e:
        S.load_sweep(tmp_path / "none.yaml")
    one_line(e, "none.yaml: no such sweep file")


# --- the folder: outputs, resume, refusal -----------------------------------------------


@pytest.mark.slow
def test_outputs_and_rerun_skips_finished_cells(study, tmp_path):
    d, path, ref = study
    out = d / "reference"
    assert len(ref) == 6 * 2 and list(ref.columns[:4]) == [
        "cell", "cell_id", "llm.latency.inflation", "llm.concurrency"]
    assert {"policy", "condition", "tsr", "time_s", "tokens", "llm_wait_s"} <= set(ref.columns)
    assert ref["cell"].tolist() == [i for i in range(6) for _ in range(2)]
    # queueing: one slot makes Full Reasoning wait, two slots for two robots do not
    always = ref[ref["policy"] == "always"]
    assert (always[always["llm.concurrency"] == 1]["llm_wait_s"] > 0).all()
    assert (always[always["llm.concurrency"] == 2]["llm_wait_s"] == 0).all()
    pd.testing.assert_frame_equal(pd.read_parquet(out / "sweep.parquet"), ref)
    assert pd.read_csv(out / "sweep.csv").shape == ref.shape
    manifest = json.loads((out / "sweep.json").read_text())
    assert manifest["sweep_file"] == str(path) and len(manifest["cells"]) == 6
    assert (out / "sweep.source.yaml").read_text() == path.read_text()
    assert len(list((out / "cells").glob("*.parquet"))) == 6
    # two axes: one heat map per policy and metric
    pngs = sorted(p.name for p in (out / "plots").glob("*.png"))
    assert pngs == sorted(f"{m}__{p}.png" for m in ("tsr", "time_s", "tokens", "llm_wait_s")
                          for p in ("never", "always"))
    assert "plots/tsr__always.png" in (out / "sweep.md").read_text()

    # re-running into the same folder runs nothing
    def boom(*a, **k):
        raise AssertionError("a finished cell was run again")

    stamps = {p: p.stat().st_mtime_ns for p in (out / "cells").iterdir()}
    logs: list[str] = []
    mp = pytest.MonkeyPatch()
    mp.setattr(sweep_run, "run_scenario", boom)
    try:
        again = S.run_sweep(S.load_sweep(path), out, log=logs.append)
    finally:
        mp.undo()
    pd.testing.assert_frame_equal(again, ref)
    assert stamps == {p: p.stat().st_mtime_ns for p in (out / "cells").iterdir()}
    assert "6 of 6 cells already finished" in logs[0]


@pytest.mark.slow
def test_another_definition_is_refused_unless_overwrite(study, tmp_path):
    d, path, ref = study
    out = tmp_path / "out"
    small = write(d, "small.yaml", "base: base.yaml\ngrid: {llm.concurrency: [1, 2]}\n")
    S.run_sweep(S.load_sweep(small), out, episodes=2, plots=False)
    with pytest.raises(UserError) as e:  # other settings
        S.run_sweep(S.load_sweep(small), out, episodes=3)
    one_line(e, str(out), "--episodes 2", "--overwrite")
    with pytest.raises(UserError) as e:  # another sweep file
        S.run_sweep(S.load_sweep(path), out, episodes=2)
    one_line(e, str(out), "holds another sweep", "--overwrite")
    small.write_text("base: base.yaml\ngrid: {llm.concurrency: [1, 3]}\n")  # edited
    with pytest.raises(UserError) as e:
        S.run_sweep(S.load_sweep(small), out, episodes=2, plots=False)
    one_line(e, str(out), "different definition")
    df = S.run_sweep(S.load_sweep(small), out, episodes=2, overwrite=True, plots=False)
    assert sorted(df["llm.concurrency"].unique()) == [1, 3]
    assert len(list((out / "cells").glob("*.parquet"))) == 2  # the old cells are gone
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(UserError) as e:  # a folder that is not a sweep folder
        S.run_sweep(S.load_sweep(small), tmp_path / "other", episodes=2)
    one_line(e, "is not a sweep folder")


# --- interruption -----------------------------------------------------------------------

RUNNER = ("import sys; from rarrl_des.sweep import run_sweep; "
          "run_sweep(sys.argv[1], sys.argv[2], backend=sys.argv[3], plots=False)")


def _start(path: Path, out: Path, backend: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", RUNNER, str(path), str(out), backend],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"},
                            preexec_fn=default_sigint)


def _wait_for_cells(proc: subprocess.Popen, out: Path, n: int = 1, timeout: float = 90) -> list[Path]:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        found = sorted((out / "cells").glob("*.parquet")) if (out / "cells").is_dir() else []
        if len(found) >= n:
            return found
        if proc.poll() is not None:
            pytest.fail(f"the sweep ended early: {proc.stderr.read().decode()[-2000:]}")
        time.sleep(0.02)
    proc.kill()
    pytest.fail("no cell was stored in time")


def _interrupt_and_resume(study, tmp_path, backend: str, sig: int) -> None:
    d, path, ref = study
    out = tmp_path / "out"
    proc = _start(path, out, backend)
    _wait_for_cells(proc, out)
    proc.send_signal(sig)
    proc.wait(timeout=30)  # Ctrl-C stops promptly, without waiting for the running cells
    assert proc.returncode != 0
    kept = sorted((out / "cells").glob("*.parquet"))
    assert 1 <= len(kept) < 6, "the sweep was not interrupted mid-way: make the cells slower"
    assert not (out / "sweep.csv").exists()
    if sig == signal.SIGINT:  # (a kill -9 mid-write may leave a temporary file: see below)
        assert not list((out / "cells").glob(".*")), "a temporary file was left behind"
    stamps = {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in kept}
    for p in kept:  # every stored cell is whole
        assert len(pd.read_parquet(p)) == 2
    logs: list[str] = []
    resumed = S.run_sweep(S.load_sweep(path), out, log=logs.append, plots=False)
    assert f"{len(kept)} of 6 cells already finished" in logs[0]
    assert stamps == {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in kept}  # not redone
    pd.testing.assert_frame_equal(resumed, ref)
    assert (out / "sweep.csv").read_bytes() == (d / "reference" / "sweep.csv").read_bytes()
    assert not list((out / "cells").glob(".*"))  # the resumed run cleared any leftovers


@pytest.mark.slow
def test_kill_9_loses_no_finished_cell_and_the_resumed_sweep_is_identical(study, tmp_path):
    _interrupt_and_resume(study, tmp_path, "serial", signal.SIGKILL)


@pytest.mark.slow
def test_ctrl_c_keeps_finished_cells_process_backend(study, tmp_path):
    _interrupt_and_resume(study, tmp_path, "process", signal.SIGINT)


# --- backends ---------------------------------------------------------------------------


@pytest.mark.slow  # spawns a process pool and runs the sweep twice
def test_process_backend_gives_identical_results(study, tmp_path):
    d, path, ref = study
    df = S.run_sweep(S.load_sweep(path), tmp_path / "p", backend="process", workers=2, plots=False)
    pd.testing.assert_frame_equal(df, ref)
    assert (tmp_path / "p" / "sweep.csv").read_bytes() == (d / "reference" / "sweep.csv").read_bytes()


@pytest.mark.slow
def test_ray_backend_gives_identical_results(study, tmp_path):
    pytest.importorskip("ray")
    d, path, ref = study
    df = S.run_sweep(S.load_sweep(path), tmp_path / "r", backend="ray", workers=2, plots=False)
    pd.testing.assert_frame_equal(df, ref)
    assert (tmp_path / "r" / "sweep.csv").read_bytes() == (d / "reference" / "sweep.csv").read_bytes()


HEAD = """\
import sys, ray
ray.init(num_cpus=2, include_dashboard=False)
print(ray.get_runtime_context().gcs_address, flush=True)
sys.stdin.readline()  # until the test is done
ray.shutdown()
"""


@pytest.mark.slow
def test_ray_address_joins_an_existing_cluster(study, tmp_path):
    pytest.importorskip("ray")
    d, path, ref = study
    head = subprocess.Popen([sys.executable, "-c", HEAD], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        address = head.stdout.readline().strip()
        assert address, "the ray head did not start"
        # ray >= 2.5x starts local clusters with token authentication: a client opts in
        env = {**os.environ, "RAY_AUTH_MODE": "token"}
        r = subprocess.run([sys.executable, "-c",
                            "import sys; from rarrl_des.sweep import run_sweep; run_sweep("
                            "sys.argv[1], sys.argv[2], backend='ray', address=sys.argv[3], plots=False)",
                            str(path), str(tmp_path / "a"), address],
                           cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
        assert r.returncode == 0, r.stderr[-3000:]
    finally:
        head.stdin.close()  # the head shuts its cluster down
        try:
            head.wait(timeout=60)
        except subprocess.TimeoutExpired:
            head.kill()
            head.wait()
    assert (tmp_path / "a" / "sweep.csv").read_bytes() == (d / "reference" / "sweep.csv").read_bytes()


@pytest.mark.slow
def test_bad_backend_options(study, tmp_path):
    _, path, _ = study
    sw = S.load_sweep(path)
    with pytest.raises(UserError, match="--backend 'dask': expected one of serial, process, ray"):
        S.run_sweep(sw, tmp_path / "x", backend="dask")
    with pytest.raises(UserError, match="--address joins a ray cluster"):
        S.run_sweep(sw, tmp_path / "x", backend="process", address="ray://h:10001")


@pytest.mark.slow
def test_ray_missing_is_a_user_error(study, tmp_path, monkeypatch):
    _, path, _ = study
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(UserError, match=r"pip install 'rarrl-des\[ray\]'"):
        S.run_sweep(S.load_sweep(path), tmp_path / "x", backend="ray")


def _cli(*args: str, block_ray: bool = False) -> subprocess.CompletedProcess:
    """``rarrl-des ARGS`` in a subprocess (``import ray`` failing with ``block_ray``)."""
    code = ("import sys; sys.argv = ['rarrl-des', *sys.argv[1:]]; "
            + ("sys.modules['ray'] = None; " if block_ray else "")
            + "from rarrl_des.cli import main; main()")
    env = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1"}
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          cwd=ROOT, env=env, timeout=300)


@pytest.mark.slow
def test_a_damaged_cell_is_run_again_with_a_note(study, tmp_path):
    """Issue 14 item 6: an unreadable cell file (empty, truncated) is recomputed, not an
    ArrowInvalid traceback on every resume."""
    import shutil

    d, path, ref = study
    out = tmp_path / "copy"
    shutil.copytree(d / "reference", out)
    cells = sorted((out / "cells").glob("*.parquet"))
    cells[0].write_bytes(b"")
    cells[1].write_bytes(cells[1].read_bytes()[:40])
    r = _cli("sweep", str(path), "--out", str(out), "--no-plots")
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    assert r.stderr.count("could not be read") == 2, r.stderr
    pd.testing.assert_frame_equal(pd.read_parquet(out / "sweep.parquet"), ref)


@pytest.mark.slow
def test_ray_backend_without_ray_is_one_line_and_writes_no_folder(study, tmp_path):
    """Issue 14 item 11: no empty sweep folder is left behind."""
    _, path, _ = study
    r = _cli("sweep", str(path), "--out", str(tmp_path / "x"), "--backend", "ray", block_ray=True)
    assert r.returncode == 2 and "pip install 'rarrl-des[ray]'" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "x").exists()


# --- failing cells ----------------------------------------------------------------------


@pytest.mark.slow
def test_a_failing_cell_loses_no_other_cell(study, tmp_path, monkeypatch):
    d, path, ref = study
    out = tmp_path / "out"
    real = sweep_run.run_scenario  # what a cell runs (patched: serial cells run in this process)

    def flaky(scn, **kw):
        if scn.llm.concurrency == 2 and scn.llm.latency.inflation == 1.5:
            raise RuntimeError("boom")
        return real(scn, **kw)

    monkeypatch.setattr(sweep_run, "run_scenario", flaky)
    logs: list[str] = []
    df = S.run_sweep(S.load_sweep(path), out, log=logs.append, plots=False)
    assert sorted(df["cell"].unique()) == [0, 1, 2, 4, 5]
    pd.testing.assert_frame_equal(df.reset_index(drop=True),
                                  ref[ref["cell"] != 3].reset_index(drop=True))
    fails = pd.read_csv(out / "failures.csv")
    assert fails["cell"].tolist() == [3] and fails["llm.concurrency"].tolist() == [2]
    assert fails["llm.latency.inflation"].tolist() == [1.5]
    assert fails["seeds"][0].startswith("test seeds 0..1 x 6 episodes")
    assert fails["error"][0] == "RuntimeError: boom" and "flaky" in fails["traceback"][0]
    assert any("cell 3 (llm.latency.inflation=1.5, llm.concurrency=2) failed" in m
               and "test seeds 0..1" in m for m in logs)
    assert df.attrs["failures"][0]["cell"] == 3
    # fixed: the re-run runs the failed cell only, and the result is the whole sweep
    monkeypatch.setattr(sweep_run, "run_scenario", real)
    logs.clear()
    df = S.run_sweep(S.load_sweep(path), out, log=logs.append, plots=False)
    assert "5 of 6 cells already finished" in logs[0]
    pd.testing.assert_frame_equal(df, ref)
    assert not (out / "failures.csv").exists()


def test_a_cell_failing_at_run_time_and_the_exit_code(tmp_path):
    write(tmp_path, "base.yaml", BASE)
    path = write(tmp_path, "l.yaml", """\
        base: base.yaml
        list:
          - {llm.concurrency: 1}
          - {fleet.robots: 1, policies: [{kind: never}, {kind: ppo, checkpoint: missing.pt}]}
          - {llm.concurrency: 2}
        """)
    out = tmp_path / "out"
    with pytest.raises(S.SweepCellsFailed) as e:
        S.sweep_command(path, out, episodes=2, plots=False)
    assert e.value.exit_code == 1
    one_line(e, "1 of 3 cells failed", "cell 1", "CheckpointError", "failures.csv")
    df = pd.read_parquet(out / "sweep.parquet")
    assert sorted(df["cell"].unique()) == [0, 2]
    # a key a cell does not set shows the base value; a list value is shown as JSON
    assert df["llm.concurrency"].tolist() == [1, 1, 2, 2] and df["fleet.robots"].tolist() == [2] * 4
    assert [p["kind"] for p in json.loads(df["policies"].iloc[0])] == ["never", "always"]
    fails = pd.read_csv(out / "failures.csv")
    assert fails["cell"].tolist() == [1] and "missing.pt" in fails["error"][0]
    assert fails["llm.concurrency"].tolist() == [1]


# --- plots for one and for more axes ----------------------------------------------------


@pytest.mark.slow
def test_one_axis_gives_line_plots_and_three_axes_a_note(tmp_path):
    write(tmp_path, "base.yaml", BASE.replace("[{kind: never}, {kind: always}]", "[{kind: always}]"))
    z = write(tmp_path, "z.yaml", """\
        base: base.yaml
        zip:
          llm.latency.inflation: [1.0, 2.0]
          llm.latency.cv_scale: [1.0, 0.5]
        """)
    S.run_sweep(S.load_sweep(z), tmp_path / "z", episodes=2, seeds=1)
    pngs = sorted(p.name for p in (tmp_path / "z" / "plots").glob("*.png"))
    assert pngs == sorted(f"{m}_vs_llm_latency_inflation.png"
                          for m in ("tsr", "time_s", "tokens", "llm_wait_s"))
    assert "move together with llm.latency.inflation" in (tmp_path / "z" / "sweep.md").read_text()
    three = write(tmp_path, "three.yaml", """\
        base: base.yaml
        list:
          - {llm.concurrency: 1, llm.latency.inflation: 1.0, budget.tokens: 3000}
          - {llm.concurrency: 2, llm.latency.inflation: 2.0, budget.tokens: 5000}
        """)
    S.run_sweep(S.load_sweep(three), tmp_path / "three", episodes=2, seeds=1)
    assert not list((tmp_path / "three" / "plots").glob("*.png"))
    assert "3 swept axes" in (tmp_path / "three" / "sweep.md").read_text()


def test_cli_sweep_command(tmp_path):
    """`rarrl-des sweep` (registered in cli.py) has its options; a missing file is exit 2."""
    from typer.testing import CliRunner

    from rarrl_des.cli import app

    r = CliRunner().invoke(app, ["sweep", "--help"], env={"COLUMNS": "200"})
    assert r.exit_code == 0
    for opt in ("--out", "--backend", "--workers", "--address", "--episodes", "--seeds", "--overwrite"):
        assert opt in r.output
    r = CliRunner().invoke(app, ["sweep", str(tmp_path / "none.yaml")])
    assert isinstance(r.exception, S.SweepError) and r.exception.exit_code == 2


def test_cell_workers_do_not_import_matplotlib():
    """A process-backend worker imports the sweep package to run its cells and never draws:
    the figures' imports (matplotlib, about a second of CPU) wait until a sweep draws."""
    code = "import sys, rarrl_des.sweep; print('matplotlib' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "False"


def test_a_sweep_file_with_a_duplicate_key_is_refused_naming_the_line(tmp_path):
    """Sweep files are read with the scenario's strict YAML loader (issue 14 item 9)."""
    from rarrl_des.errors import SweepError
    from rarrl_des.sweep import load_sweep

    f = tmp_path / "dup.yaml"
    f.write_text(f"base: {SCENARIOS / 'runtime_delivery.yaml'}\n"
                 "grid:\n  llm.latency.inflation: [1.0, 2.0]\n  llm.latency.inflation: [3.0]\n")
    with pytest.raises(SweepError, match=r"line 4"):
        load_sweep(f)
