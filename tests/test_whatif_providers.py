"""The provider what-if study: one run per calibrated provider block, providers ordered by
median latency, RARRL trained at nominal latency and on the provider."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from rarrl_des.studies import study as S
from rarrl_des.studies import whatif_providers as W


def test_blocks_are_ordered_by_median_latency():
    blocks = W.provider_blocks()
    assert len(blocks) == 15
    medians = [W._median(n) for n in blocks]
    assert medians == sorted(medians)
    assert blocks["lepton_7b"]["faults"]["rpm"] > 0  # the 429s are kept


def test_plan_trains_nominal_and_per_provider(tmp_path):
    scns = W.plan(S.StudyOpts(out=tmp_path, quick=True))
    nominal, cells = scns[0], scns[1:]
    assert [p.label for p in nominal.policies] == ["ppo"]
    assert nominal.llm.latency.dist == "lognormal"  # the scenario's own (paper) latency
    assert [s.name.split("-", 1)[1] for s in cells] == [
        n for n in W.provider_blocks(W.QUICK_PROVIDERS)]
    assert all("ppo_provider" in [p.label for p in s.policies] for s in cells)


@pytest.mark.slow
def test_study_runs_baselines_on_two_providers(tmp_path):
    opts = S.StudyOpts(out=tmp_path, seeds=1, episodes=4,
                       extra={"no_ppo": True, "providers": ["replicate_13b", "anyscale_13b"]})
    report = W.run(opts)
    assert report.is_file()
    df = pd.read_csv(tmp_path / "whatif_providers.csv")
    assert list(dict.fromkeys(df["provider"])) == ["anyscale_13b", "replicate_13b"]  # fastest first
    assert set(df["policy"]) == {"never", "always", "fixed", "heuristic"}
    # Per call (not per episode: the 12 s deadline caps an episode's LLM time), replicate_13b's
    # median latency (data: ~5.5 s) is several times anyscale_13b's (~1.2 s).
    median = {}
    for name in ("replicate_13b", "anyscale_13b"):
        rows = json.loads((tmp_path / "runs" / f"runtime_delivery-{name}" / "latency_summary.json").read_text())
        median[name] = next(r["median_e2el_ms"] for r in rows if r["policy"] == "always")
    assert median["replicate_13b"] > 3 * median["anyscale_13b"], median
    for name in ("whatif_providers.png", "whatif_providers_tsr.md", "seeds.json"):
        assert (tmp_path / name).stat().st_size > 0
    for run in (tmp_path / "runs").iterdir():
        assert (run / "requests.parquet").is_file() and (run / "latency_summary.json").is_file()
