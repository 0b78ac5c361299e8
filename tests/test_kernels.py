"""Kernels chosen by measurement (``rl.kernels``): the calibration measures every candidate,
picks the faster, caches per machine and runs once, a setting forces either way, and every
choice gives the same episodes and checkpoints."""

from __future__ import annotations

import hashlib
import itertools
import json
import time

import pandas as pd
import pytest
import torch
from conftest import SCENARIOS

from rarrl_des.errors import UserError
from rarrl_des.policies.learned import LearnedDecider, run_batched
from rarrl_des.rl import kernels
from rarrl_des.rl.networks import OrchestrationPolicy, kernel_choices, set_think_prior
from rarrl_des.rl.spec import spec_for
from rarrl_des.rl.train import train_policy
from rarrl_des.scenario import load_scenario, scenario_from_dict, world_config
from rarrl_des.sim.rng import episode_seed_key
from rarrl_des.sim.world import World

#: Every combination of the choices.
COMBINATIONS = [dict(zip(kernels.CHOICES, values, strict=True))
                for values in itertools.product(*(c[0] for c in kernels.CHOICES.values()))]


def _force(monkeypatch, choices: dict[str, str] | str) -> None:
    text = choices if isinstance(choices, str) else ",".join(f"{k}={v}" for k, v in choices.items())
    monkeypatch.setenv(kernels.ENV, text)
    kernels.forget()


@pytest.fixture
def fresh(monkeypatch, tmp_path):
    """An empty cache folder, no forced choice, and no choices remembered by this process."""
    monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path))
    monkeypatch.delenv(kernels.ENV, raising=False)
    kernels.forget()
    yield tmp_path
    kernels.forget()


def _figures(greedy_torch: float) -> tuple[dict, dict]:
    return ({"greedy": {"numpy": 2e-5, "torch": greedy_torch},
             "greedy_batch": {"torch": 1e-5, "numpy": 3e-5},
             "eval_batch": {"32": 2e-3, "64": 1e-3}},
            {"rollout_forward": {"numpy": 1e-4, "torch": 2e-4},
             "update_dtype": {"float32": 0.05, "bfloat16": 0.2}})


@pytest.mark.slow
def test_calibration_measures_every_candidate_once_per_machine_in_under_5_s(fresh, monkeypatch):
    t = time.perf_counter()
    choices = kernel_choices()
    took = time.perf_counter() - t
    assert took < 5.0
    files = list((fresh / "kernels").glob("*.json"))
    assert len(files) == 1 and files[0] == kernels.cache_file()
    record = json.loads(files[0].read_text())
    assert record["machine"] == kernels.machine_key()
    for name, (candidates, _, _) in kernels.CHOICES.items():
        figs = record["figures_s"][name]
        assert set(figs) == set(candidates) and all(v > 0 for v in figs.values())
        assert choices[name] == kernels.pick(figs) == min(figs, key=figs.get)
    for name, (candidates, _) in kernels.RECORDED.items():
        assert set(record["figures_s"][name]) == set(candidates)
    # a second process of the same machine reads the file: no measuring
    kernels.forget()
    monkeypatch.setattr(kernels, "measure", lambda make: pytest.fail("measured twice"))
    assert kernel_choices() == choices


def test_the_faster_measured_candidate_is_chosen_and_cached_per_cpu_and_versions(fresh, monkeypatch):
    calls = []
    monkeypatch.setattr(kernels, "measure", lambda make: calls.append(1) or _figures(1e-3))
    assert kernel_choices() == {"greedy": "numpy", "greedy_batch": "torch", "eval_batch": "64"}
    assert kernel_choices() and len(calls) == 1  # remembered in the process
    record = json.loads(kernels.cache_file().read_text())
    assert record["why"]["greedy"] == "numpy 20 us < torch 1,000 us"
    assert record["why"]["update_dtype"].startswith("float32")
    # another CPU model (or library version) is another machine: measured again, its own file
    key = kernels.machine_key()
    monkeypatch.setattr(kernels, "machine_key", lambda: {**key, "cpu": "Another CPU"})
    monkeypatch.setattr(kernels, "measure", lambda make: calls.append(1) or _figures(1e-6))
    kernels.forget()
    assert kernel_choices()["greedy"] == "torch"
    assert len(calls) == 2 and len(list((fresh / "kernels").glob("*.json"))) == 2


def test_a_setting_forces_either_way_and_a_wrong_one_is_refused(fresh, monkeypatch):
    monkeypatch.setattr(kernels, "measure", lambda make: _figures(1e-3))
    _force(monkeypatch, "greedy=torch, eval_batch=32")
    assert kernel_choices() == {"greedy": "torch", "greedy_batch": "torch", "eval_batch": "32"}
    _force(monkeypatch, "defaults")
    monkeypatch.setattr(kernels, "measure", lambda make: pytest.fail("defaults measure nothing"))
    assert kernel_choices() == {n: c[1] for n, c in kernels.CHOICES.items()}
    _force(monkeypatch, COMBINATIONS[-1])  # every one forced: nothing measured either
    assert kernel_choices() == COMBINATIONS[-1]
    for bad in ("greedy=gpu", "threads=2", "greedy"):
        _force(monkeypatch, bad)
        with pytest.raises(UserError, match="RARRL_DES_KERNELS"):
            kernel_choices()


