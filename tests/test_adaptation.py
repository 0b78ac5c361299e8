"""Issue 25's adaptation experiment: the pre-registered verdict by code, the intervention on
the latency features (on a stub policy that reads them), and the ``--quick`` smoke run."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from conftest import ROOT

from rarrl_des.scenario import load_scenario, scenario_from_dict, world_config
from rarrl_des.sim.actions import ACT, action_index
from rarrl_des.studies import adaptation_verdict as V
from rarrl_des.studies.intervention import feed_latency, mean_service_s

KW = dict(low="x1", high="x3", stage="pick", generalist="gen", spec_low="s1", spec_high="s3")


def frames(gen_ret=(0.0, -0.3), gen_tsr=(0.9, 0.8), gen_pick=(0.8, 0.2)):
    """Specialists: s1 (return 0, TSR 0.9 at x1, thinks at the pick 0.8), s3 (-0.3, 0.8 at
    x3, 0.2): a fall of 0.6 the generalist must follow by half."""
    perf = pd.DataFrame([
        ("s1", "x1", 0.0, 0.9), ("s3", "x3", -0.3, 0.8),
        ("gen", "x1", gen_ret[0], gen_tsr[0]), ("gen", "x3", gen_ret[1], gen_tsr[1])],
        columns=["policy", "condition", "return_", "tsr"])
    think = pd.DataFrame([
        ("s1", "x1", "pick", 0.8), ("s3", "x3", "pick", 0.2),
        ("gen", "x1", "pick", gen_pick[0]), ("gen", "x3", "pick", gen_pick[1])],
        columns=["policy", "condition", "stage", "p_think"])
    return perf, think


def test_the_verdict_follows_the_preregistered_criteria():
    perf, think = frames()
    v = V.verdict(perf, think, 0.35, **KW)
    assert v["verdict"] == "adapts" and v["close"] and v["follows"] and v["reads"]
    assert v["specialists_fall"] == pytest.approx(0.6)
    # each criterion alone breaks "adapts"
    assert V.verdict(perf, think, 0.29, **KW)["verdict"] == "inconclusive"
    assert V.verdict(perf, think, 0.04, **KW)["verdict"] == "does not adapt"
    assert V.verdict(perf, think, None, **KW)["verdict"] == "inconclusive"
    p2, t2 = frames(gen_pick=(0.8, 0.51))  # falls 0.29 < 0.3 = half of 0.6
    assert V.verdict(p2, t2, 0.4, **KW)["verdict"] == "inconclusive"
    p3, t3 = frames(gen_ret=(-0.021, -0.3))  # 0.021 return regret at 1x
    assert V.verdict(p3, t3, 0.4, **KW)["verdict"] == "inconclusive"
    p4, t4 = frames(gen_tsr=(0.9, 0.75))  # 5 TSR points of regret at 3x
    v4 = V.verdict(p4, t4, 0.4, **KW)
    assert v4["verdict"] == "does not adapt" and v4["tsr_regret_high"] == pytest.approx(0.05)
    p5, t5 = frames(gen_ret=(0.1, 0.0), gen_tsr=(1.0, 0.9))  # above the specialists
    assert V.verdict(p5, t5, 0.4, **KW)["verdict"] == "adapts"


def test_the_decisive_stage_is_pick_or_the_specialists_largest_gap():
    _, think = frames()
    assert V.decisive_stage(think, ["search", "pick"], "s1", "s3", "x1", "x3") == "pick"
    nav = pd.DataFrame([("s1", "x1", "a", 0.5), ("s3", "x3", "a", 0.4),
                        ("s1", "x1", "b", 0.9), ("s3", "x3", "b", 0.1)],
                       columns=["policy", "condition", "stage", "p_think"])
    assert V.decisive_stage(nav, ["a", "b"], "s1", "s3", "x1", "x3") == "b"


class LatencyReader:
    """A stub policy: P(think) = the latency feature x 2 (capped); thinks while it can (so
    that calls are made and the feature moves)."""

    def __init__(self, index):
        self.i = index

    def action_probs(self, obs, mask):
        p = np.minimum(1.0, 2.0 * np.atleast_2d(obs)[:, self.i].astype(float))
        out = np.zeros((len(p), 7))
        out[:, ACT], out[:, action_index("verifier", 1)] = 1.0 - p, p
        return out

    def fast_actor(self):
        return self

    def decide(self, obs, feasible):
        return action_index("verifier", 1) if feasible[action_index("verifier", 1)] else ACT


def test_the_intervention_scales_the_latency_features_by_the_mean_service_ratio():
    scn = load_scenario(ROOT / "scenarios" / "latency_inflation.yaml")
    d = scn.model_dump(mode="json")
    d["llm"]["latency"]["inflation"] = 3.0
    slow = scenario_from_dict(d)
    ratio = mean_service_s(slow) / mean_service_s(scn)
    assert 1.5 < ratio < 3.0  # the time to first token triples, the token time does not
    names = world_config(scn).feature_names()
    pol = LatencyReader(names.index("recent_llm_latency"))
    up = feed_latency(pol, "full", scn, slow, seeds=[0], episodes=5)
    assert up.attrs["factor"] == pytest.approx(ratio)
    assert (up["move"] > 0).any() and (up["move"] >= -1e-12).all()
    same = feed_latency(pol, "full", scn, scn, seeds=[0], episodes=5)
    assert np.allclose(same["move"], 0.0) and np.allclose(same["p_think"], same["p_think_fed"])
    down = feed_latency(pol, "full", slow, scn, seeds=[0], episodes=5)
    assert (down["move"] <= 1e-12).all() and (down["move"] < 0).any()


@pytest.mark.slow
def test_quick_smoke_run_writes_the_tables_and_the_verdict(tmp_path):
    env = {"RARRL_DES_CACHE": str(tmp_path / "cache"), "PATH": "/usr/bin:/bin"}
    r = subprocess.run([sys.executable, str(ROOT / "analysis" / "adaptation.py"), "--quick",
                        "--out", str(tmp_path / "out")], capture_output=True, text=True,
                       timeout=900, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    out = tmp_path / "out"
    perf = pd.read_csv(out / "latency_inflation_performance.csv")
    expected = {"never", "always", "rule_at_x1", "rule_at_x3", "rule_mix", "switched_rule",
                "spec_1x", "spec_3x", "generalist", "privileged", "blind"}
    assert set(perf["policy"]) == expected and set(perf["condition"]) == {"x1", "x3"}
    assert (perf["return_lo"] <= perf["return_"]).all() and (perf["return_"] <= perf["return_hi"]).all()
    verdict = pd.read_csv(out / "latency_inflation_verdict.csv")
    assert list(verdict["policy"]) == ["generalist", "privileged", "blind"]
    assert set(verdict["verdict"]) <= {"adapts", "does not adapt", "inconclusive"}
    iv = pd.read_csv(out / "latency_inflation_intervention.csv")
    assert set(iv["policy"]) == {"generalist", "privileged"} and set(iv["stage"]) >= {"pick"}
    report = (out / "report.md").read_text()
    assert "pre-registered verdict" in report and "python analysis/adaptation.py" in report
    assert "Code: commit " in report
