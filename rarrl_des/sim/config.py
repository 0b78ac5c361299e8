"""What one episode is made of: the validated configuration a ``World`` is built from.

``scenario`` builds a ``WorldConfig`` from a YAML file; everything here is plain, frozen data
(the endpoint factory aside), already checked. ``think_limits`` turns a config and its
endpoint into each action's worst-case token cost, the basis of the feasibility mask.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import simpy

from .actions import ACT, LEVEL_MAX_TOKENS, N_ACTIONS, ROLE_SETS, decode_action
from .endpoint import LLMEndpoint
from .latency import PAPER_MEAN_S
from .reasoning import ReasoningParams
from .rng import EpisodeStreams
from .robot import ACTION_KINDS, ActionDurations
from .tasks import TASKS, Task

PAIR_DIM = 5  # history pair: think, planner called, verifier called, level 2, action failed

#: ``think_limits``' answer: (worst-case tokens, allowed, feasibility limit) of each action.
Limits = tuple[tuple[float, ...], tuple[bool, ...], tuple[float, ...]]


@dataclass(frozen=True)
class RewardParams:
    """The reward of a decision step, ``r = success * [task done] - lam * dt / t_ref_s -
    mu * [failed] - lam_tokens * tokens / B``: ``dt`` the step's wall-clock time, ``tokens``
    what it spent, ``B`` the episode's budget before any shock (docs/model.md, section 10)."""

    success: float = 1.0
    lam: float = 1.0
    mu: float = 0.5
    t_ref_s: float = 60.0
    lam_tokens: float = 0.0


@dataclass(frozen=True)
class ShockSpec:
    """Cut the remaining budget by ``fraction`` at a time drawn uniformly in ``window_s``."""

    fraction: float = 0.5
    window_s: tuple[float, float] = (5.0, 20.0)


@dataclass(frozen=True)
class ObservationSpec:
    """Which feature groups the observation vector holds (ablations drop some)."""

    history_k: int = 5
    include_budget: bool = True
    include_history: bool = True
    include_latency: bool = False
    latency_ref_s: float = PAPER_MEAN_S  # the observed latencies' reference (s)
    include_load: bool = False  # the endpoint's queue and the time left
    #: the world's true latency inflation, observed from step 0 (``latency_inflation``,
    #: appended last; the ``privileged`` variant); None: not observed
    latency_inflation: float | None = None


@dataclass(frozen=True)
class WorldConfig:
    """Everything one episode needs, already validated (built by ``scenario.py``)."""

    task_kind: str
    task_params: dict[str, Any]
    horizon: int
    deadline_s: float | None
    difficulty: tuple[float, float]  # latent difficulty ~ U[low, high]
    durations: ActionDurations
    reasoning: ReasoningParams
    reward: RewardParams
    budget_tokens: tuple[float, float]  # per-episode budget ~ U[low, high] (equal: fixed)
    shocks: tuple[ShockSpec, ...]
    make_endpoint: Callable[[simpy.Environment, EpisodeStreams], Any]
    allowed_actions: tuple[int, ...] = tuple(range(N_ACTIONS))
    observation: ObservationSpec = field(default_factory=ObservationSpec)
    robots: int = 1
    priority_by_robot: bool = False

    def feature_names(self) -> list[str]:
        """Names of the observation vector's entries, in order."""
        task_cls: type[Task] = TASKS[self.task_kind]
        names = list(task_cls.FEATURES)
        names += [f"last_{k}" for k in ACTION_KINDS]
        names += ["last_failed", "last_thought", "guidance_active", "plan_steps_left"]
        if self.observation.include_budget:
            names += ["budget_left", "time_used"]
        if self.observation.include_history:
            names += ["recent_fail_rate"]
            for i in range(self.observation.history_k):
                names += [f"h{i}_{n}" for n in ("think", "planner", "verifier", "level2", "failed")]
        if self.observation.include_latency:
            names += ["recent_llm_latency", "recent_llm_wait"]
        if self.observation.include_load:
            names += ["llm_queue", "time_left"]
        if self.observation.latency_inflation is not None:
            names += ["latency_inflation"]
        return names

    def history_slice(self) -> tuple[int, int, int] | None:
        """``(offset, k, pair_dim)`` of the history pairs in the observation, if any."""
        if not self.observation.include_history:
            return None
        names = self.feature_names()
        return names.index("h0_think"), self.observation.history_k, PAIR_DIM


def think_limits(cfg: WorldConfig, endpoint: Any) -> Limits:
    """``(worst_case, allowed, limits)`` of the 7 actions for a robot on ``endpoint``.

    ``worst_case[a]``: most tokens THINK ``a`` can spend (retries included: see
    ``LLMEndpoint.worst_case_tokens``; 0 for ACT). ``allowed[a]``: the config allows ``a``
    (ACT always). ``limits[a]``: ``worst_case[a]`` where allowed, else inf, so that
    ``limits[a] <= remaining`` is the feasibility of ``a``. The same for every robot of a
    world: ``World`` computes it once.
    """
    # Cached per config: the endpoints ``cfg.make_endpoint`` builds share its token model
    # and faults, all that ``LLMEndpoint.worst_case_tokens`` reads.
    cacheable = type(endpoint) is LLMEndpoint
    key = id(cfg)
    hit = _LIMITS.get(key) if cacheable else None
    if (hit is not None and hit[0] is cfg and hit[1] is endpoint.tokens
            and hit[2] is endpoint.faults):
        return hit[3]
    worst_case = [0.0] * N_ACTIONS
    for a in range(1, N_ACTIONS):
        _, r, lv = decode_action(a)
        mt = LEVEL_MAX_TOKENS[lv]
        worst_case[a] = float(sum(endpoint.worst_case_tokens(role, mt) for role in ROLE_SETS[r]))
    allowed = [a in cfg.allowed_actions for a in range(N_ACTIONS)]
    allowed[ACT] = True
    limits = tuple(w if ok else math.inf for w, ok in zip(worst_case, allowed, strict=True))
    out = (tuple(worst_case), tuple(allowed), limits)
    if cacheable:
        if len(_LIMITS) >= 64:
            _LIMITS.clear()
        # The entry holds cfg itself, so its id cannot be reused while the entry exists.
        _LIMITS[key] = (cfg, endpoint.tokens, endpoint.faults, out)
    return out


_LIMITS: dict[int, tuple[WorldConfig, Any, Any, Limits]] = {}
