"""Issue 30, items 1-4: one rule for every command that writes.

A command writes only into a new folder, or into a folder it wrote itself *of the same kind*
(a run, a report, a sweep, a trace, a calibration, a training); ``--overwrite`` never touches
anything else, and no single file outside such a folder is replaced without ``--overwrite``.
Every command's output option is walked against a folder and a file the user owns and a
folder of another kind.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import ROOT
from test_reliability import BASE, SMALL, main_cli

from rarrl_des import cli
from rarrl_des._io import MARKER, read_marker, write_marker

LLMPERF = ROOT / "scenarios" / "data" / "llmperf" / "lepton_13b.json"  # 130 rate-limited: a faults block

#: Which kind of folder each command writes (the kind its --out must be to be replaced).
KINDS = {"run": "run", "train": "train", "train-seeds": "trainings", "report": "report",
         "sweep": "sweep", "trace": "trace", "calibrate": "calibration",
         "reproduce": "reproduce"}


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A scenario, a run directory of it, a sweep file and a latency trace."""
    d = tmp_path_factory.mktemp("world")
    scn = d / "s.yaml"
    scn.write_text(yaml.safe_dump({**BASE, "evaluation": SMALL}, sort_keys=False))
    sweep = d / "sw.yaml"
    sweep.write_text("base: s.yaml\ngrid: {llm.concurrency: [1, 2]}\n")
    trace = d / "t.csv"
    x = np.random.default_rng(0).lognormal(np.log(0.8), 0.3, 200)
    trace.write_text("latency_s\n" + "\n".join(f"{v:.6f}" for v in x) + "\n")
    run = d / "run"
    mp = pytest.MonkeyPatch()
    mp.setattr(sys, "argv", ["rarrl-des", "run", str(scn), "--out", str(run)])
    try:  # (main_cli needs capsys, which a module-scoped fixture cannot take)
        cli.main()
    except SystemExit as e:
        assert not e.code, e.code
    finally:
        mp.undo()
    assert read_marker(run)["kind"] == "run"
    return {"scn": scn, "sweep": sweep, "trace": trace, "run": run}


def argv(command: str, w: dict, out: Path) -> list:
    """The command line writing ``out`` (its output option last but the flags)."""
    return {
        "run": ["run", w["scn"], "--out", out],
        "train": ["train", w["scn"], "--steps", "10", "--out", out],
        "train-seeds": ["train", w["scn"], "--steps", "10", "--train-seeds", "2", "--out", out],
        "report": ["report", w["run"], "--out", out],
        "sweep": ["sweep", w["sweep"], "--no-plots", "--out", out],
        "trace": ["trace", w["scn"], "--policy", "never", "--out", out],
        "calibrate": ["calibrate", w["trace"], "--out", out],
        "reproduce": ["reproduce", "--quick", "--study", "ablation", "--out", out],
    }[command]


HAS_OVERWRITE = ("run", "train", "train-seeds", "report", "sweep", "trace", "calibrate")


def refused(monkeypatch, capsys, *args) -> str:
    code, out, err = main_cli(monkeypatch, capsys, *args)
    assert code == 2, (code, out, err)
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("plan: ")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("command", list(KINDS))
def test_every_output_option_leaves_what_it_did_not_write(world, tmp_path, monkeypatch,
                                                          capsys, command):
    flags = [[], ["--overwrite"]] if command in HAS_OVERWRITE else [[]]
    # a folder the user owns (what a sweep writes, by name, included)
    mine = tmp_path / "mine"
    (mine / "cells").mkdir(parents=True)
    (mine / "cells" / "notes.txt").write_text("my cells")
    (mine / "plots").mkdir()
    (mine / "sweep.md").write_text("my notes")
    (mine / "trace.csv").write_text("my trace")
    (mine / "latency_block.yaml").write_text("my block")
    before = snapshot(mine)
    for extra in flags:
        line = refused(monkeypatch, capsys, *argv(command, world, mine), *extra)
        assert str(mine) in line and "pass --overwrite" not in line, line
        assert snapshot(mine) == before
    # a file the user owns
    afile = tmp_path / "thesis.tex"
    afile.write_text("mine")
    for extra in flags:
        line = refused(monkeypatch, capsys, *argv(command, world, afile), *extra)
        assert str(afile) in line and "pass --overwrite" not in line, line
        assert afile.read_text() == "mine"
    # a folder rarrl-des wrote, of another kind
    other = tmp_path / "other"
    other.mkdir()
    write_marker(other, "calibration" if command != "calibrate" else "run")
    (other / "keep.csv").write_text("kept")
    for extra in flags:
        line = refused(monkeypatch, capsys, *argv(command, world, other), *extra)
        assert "not replaced" in line or "written only into" in line, line
        assert "pass --overwrite" not in line, line
        assert (other / "keep.csv").read_text() == "kept"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine", "other", "thesis.tex"]


