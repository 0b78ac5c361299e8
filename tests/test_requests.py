"""Per-request records (``requests.parquet``) and ``latency_summary.json``: the records add
up to the episode records, change no result, and the summary follows from them."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from conftest import SCENARIOS
from test_reliability import main_cli

from rarrl_des import api
from rarrl_des.experiment import run_scenario as run_experiment
from rarrl_des.report.requests import latency_summary
from rarrl_des.scenario import load_scenario

KEYS = ["policy", "condition", "seed", "episode", "robot"]
#: A fleet on a shared endpoint with faults (retries, 429s, timeouts) and a token-dependent
#: latency: every column of a request record is exercised.
SETS = ["fleet.robots=3", "llm.concurrency=1",
        "llm.faults={p_transient: 0.2, rpm: 20, timeout_s: 2.5, max_retries: 2}",
        "llm.latency.token_linear={itl: {dist: gamma, mean_s: 0.004, std_s: 0.001}}"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    scn = load_scenario(SCENARIOS / "fleet_contention.yaml", SETS)
    out = tmp_path_factory.mktemp("req") / "run"
    api.run_scenario(scn, out, seeds=1, episodes=2, workers=1, slo_e2el_ms=2000.0)
    return out


@pytest.mark.slow
def test_request_records_sum_to_the_episode_records(run_dir):
    req = pd.read_parquet(run_dir / "requests.parquet")
    eps = pd.read_parquet(run_dir / "episodes.parquet").set_index(KEYS)
    assert set(req["split"]) == {"test"} and not req.empty
    g = req.groupby(KEYS)
    per = pd.DataFrame({"n": g.size(), "failed": g["ok"].apply(lambda s: int((~s).sum())),
                        "tokens": g["prompt_tokens"].sum() + g["completion_tokens"].sum(),
                        "llm_time": g["latency_s"].sum(), "wait": g["wait_s"].sum()})
    e = eps.reindex(per.index)
    np.testing.assert_array_equal(per["n"], e["n_calls"])
    np.testing.assert_array_equal(per["failed"], e["n_failed_calls"])
    np.testing.assert_array_equal(per["tokens"], e["tokens"])
    np.testing.assert_allclose(per["llm_time"], e["llm_time_s"], rtol=1e-12)
    np.testing.assert_allclose(per["wait"], e["llm_wait_s"], rtol=1e-12)
    # robots without a single call have no request rows, and nothing else is missing
    assert (eps.drop(index=per.index)["n_calls"] == 0).all()
    # each record is consistent in itself
    np.testing.assert_allclose(req["latency_s"], req["wait_s"] + req["service_s"] + req["backoff_s"],
                               rtol=1e-9, atol=1e-9)
    assert set(req["error"]) > {""} and (req["attempts"] > 1).any() and (req["backoff_s"] > 0).any()
    ok = req[req["ok"]]
    assert ok["ttft_s"].notna().all() and (ok["ttft_s"] < ok["service_s"]).all()
    assert req.loc[~req["ok"], "completion_tokens"].eq(0).all()
    assert set(req["level"]) <= {1, 2} and set(req["max_tokens"]) <= {256, 512}


@pytest.mark.slow
def test_latency_summary_follows_from_the_records(run_dir):
    req = pd.read_parquet(run_dir / "requests.parquet")
    doc = json.loads((run_dir / "latency_summary.json").read_text())
    assert doc == json.loads(json.dumps(latency_summary(req, 2000.0)))
    always = next(d for d in doc if d["policy"] == "always")
    sub = req[req["policy"] == "always"]
    ok = sub[sub["ok"]]
    assert always["total_requests"] == len(sub) and always["failed"] == int((~sub["ok"]).sum())
    assert always["median_e2el_ms"] == pytest.approx(1000 * ok["latency_s"].median())
    assert always["p99_ttft_ms"] == pytest.approx(1000 * np.quantile(ok["ttft_s"], 0.99))
    assert always["mean_queue_ms"] == pytest.approx(1000 * sub["wait_s"].mean())
    assert always["goodput"] == pytest.approx(
        ((sub["ok"]) & (sub["latency_s"] <= 2.0)).mean())


@pytest.mark.slow
def test_recording_requests_changes_no_result():
    scn = load_scenario(SCENARIOS / "fleet_contention.yaml", SETS)
    plain = run_experiment(scn, seeds=1, episodes=2, workers=1)
    rec = run_experiment(scn, seeds=1, episodes=2, workers=1, requests=True)
    pd.testing.assert_frame_equal(plain.episodes, rec.episodes)
    assert plain.requests is None and len(rec.requests) == rec.episodes["n_calls"].sum()


@pytest.mark.parametrize("slo", ["e2el", "e2el:-1", "ttft:100", "e2el:inf"])
def test_bad_slo_is_one_line_exit_2(tmp_path, monkeypatch, capsys, slo):
    code, out, err = main_cli(monkeypatch, capsys, "run", SCENARIOS / "fleet_contention.yaml",
                              "--out", tmp_path / "r", "--slo", slo)
    assert code == 2 and "--slo" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r").exists()


# --- rarrl-des trace --chrome-trace ---------------------------------------------------------


def test_chrome_trace_tracks_robots_and_slots(tmp_path, monkeypatch, capsys):
    from rarrl_des.experiment import trace_episode
    out = tmp_path / "ep.json"
    code, _, err = main_cli(monkeypatch, capsys, "trace", SCENARIOS / "fleet_contention.yaml",
                            "--policy", "always", "--chrome-trace", out)
    assert code == 0, err
    doc = json.loads(out.read_text())
    spans = [e for e in doc["traceEvents"] if e["ph"] == "X"]
    scn = load_scenario(SCENARIOS / "fleet_contention.yaml")
    recs, steps = trace_episode(scn, "always")
    calls = sorted((t0 + w, t0 + lat) for s in steps for _, t0, w, lat, _ in s.calls)
    service = [e for e in spans if e["pid"] == 2]
    assert len(service) == len(calls) == sum(r.n_calls for r in recs)
    assert {e["tid"] for e in service} <= set(range(scn.llm.concurrency))
    for slot in {e["tid"] for e in service}:  # a slot serves one call at a time
        mine = sorted((e["ts"], e["ts"] + e["dur"]) for e in service if e["tid"] == slot)
        # (ts and dur are each rounded to 1e-3 us)
        assert all(a[1] <= b[0] + 2.5e-3 for a, b in zip(mine, mine[1:], strict=False))
    got = sorted((e["ts"], e["ts"] + e["dur"]) for e in service)
    np.testing.assert_allclose(got, np.array(calls) * 1e6, atol=1e-2)  # microseconds
    assert {e["tid"] for e in spans if e["pid"] == 1} == {r.robot for r in recs}
    assert {e["cat"] for e in spans if e["pid"] == 1} == {"queue", "think", "execute"}
    code, _, err = main_cli(monkeypatch, capsys, "trace", SCENARIOS / "fleet_contention.yaml",
                            "--policy", "always", "--chrome-trace", tmp_path)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "folder" in err


def test_batched_learned_episodes_record_the_calls_one_by_one_episodes_do(tmp_path, monkeypatch):
    """A deterministic learned policy's episodes run side by side even when their calls are
    recorded, and record exactly the calls (and rows) of the same episodes run one by one."""
    from dataclasses import replace

    from conftest import save_random_checkpoint

    from rarrl_des.experiment import make_plan
    from rarrl_des.experiment.jobs import _JobRun
    from rarrl_des.experiment.plan import Job

    base = load_scenario(SCENARIOS / "fleet_contention.yaml", [*SETS, "fleet.robots=1"])
    ckpt = save_random_checkpoint(base, tmp_path)[0]  # (a fleet's robots share one policy)
    scn = load_scenario(SCENARIOS / "fleet_contention.yaml",
                        [*SETS, f"policies=[{{kind: ppo, name: rl, checkpoint: {ckpt}}}]",
                         "evaluation.reference=rl"])
    plan = make_plan(scn, seeds=1, episodes=6, workers=1)
    job = Job(next(iter(plan.conditions)), "rl", (), "test", 0, 6, requests=True)
    one_by_one = _JobRun(plan, job).serial(range(6))
    serial_calls: list = []
    serial = _JobRun.serial
    monkeypatch.setattr(_JobRun, "serial",
                        lambda self, *a, **k: serial_calls.append(a) or serial(self, *a, **k))
    batched = _JobRun(plan, job).run()
    assert serial_calls == []  # side by side, not one by one
    assert batched.requests and batched.requests == one_by_one.requests
    assert batched.rows == one_by_one.rows
    plain = _JobRun(plan, replace(job, requests=False)).run()
    assert plain.requests is None and plain.rows == batched.rows
