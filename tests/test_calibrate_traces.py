"""Calibration from measured traces: the llmperf reader, shifted and mixture fits, the
rejection warning and the empirical default, the token-dependent fit, and the target test
over all 15 shipped llmperf files (the chosen block, simulated through ``LLMEndpoint``,
reproduces each file's p50/p90/p95/p99 end-to-end latency within 10% MAPE)."""

from __future__ import annotations

import io
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
import simpy
import yaml
from conftest import ROOT
from rich.console import Console
from test_reliability import main_cli

from rarrl_des.calibrate import (
    CHECKED_QUANTILES,
    faults_block,
    fit_latency,
    fit_lognormal_mixture,
    run_calibrate,
)
from rarrl_des.errors import DataFileError
from rarrl_des.scenario import load_scenario, scenario_from_dict
from rarrl_des.scenario.build import world_config
from rarrl_des.sim.latency_compose import TokenDependentLatency
from rarrl_des.sim.rng import EpisodeStreams
from rarrl_des.studies.provider_blocks import LLMPERF as LLMPERF_STUDY
from rarrl_des.studies.provider_blocks import N_DRAWS, simulate_latencies, target_row
from rarrl_des.traces import load_llmperf

LLMPERF = ROOT / "scenarios" / "data" / "llmperf"
FILES = sorted(LLMPERF.glob("*.json"))


def scenario_with(tmp_path: Path, llm_block: str) -> Path:
    """A minimal scenario whose ``llm:`` section is ``llm_block`` (indented by 2)."""
    p = tmp_path / "s.yaml"
    p.write_text("task: {kind: delivery}\npolicies: [{kind: never}]\nllm:\n" + llm_block)
    return p


# --- the llmperf reader -------------------------------------------------------------------


def test_reader_counts_successes_and_failures():
    t = load_llmperf(LLMPERF / "lepton_70b.json")
    assert (t.n_records, t.n_ok, t.n_rate_limited, t.n_failed) == (150, 20, 130, 0)
    assert t.first_admitted_run() == 10
    b = load_llmperf(LLMPERF / "bedrock_13b.json")
    assert (b.n_ok, b.n_rate_limited, b.n_failed) == (53, 0, 97)
    raw = [r for r in json.loads((LLMPERF / "anyscale_13b.json").read_text())]
    a = load_llmperf(LLMPERF / "anyscale_13b.json")
    np.testing.assert_array_equal(a.e2e_s, [r["end_to_end_latency_s"] for r in raw])
    # ttft + itl * tokens is each request's end-to-end latency exactly
    np.testing.assert_allclose(a.ttft_s + a.itl_s * a.output_tokens, a.e2e_s, rtol=1e-12)


def test_faults_block_from_failures():
    lep = yaml.safe_load(faults_block(load_llmperf(LLMPERF / "lepton_7b.json")))["faults"]
    t = load_llmperf(LLMPERF / "lepton_7b.json")
    assert lep["rpm"] == pytest.approx(5 * 60 / t.e2e_s.mean() * 20 / 150, rel=1e-5)
    assert lep["max_retries"] == 0 and "p_transient" not in lep
    bed = yaml.safe_load(faults_block(load_llmperf(LLMPERF / "bedrock_70b.json")))["faults"]
    assert bed == {"p_transient": pytest.approx(49 / 150, rel=1e-5), "max_retries": 0}
    assert faults_block(load_llmperf(LLMPERF / "anyscale_7b.json")) is None


@pytest.mark.parametrize("text, pattern", [
    ("{", r"not valid JSON \(line 1"),
    ('{"a": 1}', "expected a JSON list"),
    ("[]", "empty list"),
    ("[1]", "record 0: expected an object"),
    ('[{"error_code": null, "ttft_s": 1}]', "record 0: no field 'end_to_end_latency_s'"),
    ('[{"error_code": 429}]', "no successful request among 1 \\(1 rate-limited"),
    ('[{"error_code": null, "end_to_end_latency_s": NaN, "ttft_s": 1, "number_input_tokens": 1,'
     ' "number_output_tokens": 1}]', "NaN"),
    ('[{"error_code": null, "end_to_end_latency_s": 1, "ttft_s": 2, "number_input_tokens": 1,'
     ' "number_output_tokens": 1}]', "record 0: ttft_s 2.0 is above"),
])
def test_broken_llmperf_files_one_line_exit_2(tmp_path, monkeypatch, capsys, text, pattern):
    bad = tmp_path / "bad.json"
    bad.write_text(text)
    with pytest.raises(DataFileError, match=pattern):
        load_llmperf(bad)
    code, out, err = main_cli(monkeypatch, capsys, "calibrate", bad, "--out", tmp_path / "o")
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and str(bad) in err and "Traceback" not in err
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


