"""The world: robots running the decision loop of DESIGN.md 3.1 in one SimPy environment.

Each robot is a SimPy process::

    while not done:
        ctx = observe()
        a = decider.decide(ctx)            # an action index, or an Event the adapter answers
        if a is THINK: for role in roles: yield from llm.call(role, max_tokens(level))
        yield robot.execute(task.next_action(guidance))
        reward, record

A fleet is several robot processes sharing one ``LLMEndpoint``.
"""

from __future__ import annotations

import math
import weakref
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import simpy

from .budget import Budget
from .endpoint import LLMEndpoint
from .reasoning import (
    ACT,
    ACTION_NAMES,
    LEVEL_MAX_TOKENS,
    N_ACTIONS,
    PLANNER,
    ROLE_SETS,
    Guidance,
    ReasoningParams,
    decode_action,
)
from .records import EpisodeRecord, StepRecord
from .rng import EpisodeStreams, SeedKey
from .robot import ACTION_KINDS, ActionDurations
from .tasks import TASKS, Task

PAIR_DIM = 5  # history pair: think, planner called, verifier called, level 2, action failed

#: One-hot of the last action kind, by kind index (-1: no action yet, all zeros).
_KIND_ONE_HOT = {k: tuple(float(i == k) for i in range(len(ACTION_KINDS)))
                 for k in range(-1, len(ACTION_KINDS))}
#: ``decode_action`` of every action index, and the history pair of every (action, failed).
_DECODED = tuple(decode_action(a) for a in range(N_ACTIONS))
_PAIRS = tuple(
    tuple((1.0, float(r != 1), float(r != 0), float(lv == 2), float(f)) if think
          else (0.0, 0.0, 0.0, 0.0, float(f)) for f in (False, True))
    for think, r, lv in _DECODED
)


@dataclass(frozen=True)
class RewardParams:
    """``r = success * [task done] - lam * dt / t_ref - mu * [failed] - lam_tok * tok / B``."""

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
    latency_ref_s: float = 0.82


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
        return names

    def history_slice(self) -> tuple[int, int, int] | None:
        """``(offset, k, pair_dim)`` of the history pairs in the observation, if any."""
        if not self.observation.include_history:
            return None
        names = self.feature_names()
        return names.index("h0_think"), self.observation.history_k, PAIR_DIM


def think_limits(cfg: WorldConfig, endpoint: Any) -> tuple[tuple[float, ...], tuple[bool, ...],
                                                            tuple[float, ...]]:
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


_LIMITS: dict[int, tuple] = {}


class DecisionContext:
    """What a decider may look at: observable state only (no latent difficulty, no truth)."""

    __slots__ = (
        "robot", "step", "horizon", "now", "deadline_s", "stage", "stage_name", "last_kind",
        "last_failed", "last_thought", "recent_fail_rate", "repeated", "guidance_active",
        "plan_steps_left", "plan_horizon", "budget_left", "feasible", "_agent",
    )

    def obs(self) -> np.ndarray:
        """The observation vector (float32), computed on demand."""
        return self._agent().observation()

    def action_mask(self) -> np.ndarray:
        return np.array(self.feasible, dtype=bool)


