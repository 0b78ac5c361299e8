"""Shared fixtures: a tiny deterministic world and scripted deciders.

The tiny world has fixed action durations (cv 0), a constant LLM latency and a fixed token
count per call, so that every time and token in an episode can be computed by hand.
"""

from __future__ import annotations

import dataclasses
import os
import random
import signal
from pathlib import Path
from typing import Any

import pytest

from rarrl_des.scenario import scenario_from_dict, world_config
from rarrl_des.sim.actions import ACT
from rarrl_des.sim.endpoint import LLMEndpoint

# The built-in kernels (rl.kernels) without measuring them: every choice gives the same
# results (tests/test_kernels.py forces each), and the suite's workers need not calibrate.
os.environ.setdefault("RARRL_DES_KERNELS", "defaults")

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"
#: ``--set`` that keeps a shipped scenario's baselines and drops its learned policies (which
#: would train PPO on a machine without cached checkpoints).
BASELINES = ("policies=[{kind: never}, {kind: always}, {kind: fixed, k: [3, 5]},"
             " {kind: heuristic, threshold: [0.2, 0.4, 0.6, 0.8]}]")

#: Action durations of the tiny world (seconds, exact: cv 0).
TINY_DURATIONS = {"navigate": 1.0, "inspect": 0.5, "pick": 0.25, "deliver": 1.0,
                  "wait": 0.5, "subaction": 0.5, "move": 0.25}
#: Tasks whose every step succeeds: delivery in 4 steps, navigation in 10.
SURE_DELIVERY = {"kind": "delivery", "regions": 1, "p_nav": 0.0, "p_fp": 0.0, "p_fn": 0.0,
                 "p_manip": 0.0, "difficulty": {"low": 1.0, "high": 1.0}}
SURE_NAVIGATION = {"kind": "navigation", "legs": [10, 10], "p_complex": 0.0, "p_nav": 0.0,
                   "p_block": 0.0, "difficulty": {"low": 1.0, "high": 1.0}}


class ConstantLatency:
    """Every call is served in exactly ``value`` seconds."""

    def __init__(self, value: float) -> None:
        self.value = value
        self.mean_s = value
        self.std_s = 0.0

    def sample(self, stream, completion_tokens: int = 0) -> float:
        return self.value


class FixedTokens:
    """Every call spends ``prompt + completion`` tokens; worst case prompt + max_tokens."""

    def __init__(self, prompt: int = 100, completion: int = 50) -> None:
        self.prompt, self.completion = prompt, completion

    def draw(self, role, max_tokens, stream):
        return self.prompt, min(self.completion, max_tokens)

    def worst_case(self, role, max_tokens):
        return self.prompt + max_tokens

    def mean_total(self, role, max_tokens):
        return float(self.prompt + self.completion)


def default_sigint() -> None:
    """A ``preexec_fn`` for subprocesses that tests Ctrl-C: SIGINT's default action in the
    child, whatever the test run inherited (a suite started in the background, e.g. ``nohup
    ... &``, ignores SIGINT, and an ignored SIGINT is inherited: the child would never see the
    Ctrl-C the test sends)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def tiny_config(task: dict, *, latency_s: float | None = 0.75, prompt: int = 100,
                completion: int = 50, concurrency: int = 1, **sections: Any):
    """A ``WorldConfig`` from a scenario mapping with exact durations and, unless
    ``latency_s`` is None, a constant-latency endpoint with fixed tokens per call."""
    d: dict[str, Any] = {
        "task": task,
        "policies": [{"kind": "never"}],
        "robot": {"durations": {k: {"mean_s": v, "cv": 0.0} for k, v in TINY_DURATIONS.items()}},
        "budget": {"tokens": 100_000},
    }
    d.update(sections)
    cfg = world_config(scenario_from_dict(d))
    if latency_s is None:
        return cfg

    def make_endpoint(env, streams):
        return LLMEndpoint(env, ConstantLatency(latency_s), FixedTokens(prompt, completion),
                           streams.llm_latency, streams.llm_tokens, concurrency=concurrency)

    return dataclasses.replace(cfg, make_endpoint=make_endpoint)


class ScriptedDecider:
    """Plays ``script[step]`` (ACT where absent, or ``default``); logs what it was shown."""

    name = "scripted"

    def __init__(self, script: dict[int, int] | None = None, default: int = ACT) -> None:
        self.script = script or {}
        self.default = default
        self.seen: list[dict[str, Any]] = []

    def reset(self, episode=None) -> None:
        pass

    def decide(self, ctx) -> int:
        self.seen.append({"step": ctx.step, "now": ctx.now, "stage": ctx.stage_name,
                          "plan_steps_left": ctx.plan_steps_left,
                          "guidance_active": ctx.guidance_active,
                          "budget_left": ctx.budget_left, "feasible": list(ctx.feasible)})
        return self.script.get(ctx.step, self.default)


class RandomDecider:
    """Any of the 7 actions (feasible or not), THINK with probability ``p_think``."""

    name = "random"

    def __init__(self, seed: int, p_think: float = 0.5) -> None:
        self.rng = random.Random(seed)
        self.p_think = p_think

    def reset(self, episode=None) -> None:
        pass

    def decide(self, ctx) -> int:
        return self.rng.randint(1, 6) if self.rng.random() < self.p_think else ACT


@pytest.fixture(scope="session")
def scenarios_dir() -> Path:
    return SCENARIOS


def save_random_checkpoint(scn: Any, folder: Path, variant: str = "full") -> tuple[Path, Path]:
    """A (random) checkpoint whose observation is ``scn``'s nominal world of ``variant``: what
    training would write, without training. Returns ``(policy.pt, policy.json)``."""
    import torch

    from rarrl_des.rl.checkpoint import CheckpointMeta, save_checkpoint
    from rarrl_des.rl.env import make_env
    from rarrl_des.rl.networks import OrchestrationPolicy
    from rarrl_des.rl.rollout import env_history_spec
    from rarrl_des.scenario import condition_scenarios

    env = make_env(condition_scenarios(scn)[0][1], variant=variant)
    try:
        torch.manual_seed(0)
        policy = OrchestrationPolicy(env.observation_space.shape[0], history=env_history_spec(env),
                                     encoder="pool", actor_hidden=(16,), critic_hidden=(16,))
        meta = CheckpointMeta.for_policy(policy, obs_features=list(env.feature_names),
                                         policy_kind="ppo", scenario_hash=scn.world_hash())
        return save_checkpoint(folder / "policy.pt", policy, meta)
    finally:
        env.close()