# --- families ------------------------------------------------------------------------------


def test_mixture_recovers_known_parameters():
    rng = np.random.default_rng(7)
    n = 4000
    body = rng.random(n) < 0.8
    x = np.where(body, rng.lognormal(0.0, 0.15, n), rng.lognormal(1.0, 0.4, n))
    mix = fit_lognormal_mixture(x)
    # standard errors at n = 4000: weight ~0.007, means ~0.003 / 0.02, sigmas ~2% / 4%
    assert mix.weights[0] == pytest.approx(0.8, abs=0.02)
    assert mix.mu == pytest.approx([0.0, 1.0], abs=0.05)
    assert mix.sigma == pytest.approx([0.15, 0.4], rel=0.08)
    rep = fit_latency(x)
    assert rep.best == "mixture" and not rep.best_fit.rejected


def test_shifted_family_recovers_a_floor():
    rng = np.random.default_rng(11)
    x = 3.9 + rng.lognormal(-0.5, 0.6, 3000)  # no call faster than 3.9 s
    rep = fit_latency(x)
    assert rep.best == "shifted_lognormal"
    f = rep.best_fit
    assert f.shift == pytest.approx(3.9, abs=0.03)
    assert f.params["mu"] == pytest.approx(-0.5, abs=0.05)
    assert f.params["sigma"] == pytest.approx(0.6, rel=0.05)
    assert rep.fit("lognormal").rejected  # location 0 cannot follow the floor