def test_report_and_train_never_replace_the_run(world, tmp_path, monkeypatch, capsys):
    """Item 1: ``report RUN --out RUN --overwrite`` deleted the run, then said it was
    unchanged; ``report A --out B --overwrite`` deleted run B; ``train --out RUN`` too."""
    run = tmp_path / "run"
    shutil.copytree(world["run"], run)
    before = snapshot(run)
    line = refused(monkeypatch, capsys, "report", run, "--out", run, "--overwrite")
    assert line.endswith(f"{run}: is a run directory of rarrl-des, not a report folder; not "
                         "replaced, even with --overwrite (choose another --out)")
    b = tmp_path / "b"
    shutil.copytree(world["run"], b)
    refused(monkeypatch, capsys, "report", run, "--out", b, "--overwrite")
    for extra in ([], ["--overwrite"]):
        line = refused(monkeypatch, capsys, "train", world["scn"], "--steps", "10", "--out", run,
                       *extra)
        assert "is a run directory of rarrl-des, not a training folder" in line
    assert snapshot(run) == before and snapshot(b) == before
    # a report is replaced by a report, and only with --overwrite (which is then suggested)
    rep = tmp_path / "rep"
    code, _o, err = main_cli(monkeypatch, capsys, "report", run, "--out", rep)
    assert code == 0, err
    line = refused(monkeypatch, capsys, "report", run, "--out", rep)
    assert line.endswith(f"{rep}: report folder already exists (pass --overwrite to replace it)")
    (rep / "stale.txt").write_text("x")
    code, _o, err = main_cli(monkeypatch, capsys, "report", run, "--out", rep, "--overwrite")
    assert code == 0, err
    assert not (rep / "stale.txt").exists() and read_marker(rep)["kind"] == "report"
    assert snapshot(run) == before


def test_a_sweep_folder_is_emptied_only_if_it_is_a_sweep_of_ours(world, tmp_path, monkeypatch,
                                                                 capsys):
    """Item 2: ``sweep --out USERDIR --overwrite`` wiped the user's cells/, plots/, sweep.md."""
    out = tmp_path / "sw"
    code, _o, err = main_cli(monkeypatch, capsys, *argv("sweep", world, out))
    assert code == 0, err
    assert read_marker(out)["kind"] == "sweep" and len(list((out / "cells").iterdir())) == 2
    (out / "plots").mkdir()
    (out / "plots" / "old.png").write_text("stale")  # --no-plots: the sweep writes no plots
    code, _o, err = main_cli(monkeypatch, capsys, *argv("sweep", world, out), "--overwrite")
    assert code == 0, err  # ours: started over
    assert not (out / "plots").exists() and len(list((out / "cells").iterdir())) == 2
    # a folder of a version before markers: its manifest makes it ours
    (out / MARKER).unlink()
    code, _o, err = main_cli(monkeypatch, capsys, *argv("sweep", world, out))
    assert code == 0, err
    (out / MARKER).unlink()
    (out / "sweep.json").write_text(json.dumps({"mine": True}))
    line = refused(monkeypatch, capsys, *argv("sweep", world, out), "--overwrite")
    assert "is not a sweep folder of rarrl-des (sweep.json is no manifest)" in line
    assert (out / "cells").is_dir()


