"""Kernels chosen by measurement on the machine at hand, never by the machine they were tuned on.

Where two ways compute the same answers (``CHOICES``), a short calibration at first use times
each on this CPU and picks the faster; the choice and the measured figures are cached in
``<cache_root()>/kernels/<key>.json`` per CPU model, vector extensions, library versions and
OpenBLAS threads (``machine_key``), so a machine calibrates once. ``$RARRL_DES_KERNELS`` forces a choice:
``greedy=torch,eval_batch=64`` (any of ``CHOICES``), or ``defaults`` for the built-in ones
without measuring. Every choice gives bit-identical episodes and checkpoints
(tests/test_kernels.py).

Three ways of training are measured too but never chosen (``RECORDED``): each changes the
float32 roundings of a training, so a seed would train another policy. Their figures are in
the same file, for ``benchmarks/bench_training.py`` and for a user who opts in (bfloat16:
``update_dtype``).
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from rarrl_des._io import atomic_write_text
from rarrl_des.errors import UserError
from rarrl_des.policies.learned import run_batched
from rarrl_des.rl.cache_dir import cache_root
from rarrl_des.rl.fast import NUMPY_MAX_ROWS, RolloutSampler
from rarrl_des.rl.greedy import NumpyActor
from rarrl_des.scenario import scenario_from_dict, world_config
from rarrl_des.sim.rng import episode_seed_key

#: Bumped when a kernel or a measurement changes: older cached choices are not read.
KERNELS_VERSION = 1
ENV = "RARRL_DES_KERNELS"

#: name -> (candidates, default, what it computes). The default is what the code did before
#: it measured: the choice under ``RARRL_DES_KERNELS=defaults``.
CHOICES: dict[str, tuple[tuple[str, ...], str, str]] = {
    "greedy": (("numpy", "torch"), "numpy",
               "one deterministic decision (LearnedDecider): NumpyActor.decide or "
               "OrchestrationPolicy.predict"),
    "greedy_batch": (("torch", "numpy"), "torch",
                     "the matrix products of a batch of deterministic decisions "
                     "(NumpyActor.decide_batch: batched evaluation, validation)"),
    "eval_batch": (("32", "64"), "64",
                   "episodes side by side in batched evaluation (experiment.jobs)"),
}
#: Measured for the record, never chosen: name -> (candidates, why not).
RECORDED: dict[str, tuple[tuple[str, ...], str]] = {
    "rollout_forward": (("numpy", "torch"), f"the rollout's products at {NUMPY_MAX_ROWS} rows: "
                        "other float32 roundings train another policy"),
    "update_dtype": (("float32", "bfloat16"), "bfloat16 changes results: opt in with "
                     "update_dtype: bfloat16"),
}

#: This process's choices (a machine's are the same in every process).
_CHOSEN: dict[str, Any] = {}

#: Makes the policy calibration times: ``make_policy(obs_dim, history)``.
MakePolicy = Callable[[int, Any], Any]


def machine_key() -> dict[str, str]:
    """What a choice holds for: the CPU model and extensions, the libraries' versions."""
    model, flags = "", ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name") and not model:
                    model = line.split(":", 1)[1].strip()
                elif line.startswith("flags"):
                    flags = " ".join(sorted(x for x in line.split(":", 1)[1].split()
                                            if x.startswith(("avx", "amx", "fma"))))
                    break
    except OSError:  # not Linux: the model platform reports
        pass
    model = model or platform.processor() or "unknown"
    return {"cpu": model, "extensions": flags, "python": sys.version.split()[0],
            "numpy": np.__version__, "torch": torch.__version__, "version": str(KERNELS_VERSION),
            # numpy's BLAS threads, as numpy read them when it loaded (rarrl_des sets 1)
            "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS", "")}


def cache_file() -> Any:
    """``<cache_root()>/kernels/<hash of machine_key()>.json``."""
    key = json.dumps(machine_key(), sort_keys=True).encode()
    return cache_root() / "kernels" / f"{hashlib.sha256(key).hexdigest()[:16]}.json"


def overrides() -> dict[str, str] | None:
    """``$RARRL_DES_KERNELS``: forced choices ({} when unset), None for ``defaults``."""
    text = os.environ.get(ENV, "").strip()
    if text == "defaults":
        return None
    out: dict[str, str] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        name, _, value = item.partition("=")
        name, value = name.strip(), value.strip()
        if name not in CHOICES or value not in CHOICES[name][0]:
            choices = "; ".join(f"{n}={'|'.join(c[0])}" for n, c in CHOICES.items())
            raise UserError(f"${ENV}: {item!r} is not a kernel choice ({choices}; or defaults)")
        out[name] = value
    return out


def chosen(make_policy: MakePolicy) -> dict[str, str]:
    """The kernel of each of ``CHOICES`` on this machine: forced, cached or measured now."""
    forced = overrides()
    defaults = {n: c[1] for n, c in CHOICES.items()}
    if forced is None:
        return defaults
    if set(forced) == set(CHOICES):  # every one forced: nothing to measure
        return forced
    if "record" not in _CHOSEN:
        # the defaults while it measures (the calibration's own episodes ask too)
        _CHOSEN["record"] = {"choices": defaults}
        try:
            _CHOSEN["record"] = load() or calibrate(make_policy)
        except BaseException:
            _CHOSEN.clear()
            raise
    return {**_CHOSEN["record"]["choices"], **forced}


def load() -> dict[str, Any] | None:
    """The cached calibration of this machine, or None (absent, unreadable, another format)."""
    try:
        record = json.loads(cache_file().read_text())
    except (OSError, ValueError):
        return None
    ok = isinstance(record, dict) and record.get("machine") == machine_key()
    return record if ok and set(record.get("choices", {})) == set(CHOICES) else None