class RobotAgent:
    """One robot: its task, budget, guidance and decision loop."""

    def __init__(
        self,
        env: simpy.Environment,
        cfg: WorldConfig,
        streams: EpisodeStreams,
        endpoint: Any,
        decider: Any,
        robot_id: int = 0,
        record_steps: bool = False,
        limits: tuple[tuple[float, ...], tuple[bool, ...], tuple[float, ...]] | None = None,
    ) -> None:
        self.env = env
        self.cfg = cfg
        self.streams = streams
        self.endpoint = endpoint
        self.decider = decider
        self.robot_id = robot_id
        lo, hi = cfg.difficulty
        self.difficulty = lo + (hi - lo) * streams.layout.random()
        blo, bhi = cfg.budget_tokens
        self.budget = Budget(blo + (bhi - blo) * streams.layout.random())
        self.task: Task = TASKS[cfg.task_kind](streams.layout, self.difficulty, **cfg.task_params)
        self.guidance = Guidance()
        self.rec = EpisodeRecord(robot=robot_id, difficulty=self.difficulty,
                                 budget_total=self.budget.total)
        self.steps: list[StepRecord] | None = [] if record_steps else None
        k = cfg.observation.history_k
        self.history: deque[tuple[float, float, float, float, float]] = deque(
            [(0.0,) * PAIR_DIM] * k, maxlen=k)
        self.recent_fail: deque[int] = deque([0] * k, maxlen=k)
        self.n_recent_fail = 0  # sum(recent_fail), kept up to date by the decision loop
        self.recent_latency: deque[tuple[float, float]] = deque(maxlen=k)
        self.last_kind = -1
        self.last_arg = -1
        self.last_failed = False
        self.last_thought = False
        self.repeated = False
        self.step_index = 0
        # Worst-case token cost of each THINK action (constant for the episode), and which
        # actions the config allows; ``_limits[a]``: the cost, or inf where ``a`` is not allowed.
        # (``limits``: what ``think_limits(cfg, endpoint)`` returned, shared by a fleet.)
        wc, allowed, self._limits = limits if limits is not None else think_limits(cfg, endpoint)
        self.worst_case, self.allowed = list(wc), list(allowed)
        self.ctx = DecisionContext()
        # A weak reference: no agent <-> context cycle, so a finished episode is freed by
        # reference counting instead of waiting for the cyclic garbage collector.
        self.ctx._agent = weakref.ref(self)
        self.ctx.robot = robot_id
        self.ctx.horizon = cfg.horizon
        self.ctx.deadline_s = cfg.deadline_s
        self.ctx.plan_horizon = cfg.reasoning.plan_horizon
        self.shock_time = math.nan
        self.finished = env.event()
        self.last_info: dict[str, float] = {}

    # -- observation ---------------------------------------------------------------------

    def _time_used(self) -> float:
        f = self.step_index / self.cfg.horizon
        if self.cfg.deadline_s:
            f = max(f, self.env.now / self.cfg.deadline_s)
        return min(1.0, f)

    def observation(self) -> np.ndarray:
        cfg = self.cfg
        ospec = cfg.observation
        f = self.task.features()
        f += _KIND_ONE_HOT[self.last_kind]
        g = self.guidance
        f += (float(self.last_failed), float(self.last_thought),
              float(g.plan_steps_left > 0 or g.verify_strength > 0.0),  # g.active
              g.plan_steps_left / max(1, cfg.reasoning.plan_horizon))
        if ospec.include_budget:
            b = self.budget
            f += ((b.remaining + b.reserved) / b.total, self._time_used())  # b.fraction_left
        if ospec.include_history:
            f.append(self.n_recent_fail / len(self.recent_fail))
            for pair in self.history:
                f += pair
        if ospec.include_latency:
            if self.recent_latency:
                n = len(self.recent_latency)
                lat = sum(x[0] for x in self.recent_latency) / n
                wait = sum(x[1] for x in self.recent_latency) / n
            else:
                lat = wait = 0.0
            ref = cfg.observation.latency_ref_s
            f += [min(lat / ref, 10.0) / 10.0, min(wait / ref, 10.0) / 10.0]
        return np.asarray(f, dtype=np.float32)

    def _fill_context(self) -> DecisionContext:
        c = self.ctx
        c.step = self.step_index
        c.now = self.env.now
        c.stage = self.task.stage
        c.stage_name = self.task.STAGES[self.task.stage]
        c.last_kind = self.last_kind
        c.last_failed = self.last_failed
        c.last_thought = self.last_thought
        c.recent_fail_rate = self.n_recent_fail / len(self.recent_fail)
        c.repeated = self.repeated
        g = self.guidance
        c.guidance_active = g.plan_steps_left > 0 or g.verify_strength > 0.0  # g.active
        c.plan_steps_left = g.plan_steps_left
        b = self.budget
        remaining = b.remaining
        c.budget_left = (remaining + b.reserved) / b.total  # b.fraction_left
        # ``allowed[a] and worst_case[a] <= remaining`` for each THINK (N_ACTIONS == 7).
        _, l1, l2, l3, l4, l5, l6 = self._limits
        c.feasible = [True, l1 <= remaining, l2 <= remaining, l3 <= remaining,
                      l4 <= remaining, l5 <= remaining, l6 <= remaining]
        return c

    # -- the decision loop ---------------------------------------------------------------

    def uncertainty(self) -> float:
        """u(s) in [0, 1]: the stage's uncertainty, raised by recent failures (noisy-or).

        ``u = 1 - (1 - u_stage) * (1 - blend * recent_failure_rate)``: routine stages become
        uncertain when things keep failing (a cluttered scene), uncertain ones stay so.
        """
        b = self.cfg.reasoning.uncertainty_blend
        fail_rate = self.n_recent_fail / len(self.recent_fail)
        return 1.0 - (1.0 - self.task.stage_uncertainty()) * (1.0 - b * fail_rate)

    def run(self):
        env = self.env
        cfg = self.cfg
        rec = self.rec
        rw = cfg.reward
        neg_lam, t_ref, r_success, r_mu, lam_tok = -rw.lam, rw.t_ref_s, rw.success, rw.mu, rw.lam_tokens
        rp = cfg.reasoning
        blend = rp.uncertainty_blend
        task = self.task
        guidance = self.guidance
        endpoint = self.endpoint
        budget = self.budget
        recent_fail = self.recent_fail
        k = len(recent_fail)
        history = self.history
        outcomes = self.streams.outcomes
        durations = self.streams.durations
        sample_duration = cfg.durations.sample
        deadline = cfg.deadline_s
        horizon = cfg.horizon
        priority = self.robot_id if cfg.priority_by_robot else 0
        tracing = self.steps is not None
        while True:
            t0 = env.now
            ctx = self._fill_context()
            a = self.decider.decide(ctx)
            if isinstance(a, simpy.Event):
                a = yield a  # an external agent (the step-level adapter) answers
            a = int(a)
            if a != ACT and not ctx.feasible[a]:
                rec.downgraded += 1
                a = ACT
            think, role_set, level = _DECODED[a]
            step_tokens = 0
            llm_time = 0.0
            calls = [] if tracing else None
            before_shock = math.isnan(self.shock_time) or t0 < self.shock_time
            if think:
                rec.ri += 1
                if before_shock:
                    rec.ri_before_shock += 1
                else:
                    rec.ri_after_shock += 1
                reserved = self.worst_case[a]
                budget.reserve(reserved)
                max_tokens = LEVEL_MAX_TOKENS[level]
                for role in ROLE_SETS[role_set]:
                    res = yield from endpoint.call(role, max_tokens, priority)
                    rec.n_calls += 1
                    step_tokens += res.tokens
                    llm_time += res.latency_s
                    rec.llm_wait_s += res.wait_s
                    self.recent_latency.append((res.latency_s, res.wait_s))
                    if calls is not None:
                        calls.append((role, res.t_request, res.wait_s, res.latency_s, res.ok))
                    if not res.ok:
                        rec.n_failed_calls += 1
                        continue  # a failed call gives no guidance; the robot goes on
                    strength = rp.strength(role, level)
                    if role == PLANNER:
                        guidance.set_plan(strength, rp.plan_horizon)
                        rec.ri_planner += 1
                    else:
                        guidance.verify_strength = strength
                        rec.ri_verifier += 1
                budget.settle(reserved, step_tokens)
                rec.tokens += step_tokens
                rec.llm_time_s += llm_time
            # Execute one action of the fixed executor under the current guidance.
            t_exec = env.now
            # u(s): see ``uncertainty``.
            u = 1.0 - (1.0 - task.stage_uncertainty()) * (1.0 - blend * (self.n_recent_fail / k))
            stage_name = task.STAGES[task.stage] if tracing else ""
            kind, arg, failed = task.step(guidance, u, outcomes)
            duration = sample_duration(kind, durations)
            if duration > 0:
                yield env.timeout(duration)
            guidance.after_step()
            self.step_index += 1
            rec.steps = self.step_index
            if before_shock:
                rec.steps_before_shock += 1
            else:
                rec.steps_after_shock += 1
            now = env.now
            dt = now - t0
            late = deadline is not None and now > deadline
            success = task.done and task.success and not late
            reward = neg_lam * dt / t_ref
            if success:
                reward += r_success
            if failed:
                reward -= r_mu
                rec.failures += 1
            if lam_tok:
                reward -= lam_tok * step_tokens / budget.total
            rec.return_ += reward
            self.repeated = kind == self.last_kind and arg == self.last_arg
            self.last_kind, self.last_arg, self.last_failed = kind, arg, failed
            self.last_thought = think
            self.n_recent_fail += failed - recent_fail[0]  # the entry about to drop out
            recent_fail.append(1 if failed else 0)
            history.append(_PAIRS[a][failed])
            if tracing:
                self.steps.append(StepRecord(
                    robot=self.robot_id, step=self.step_index, t_start=t0, t_end=now,
                    action=ACTION_NAMES[a], executed=f"{ACTION_KINDS[kind]}({arg})",
                    failed=failed, stage=stage_name, u=u, tokens=step_tokens, reward=reward,
                    budget_left=budget.remaining, calls=calls, exec_start=t_exec))
            self.last_info = {"dt": dt, "tokens": float(step_tokens), "llm_time_s": llm_time,
                              "reward": reward, "failed": float(failed), "think": float(think)}
            if task.done or late or self.step_index >= horizon:
                rec.terminated = task.done and not late
                rec.truncated = not rec.terminated
                rec.deadline_hit = late
                rec.success = success
                break
        rec.time_s = env.now
        rec.progress = task.progress
        rec.budget_left = budget.remaining + budget.reserved
        rec.shock_time_s = self.shock_time
        self.finished.succeed()

    def shock_process(self, spec: ShockSpec):
        lo, hi = spec.window_s
        t = lo + (hi - lo) * self.streams.shocks.random()
        yield self.env.timeout(t)
        if not self.finished.triggered:
            self.budget.shock(self.env.now, spec.fraction)
            if math.isnan(self.shock_time):
                self.shock_time = self.env.now


