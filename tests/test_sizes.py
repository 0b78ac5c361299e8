"""Issue 14 item 5: work sizes. Job lists are lazy, an impossible size is refused up front with
one line saying how big it would be, workers are capped at the CPU count with a note, and the
plan and progress show from the first second."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
import time

import pytest
from conftest import BASELINES, SCENARIOS

from rarrl_des._pool import cpu_count, imap_unordered
from rarrl_des.experiment.plan import count_jobs, evaluation_jobs, make_plan
from rarrl_des.scenario import load_scenario

SHOCK = SCENARIOS / "budget_shock.yaml"


def cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    env = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1"}
    return subprocess.run([sys.executable, "-m", "rarrl_des.cli", *args], capture_output=True,
                          text=True, env=env, timeout=timeout)


def _square(x: int) -> int:
    return x * x


def test_the_pool_reads_an_endless_task_list_lazily():
    """An endless generator of tasks: the pool hands out a window at a time, so taking the
    first results returns (a list would never be built)."""
    tasks = ((i,) for i in itertools.count())
    got = dict(itertools.islice(imap_unordered(_square, tasks, 1, backend="serial"), 5))
    assert got == {i: i * i for i in range(5)}


def test_a_billion_episode_plan_is_counted_not_listed():
    plan = make_plan(load_scenario(SHOCK, [BASELINES]), seeds=10**8, episodes=10)
    t0 = time.process_time()
    jobs = evaluation_jobs(plan, {pp.label: pp.grid[0] for pp in plan.policies})
    first = list(itertools.islice(jobs, 3))
    assert count_jobs(plan)[1] == 2 * 4 * 10**8 * 10  # conditions x policies x seeds x episodes
    assert [j.seed for j in first] == [0, 1, 2] and time.process_time() - t0 < 1.0


@pytest.mark.slow
def test_a_run_that_cannot_fit_is_refused_with_its_size(tmp_path):
    t0 = time.perf_counter()
    r = cli("run", str(SHOCK), "--set", BASELINES, "--seeds", "100000000", "--episodes", "1",
            "--out", str(tmp_path / "huge"))
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: 800,000,000 test episodes: ")
    assert "of memory" in lines[0] and "run fewer seeds or episodes" in lines[0]
    assert time.perf_counter() - t0 < 60 and not (tmp_path / "huge").exists()


@pytest.mark.slow  # starts a process pool
def test_workers_beyond_the_cpus_are_capped_with_a_note(tmp_path):
    r = cli("run", str(SHOCK), "--set", BASELINES, "--seeds", "1", "--episodes", "2",
            "--workers", "1000", "--out", str(tmp_path / "r"))
    assert r.returncode == 0, r.stderr
    n = cpu_count()
    assert f"plan: --workers 1000: using {n} (one per CPU)" in r.stderr
    assert f"{n} worker{'s' if n != 1 else ''}" in r.stderr
    # The plan comes before any work, and each phase says it started.
    lines = r.stderr.splitlines()
    assert lines[0].startswith("plan: ")
    assert "evaluating on test seeds: 0/" in r.stderr


@pytest.mark.slow
def test_the_api_says_its_plan_first_and_logs_progress(tmp_path, caplog):
    import logging

    from rarrl_des.api import run_scenario

    events = []
    scn = load_scenario(SHOCK, [BASELINES])
    run_scenario(scn, tmp_path / "a", seeds=1, episodes=2,
                 on_plan=lambda pv: events.append(("plan", pv.test_episodes)),
                 progress=lambda desc, total: events.append((desc, total)) or (lambda n: None))
    assert events[0] == ("plan", 2 * 4 * 1 * 2)
    assert [e[0] for e in events[1:]] == ["tuning on validation seeds", "evaluating on test seeds"]
    with caplog.at_level(logging.INFO, logger="rarrl_des"):
        run_scenario(scn, seeds=1, episodes=2)  # defaults: the plan and progress are logged
    said = [r.getMessage() for r in caplog.records if r.name == "rarrl_des"]
    assert said[0].startswith("plan: ") and any(m.startswith("evaluating on test seeds: 0/16")
                                                 for m in said)


def test_retrain_notes_compare_seed_by_seed_and_say_it_once():
    """With several training seeds, an unchanged training is not reported as changed (each seed
    is compared with the same seed), and a changed one is one note, not one per seed."""
    from pathlib import Path

    from rarrl_des.experiment.preview import Training, retrain_notes

    def trainings(tag: str, status: str = "to train") -> list[Training]:
        return [Training("ppo", "ppo", "full", 60_000, s, Path(f"/c/{tag}-s{s}/policy.pt"), status, 1)
                for s in range(3)]

    assert retrain_notes(trainings("a"), trainings("a", "cached")) == []
    notes = retrain_notes(trainings("b"), trainings("a", "cached"), "--set")
    assert len(notes) == 1 and notes[0].startswith("ppo: --set changed") and "cached;" in notes[0]