def forget() -> None:
    """Drop this process's memory of the choices (tests; the cache file stays)."""
    _CHOSEN.clear()


def pick(figures: dict[str, float]) -> str:
    """The candidate of the smallest time (the first on a tie)."""
    return min(figures, key=figures.__getitem__)


def why(figures: dict[str, float]) -> str:
    """``numpy 21 us < torch 310 us``: the measured times, fastest first."""
    ranked = sorted(figures.items(), key=lambda kv: kv[1])
    return " < ".join(f"{k} {v * 1e6:,.0f} us" for k, v in ranked)


def calibrate(make_policy: MakePolicy) -> dict[str, Any]:
    """Time every candidate (best of a few rounds, interleaved), choose, cache; the record."""
    t0 = time.perf_counter()
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        with torch.random.fork_rng():  # the caller's torch random state stays as it was
            chosen_figs, recorded_figs = measure(make_policy)
    finally:
        torch.set_num_threads(threads)
    record = {"machine": machine_key(),
              "choices": {n: pick(f) for n, f in chosen_figs.items()},
              "why": {n: why(f) for n, f in {**chosen_figs, **recorded_figs}.items()},
              "figures_s": {**chosen_figs, **recorded_figs},
              "calibration_s": round(time.perf_counter() - t0, 3)}
    path = cache_file()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, json.dumps(record, indent=1) + "\n")
    except OSError:  # a read-only cache: this process keeps its choices in memory
        pass
    return record


#: Seconds one candidate's rounds may take (after the first): the calibration stays short
#: where a candidate is very slow (OpenBLAS threads on a busy machine, emulated bfloat16).
ROUND_BUDGET_S = 0.15


def _best(fn: Callable[[], Any], rounds: int, per: int) -> float:
    """Seconds per unit of ``fn`` (which does ``per`` units): the best of ``rounds`` (fewer
    once ``ROUND_BUDGET_S`` is spent)."""
    best, start = float("inf"), time.perf_counter()
    for _ in range(rounds):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
        if t - start > ROUND_BUDGET_S:
            break
    return best / per


def measure(make_policy: MakePolicy) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, float]]]:
    """Seconds per unit of every candidate: ``(CHOICES', RECORDED's)``, on a delivery world
    and a policy of the default shape whose decisions are not near-ties."""
    scn = scenario_from_dict({"task": {"kind": "delivery"}, "policies": [{"kind": "never"}]})
    cfg = world_config(scn)
    policy = make_policy(len(cfg.feature_names()), cfg.history_slice()).eval()
    with torch.no_grad():
        policy.policy_head.weight.normal_(0.0, 0.3, generator=torch.Generator().manual_seed(0))
    policy.weights_changed()
    rng = np.random.default_rng(0)
    obs = rng.random((64, policy.config.obs_dim)).astype(np.float32)
    masks = np.ones((64, policy.table.n_actions), dtype=bool)
    single = {k: NumpyActor(policy, kernels={"greedy": k}) for k in CHOICES["greedy"][0]}
    batch = {k: NumpyActor(policy, kernels={"greedy_batch": k}) for k in CHOICES["greedy_batch"][0]}
    figs: dict[str, dict[str, float]] = {}
    figs["greedy"] = {k: _best(lambda a=a: [a.decide(o, m) for o, m in zip(obs[:16], masks[:16],
                                                                           strict=True)], 3, 16)
                      for k, a in single.items()}
    figs["greedy_batch"] = {k: _best(lambda a=a: a.decide_batch(obs, masks), 5, 64)
                            for k, a in batch.items()}
    seeds = [episode_seed_key("validation", 0, e) for e in range(64)]
    figs["eval_batch"] = {k: _best(lambda k=k: run_batched(cfg, seeds, policy, batch=int(k)), 1, 64)
                          for k in CHOICES["eval_batch"][0]}
    return figs, measure_training(policy, obs)


def measure_training(policy: Any, obs: np.ndarray) -> dict[str, dict[str, float]]:
    """``RECORDED``: the rollout's products at ``NUMPY_MAX_ROWS`` rows (numpy, torch), one
    minibatch forward + backward of the update (512 rows, float32 and bfloat16).

    The update's torch threads are not measured: a second thread takes seconds on a busy
    2-core machine, and changes results as well (``PPOConfig.torch_threads``)."""
    sampler = RolloutSampler(policy, np.random.default_rng(0))
    x = obs[:NUMPY_MAX_ROWS]
    rows = torch.from_numpy(np.ascontiguousarray(x))

    def torch_heads() -> None:
        with torch.inference_mode():
            sampler._forward(rows, sampler._torch)

    figs = {"rollout_forward": {"numpy": _best(lambda: sampler.heads(x), 20, 1),
                                "torch": _best(torch_heads, 20, 1)}}
    big = torch.from_numpy(np.tile(obs, (8, 1)))
    mask = torch.ones((len(big), policy.table.n_actions), dtype=torch.bool)
    actions = torch.zeros(len(big), dtype=torch.long)
    policy.train()

    def step(dtype: torch.dtype | None) -> None:
        with torch.autocast("cpu", dtype=dtype or torch.bfloat16, enabled=dtype is not None):
            logp, ent, v = policy.evaluate_actions(big, mask, actions)
            loss = logp.mean() + ent.mean() + v.mean()
        loss.backward()
        policy.zero_grad(set_to_none=True)

    step(None)  # (autograd's first use)
    figs["update_dtype"] = {"float32": _best(lambda: step(None), 2, 1),
                            "bfloat16": _best(lambda: step(torch.bfloat16), 2, 1)}
    policy.eval()
    return figs
