"""Background load on the shared endpoint: the replay reproduces the trace's arrivals (count
and inter-arrival CV, checked against the raw CSV), the Gamma alternative its set rate and
CV, and a scenario with background load queues its robots longer."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import simpy
from conftest import ROOT, SCENARIOS

from rarrl_des.policies.baselines import AlwaysDecider
from rarrl_des.scenario import load_scenario
from rarrl_des.scenario.build import world_config
from rarrl_des.sim.background import BackgroundLoad
from rarrl_des.sim.rng import EpisodeStreams, episode_seed_key
from rarrl_des.sim.world import World
from rarrl_des.traces import load_arrivals

AZURE = ROOT / "scenarios" / "data" / "azure_llm_2023"
CODE = AZURE / "AzureLLMInferenceTrace_code.csv"
CONV = AZURE / "AzureLLMInferenceTrace_conv.csv"


def raw_gaps(path):
    """Inter-arrival times straight from the CSV (pandas, independent of ``load_arrivals``)."""
    t = pd.to_datetime(pd.read_csv(path)["TIMESTAMP"]).sort_values()
    return (t - t.iloc[0]).dt.total_seconds().to_numpy(), np.diff((t - t.iloc[0]).dt.total_seconds())


def run_load(load: BackgroundLoad, until: float, concurrency: int = 64):
    scn = load_scenario(SCENARIOS / "fleet_contention.yaml", [f"llm.concurrency={concurrency}"])
    env = simpy.Environment()
    ep = world_config(scn).make_endpoint(env, EpisodeStreams.from_seed(0))
    load.start(env, ep, EpisodeStreams.from_seed(1).background)
    env.run(until=until)
    return np.asarray(load.arrivals), ep


@pytest.mark.parametrize("path, cv", [(CODE, 13.15), (CONV, 1.094)])
@pytest.mark.parametrize("scale", [1.0, 0.25])
def test_replay_reproduces_arrival_count_and_cv(path, cv, scale):
    times, gaps = raw_gaps(path)
    trace = load_arrivals(path)
    load = BackgroundLoad(trace.times_s, trace.completion_tokens, time_scale=scale, log=True)
    arrivals, _ = run_load(load, times[-1] * scale + 1.0)
    assert arrivals.size == times.size == trace.n
    sim_gaps = np.diff(arrivals)
    assert sim_gaps.std() / sim_gaps.mean() == pytest.approx(gaps.std() / gaps.mean(), rel=1e-6)
    assert sim_gaps.std() / sim_gaps.mean() == pytest.approx(cv, rel=0.01)  # the data README's
    np.testing.assert_allclose(arrivals, times * scale, atol=1e-6)


@pytest.mark.parametrize("cv", [0.5, 1.0, 3.0])
def test_gamma_arrivals_have_the_set_rate_and_cv(cv):
    rate, span = 2.0, 20_000.0
    arrivals, _ = run_load(BackgroundLoad(rate_per_s=rate, cv=cv, log=True), span)
    gaps = np.diff(arrivals)
    # renewal count: sd = cv * sqrt(rate * span) (0.5-1.5%); sample CV: a few % at cv = 3
    assert arrivals.size == pytest.approx(rate * span, rel=0.05)
    assert gaps.std() / gaps.mean() == pytest.approx(cv, rel=0.08)


def test_background_load_in_a_scenario_queues_the_robots():
    def mean_wait(sets):
        cfg = world_config(load_scenario(SCENARIOS / "fleet_contention.yaml", sets))
        recs = [r for e in range(6) for r in World(
            cfg, episode_seed_key("test", 0, e), [AlwaysDecider() for _ in range(cfg.robots)]).run()]
        return np.mean([r.llm_wait_s for r in recs]), np.mean([r.endpoint_utilization for r in recs])

    base_wait, base_util = mean_wait([])
    bg = "llm.background={trace: data/azure_llm_2023/AzureLLMInferenceTrace_conv.csv, time_scale: 0.5}"
    wait, util = mean_wait([bg])
    assert wait > 1.2 * base_wait and util > base_util
    assert mean_wait([]) == (base_wait, base_util)  # deterministic


def test_background_keys_are_checked(tmp_path):
    from rarrl_des.errors import DataFileError, ScenarioError
    with pytest.raises(ScenarioError, match="not both"):
        load_scenario(SCENARIOS / "fleet_contention.yaml",
                      ["llm.background={trace: x.csv, rate_per_s: 1}"])
    scn = load_scenario(SCENARIOS / "fleet_contention.yaml", ["llm.background={trace: nope.csv}"])
    with pytest.raises(DataFileError, match="llm.background.trace: .*nope.csv"):
        world_config(scn)