def _policies(cfg) -> list[OrchestrationPolicy]:
    """A policy with decided preferences and an untrained one (most decisions near-ties)."""
    out = []
    for seed, trained in ((1, True), (2, False)):
        torch.manual_seed(seed)
        p = OrchestrationPolicy(len(cfg.feature_names()), history=cfg.history_slice())
        set_think_prior(p, 0.5)
        if trained:
            with torch.no_grad():
                p.policy_head.weight.normal_(0.0, 0.3)
                p.policy_head.bias[1] = 0.5  # thinks often
        out.append(p.eval())
    return out


@pytest.mark.slow
def test_every_kernel_choice_plays_identical_episodes(monkeypatch):
    d = {"task": {"kind": "delivery"}, "policies": [{"kind": "never"}], "fleet": {"robots": 2},
         "llm": {"concurrency": 2}}
    cfg = world_config(scenario_from_dict(d))
    seeds = [episode_seed_key("test", 0, e) for e in range(12)]
    seen = []
    for choices in COMBINATIONS:
        _force(monkeypatch, choices)
        episodes = []
        for policy in _policies(cfg):
            policy.weights_changed()  # a fresh numpy copy with this choice
            batch = int(kernel_choices()["eval_batch"])
            episodes.append([[r.as_dict() for r in recs]
                             for recs in run_batched(cfg, seeds, policy, batch=batch)])
            episodes.append([[r.as_dict() for r in World(cfg, s, [LearnedDecider(policy, "x"),
                                                                 LearnedDecider(policy, "x")]).run()]
                             for s in seeds])
        seen.append(episodes)
    assert all(s == seen[0] for s in seen)
    records = [r for played in seen[0] for ep in played for r in ep]
    assert any(r["ri"] > 0 for r in records) and any(r["ri"] < r["steps"] for r in records)
    kernels.forget()


def _digest(folder) -> dict[str, str]:
    """The weights' hashes, and the training log less its timing column (``sps``)."""
    out = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.glob("*.pt"))}
    log = pd.read_csv(folder / "train_log.csv").drop(columns=["sps"])
    out["train_log.csv"] = log.to_csv(index=False)
    return out


@pytest.mark.slow
def test_every_kernel_choice_trains_a_bit_identical_checkpoint(monkeypatch, tmp_path):
    d = load_scenario(SCENARIOS / "runtime_delivery.yaml").model_dump(mode="json")
    d["policies"] = [{"kind": "never"}, {"kind": "ppo", "train_steps": 128 * 10,
                                         "think_prior": "even"}]
    d["evaluation"]["reference"] = "never"
    d["conditions"] = []
    scn = scenario_from_dict(d, source=SCENARIOS / "runtime_delivery.yaml")
    spec = spec_for(scn.policies[1], scn)
    digests = []
    for i, choices in enumerate([COMBINATIONS[0], COMBINATIONS[-1]]):
        _force(monkeypatch, choices)
        train_policy(scn, spec, tmp_path / str(i), num_envs=2, n_steps=64, minibatch_size=64)
        digests.append(_digest(tmp_path / str(i)))
    assert {"policy.pt", "policy_best.pt", "train_log.csv"} <= set(digests[0])
    assert digests[0] == digests[1]
    kernels.forget()


_HEADS = """
import hashlib, numpy as np, torch
from rarrl_des.rl.fast import RolloutSampler
from rarrl_des.rl.networks import OrchestrationPolicy
torch.manual_seed(0)
p = OrchestrationPolicy(44, history=(19, 5, 5))
with torch.no_grad():
    for q in p.parameters():
        q.add_(torch.randn_like(q) * 0.05)
s = RolloutSampler(p, np.random.default_rng(0))
x = np.random.default_rng(1).random((8, 44)).astype(np.float32)
h = hashlib.sha256()
for rows in (1, 3, 8):
    a, c = s.heads(x[:rows])
    h.update(a.tobytes() + c.tobytes())
import os
print(os.environ["OPENBLAS_NUM_THREADS"], h.hexdigest())
"""


def _run(code: str, **env: str) -> str:
    import os
    import subprocess
    import sys

    environ = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"} | env
    return subprocess.run([sys.executable, "-c", code], env=environ, capture_output=True,
                          text=True, check=True).stdout.split()


@pytest.mark.slow
def test_one_openblas_thread_by_default_and_the_same_bits_with_more():
    one, default = _run(_HEADS), _run(_HEADS, OPENBLAS_NUM_THREADS="2")
    assert one[0] == "1" and default[0] == "2"  # rarrl_des sets 1; a user's value is kept
    assert one[1] == default[1]  # the rollout's numpy products: the same bits


def test_the_benchmarks_set_the_math_threads_before_numpy_loads():
    for name in ("bench_training.py", "bench_eval.py"):
        text = (SCENARIOS.parent / "benchmarks" / name).read_text()
        assert text.index("from _common import") < text.index("import numpy"), name
    common = (SCENARIOS.parent / "benchmarks" / "_common.py").read_text()
    assert common.index('os.environ.setdefault(_var, "1")') < common.index("def ")