class World:
    """One episode: a SimPy environment, an endpoint, and ``cfg.robots`` robots."""

    def __init__(
        self,
        cfg: WorldConfig,
        seed: np.random.SeedSequence | SeedKey,
        deciders: list[Any],
        record_steps: bool = False,
    ) -> None:
        if len(deciders) != cfg.robots:
            raise ValueError(f"need {cfg.robots} deciders, got {len(deciders)}")
        self.cfg = cfg
        self.env = simpy.Environment()
        # Robot i draws from child i of the episode's seed sequence; the endpoint from its own.
        # (``from_key``: the same streams as ``from_seed(SeedSequence(entropy, spawn_key=...))``,
        # each built only when first drawn from.)
        key = tuple(seed.spawn_key)
        self.endpoint_streams = EpisodeStreams.from_key(seed.entropy, key + (2**31 - 1,))
        self.endpoint = cfg.make_endpoint(self.env, self.endpoint_streams)
        limits = think_limits(cfg, self.endpoint)
        self.agents = [
            RobotAgent(self.env, cfg, EpisodeStreams.from_key(seed.entropy, key + (i,)),
                       self.endpoint, deciders[i], robot_id=i, record_steps=record_steps,
                       limits=limits)
            for i in range(cfg.robots)
        ]
        self.done = simpy.AllOf(self.env, [ag.finished for ag in self.agents])
        for ag in self.agents:
            self.env.process(ag.run())
            for spec in cfg.shocks:
                self.env.process(ag.shock_process(spec))

    def run(self) -> list[EpisodeRecord]:
        """Run to the end of the episode (every robot finished)."""
        self.env.run(until=self.done)
        return self.finish_records()

    def finish_records(self) -> list[EpisodeRecord]:
        """The robots' records with the episode's fleet-level figures filled in."""
        recs = [ag.rec for ag in self.agents]
        ep = self.endpoint
        stats = ep.stats
        util = ep.utilization()
        p50 = stats.wait_quantile(0.5) if stats.n_calls else math.nan
        p95 = stats.wait_quantile(0.95) if stats.n_calls else math.nan
        for rec in recs:
            rec.fleet_robots = len(recs)
            rec.makespan_s = self.env.now
            rec.endpoint_utilization = util
            rec.wait_p50_s = p50
            rec.wait_p95_s = p95
        return recs