def test_trace_outputs_are_new_or_their_own(world, tmp_path, monkeypatch, capsys):
    """Item 3: ``--chrome-trace RUN/run.json`` destroyed the run's provenance; an existing
    file was overwritten; ``--out RUN`` replaced the run's timeline.png."""
    run = world["run"]
    before = snapshot(run)
    trace_run = ["trace", run, "--policy", "never"]
    for extra in ([], ["--overwrite"]):
        line = refused(monkeypatch, capsys, *trace_run, "--chrome-trace", run / "run.json", *extra)
        assert line.endswith(f"{run / 'run.json'}: exists and is not a Chrome trace written by "
                             "rarrl-des; not replaced, even with --overwrite (choose another path)")
        line = refused(monkeypatch, capsys, *trace_run, "--out", run, *extra)
        assert "is a run directory of rarrl-des, not a trace folder" in line
    assert snapshot(run) == before
    mine = tmp_path / "mine.json"
    mine.write_text('{"traceEvents": []}')
    for extra in ([], ["--overwrite"]):
        line = refused(monkeypatch, capsys, *trace_run, "--chrome-trace", mine, *extra)
        assert "is not a Chrome trace written by rarrl-des" in line
    assert mine.read_text() == '{"traceEvents": []}'
    # our own files: refused without --overwrite, replaced with it
    ours, folder = tmp_path / "ep.json", tmp_path / "tr"
    code, _o, err = main_cli(monkeypatch, capsys, *trace_run, "--chrome-trace", ours,
                             "--out", folder)
    assert code == 0, err
    assert json.loads(ours.read_text())["otherData"] == {"generator": "rarrl-des"}
    assert sorted(snapshot(folder)) == [MARKER, "timeline.png", "trace.csv"]
    line = refused(monkeypatch, capsys, *trace_run, "--chrome-trace", ours)
    assert line.endswith(f"{ours}: already exists (pass --overwrite to replace the Chrome trace)")
    line = refused(monkeypatch, capsys, *trace_run, "--out", folder)
    assert line.endswith(f"{folder}: trace folder already exists (pass --overwrite to replace it)")
    (folder / "stale.txt").write_text("x")
    code, _o, err = main_cli(monkeypatch, capsys, *trace_run, "--chrome-trace", ours,
                             "--out", folder, "--overwrite")
    assert code == 0, err
    assert sorted(snapshot(folder)) == [MARKER, "timeline.png", "trace.csv"]


@pytest.mark.slow  # three fits
def test_a_calibration_replaces_only_its_own_folder_and_whole(world, tmp_path, monkeypatch,
                                                               capsys):
    """Item 4: ``calibrate --out myproj`` replaced the user's files; a second trace into the
    same folder left the first one's ``faults_block.yaml``; ``--out ""`` wrote into ``.``."""
    out = tmp_path / "cal"
    code, _o, err = main_cli(monkeypatch, capsys, "calibrate", LLMPERF, "--out", out)
    assert code == 0, err
    assert (out / "faults_block.yaml").is_file() and read_marker(out)["kind"] == "calibration"
    line = refused(monkeypatch, capsys, "calibrate", world["trace"], "--out", out)
    assert line.endswith(f"{out}: calibration folder already exists (pass --overwrite to "
                         "replace it)")
    code, _o, err = main_cli(monkeypatch, capsys, "calibrate", world["trace"], "--out", out,
                             "--overwrite")
    assert code == 0, err
    assert not (out / "faults_block.yaml").exists()  # the first trace's block is gone
    assert sorted(snapshot(out)) == [MARKER, "calibration.csv", "calibration_fit.png",
                                     "calibration_quantiles.csv", "latency_block.yaml"]
    here = tmp_path / "here"
    here.mkdir()
    (here / "notes.txt").write_text("mine")
    monkeypatch.chdir(here)
    for extra in ([], ["--overwrite"]):
        line = refused(monkeypatch, capsys, "calibrate", world["trace"], "--out", "", *extra)
        assert "was not written by rarrl-des" in line
    assert sorted(p.name for p in here.iterdir()) == ["notes.txt"]