@pytest.mark.slow
def test_rejected_best_fit_warns_and_defaults_to_empirical(tmp_path):
    rng = np.random.default_rng(5)
    x = np.concatenate([rng.normal(1.0, 0.02, 300), rng.normal(3.0, 0.05, 200),
                        rng.normal(9.0, 0.1, 200)])  # three modes: no family fits
    trace = tmp_path / "three.csv"
    trace.write_text("latency_s\n" + "\n".join(f"{v:.6f}" for v in x) + "\n")
    buf = io.StringIO()
    rep = run_calibrate(trace, console=Console(file=buf, width=200))
    assert rep.best_fit.rejected and rep.recommended == "empirical"
    warnings = [ln for ln in buf.getvalue().splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 1 and "rejected" in warnings[0] and "'empirical'" in warnings[0]
    block = yaml.safe_load((tmp_path / "three_calibration" / "latency_block.yaml").read_text())
    assert block["latency"]["dist"] == "empirical"


# --- end to end on a JSON file ---------------------------------------------------------


@pytest.mark.slow
def test_calibrate_json_end_to_end(tmp_path, monkeypatch, capsys):
    src = tmp_path / "lepton_13b.json"
    src.write_bytes((LLMPERF / "lepton_13b.json").read_bytes())
    folder = tmp_path / "lepton_13b_calibration"
    code, out, err = main_cli(monkeypatch, capsys, "calibrate", src, "--out", folder)
    assert code == 0, err
    assert "150 requests: 20 ok, 130 rate-limited (429), 0 other failures" in out
    llm = (folder / "latency_block.yaml").read_text() + (folder / "faults_block.yaml").read_text()
    scn = scenario_with(tmp_path, "".join(f"  {ln}\n" for ln in llm.splitlines()))
    cfg = load_scenario(scn)
    assert cfg.llm.faults is not None and cfg.llm.faults.rpm is not None
    world_config(cfg)  # builds


@pytest.mark.slow
def test_token_dependent_fit_recovers_ttft_and_itl(tmp_path):
    rng = np.random.default_rng(3)
    n = 3000
    ttft = rng.lognormal(math.log(0.4), 0.3, n)
    itl = rng.gamma(25.0, 0.02 / 25.0, n)  # mean 20 ms per token, CV 0.2
    tokens = rng.integers(100, 200, n)
    recs = [{"error_code": None, "error_msg": "", "ttft_s": float(a),
             "end_to_end_latency_s": float(a + b * k), "number_input_tokens": 550,
             "number_output_tokens": int(k)} for a, b, k in zip(ttft, itl, tokens, strict=True)]
    trace = tmp_path / "synthetic.json"
    trace.write_text(json.dumps(recs))
    run_calibrate(trace, console=Console(file=io.StringIO()), token_dependent=True)
    block = (tmp_path / "synthetic_calibration" / "latency_block.yaml").read_text()
    lat = yaml.safe_load(block)["latency"]
    assert lat["mean_s"] == pytest.approx(0.4 * math.exp(0.045), rel=0.03)
    assert lat["token_linear"]["mean_completion_tokens"] == pytest.approx(tokens.mean(), rel=1e-5)
    scn = scenario_with(tmp_path, "".join(f"  {ln}\n" for ln in block.splitlines()))
    model = world_config(load_scenario(scn)).make_endpoint(
        simpy.Environment(), EpisodeStreams.from_seed(0)).latency
    assert isinstance(model, TokenDependentLatency)
    # standard errors at n = 3000: mean 0.4%, std ~2%
    assert model.itl.mean_s == pytest.approx(0.02, rel=0.02)
    assert model.itl.std_s == pytest.approx(0.004, rel=0.08)
    assert model.ttft.std_s == pytest.approx(0.4 * math.exp(0.045) * math.sqrt(math.expm1(0.09)),
                                             rel=0.08)
    assert model.mean_for(512) - model.mean_for(256) == pytest.approx(256 * 0.02, rel=0.02)


# --- the target: every shipped llmperf file -------------------------------------------------


def test_all_15_shipped_files_are_listed():
    assert len(FILES) == 15 and FILES == sorted(LLMPERF_STUDY.glob("*.json"))


@pytest.mark.slow
@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_chosen_block_reproduces_quantiles_within_10_percent(path):
    row = target_row(path)
    assert row["mape"] <= 0.10, row


def test_simulated_quantiles_follow_a_known_model():
    # The check itself, on a model whose quantiles are known in closed form.
    sim = simulate_latencies({"latency": {"dist": "lognormal", "mean_s": 2.0, "std_s": 1.0}},
                             N_DRAWS)
    sigma = math.sqrt(math.log1p(0.25))
    mu = math.log(2.0) - sigma**2 / 2
    from scipy.stats import norm
    want = np.exp(mu + sigma * norm.ppf(CHECKED_QUANTILES))
    np.testing.assert_allclose(np.quantile(sim, CHECKED_QUANTILES), want, rtol=0.02)


@pytest.mark.slow
def test_provider_blocks_are_generated_and_valid(tmp_path):
    from rarrl_des.studies.provider_blocks import PROVIDERS, provider_llm
    shipped = sorted(PROVIDERS.glob("*.yaml"))
    assert [p.stem for p in shipped] == [p.stem for p in FILES]
    for path in FILES:
        text, _ = provider_llm(path, PROVIDERS)
        block = (PROVIDERS / f"{path.stem}.yaml").read_text()
        assert block.split("\n", 1)[1] == text, f"{path.stem}: regenerate scenarios/providers/"
        scenario_from_dict({"task": {"kind": "delivery"}, "policies": [{"kind": "never"}],
                            **yaml.safe_load(block)}, source=PROVIDERS / "_.yaml")


# --- issue 14 item 10: calibrate's usage errors are one line, exit 2 ---------------------------


def _one_line_exit_2(monkeypatch, capsys, *args) -> str:
    code, out, err = main_cli(monkeypatch, capsys, "calibrate", *args)
    assert code == 2, (out, err)
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err + out
    return err


def test_calibrate_out_read_only_folder(tmp_path, monkeypatch, capsys):
    if os.geteuid() == 0:
        pytest.skip("root writes into read-only folders")
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        err = _one_line_exit_2(monkeypatch, capsys, LLMPERF / "anyscale_7b.json", "--out",
                               locked / "cal")
    finally:
        locked.chmod(0o700)
    assert "cannot write" in err


def test_calibrate_out_unwritable_folder(tmp_path, monkeypatch, capsys):
    # as root too: a folder below a file cannot be created
    blocker = tmp_path / "file"
    blocker.write_text("x")
    err = _one_line_exit_2(monkeypatch, capsys, LLMPERF / "anyscale_7b.json", "--out",
                           blocker / "cal")
    assert "cannot write" in err and blocker.read_text() == "x"


def test_calibrate_out_existing_file(tmp_path, monkeypatch, capsys):
    target = tmp_path / "thesis.tex"
    target.write_text("mine")
    err = _one_line_exit_2(monkeypatch, capsys, LLMPERF / "anyscale_7b.json", "--out", target)
    assert "existing file" in err and target.read_text() == "mine"


@pytest.mark.parametrize("values", [
    [1e300 * (1 + i / 100) for i in range(30)],     # std_s: inf on main
    [1e-300 * (1 + i / 100) for i in range(30)],    # std_s: 0.0 on main
    [5e-324 * (i + 1) for i in range(30)],          # subnormal: the plot crashed on main
    [1.0 + 1e-9 * i for i in range(30)],            # a spread no latency model computes
])
def test_calibrate_values_no_block_validate_refuses(tmp_path, monkeypatch, capsys, values):
    trace = tmp_path / "t.csv"
    trace.write_text("latency_s\n" + "\n".join(repr(v) for v in values) + "\n")
    monkeypatch.chdir(tmp_path)  # the default --out is runs/calibrate-t-<time>/ under it
    err = _one_line_exit_2(monkeypatch, capsys, trace)
    assert str(trace) in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.csv"]  # no folder left behind
