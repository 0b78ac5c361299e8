"""One robot: its decision loop (DESIGN.md 3.1) and what a decider may observe.

Each robot is a SimPy process::

    while not done:
        ctx = observe()
        a = decider.decide(ctx)            # an action index, or an Event an external agent
                                           # answers (sim.driver)
        if a is THINK: for role in roles: yield from llm.call(role, max_tokens(level))
        yield robot.execute(task.next_action(guidance))
        reward, record

``RobotAgent.run`` is that loop: decide, ``_think`` (the LLM calls and the guidance they
leave), execute (one executor action: its outcome, then its duration; four lines, inline)
and ``_complete_step`` (reward, history, records). It is the simulation's hot path: the
order of its SimPy events and random draws is the model (golden tests hold it fixed), and
per-episode lookups stay in locals of ``run``.
"""

from __future__ import annotations

import math
import weakref
from collections import deque
from typing import Any

import numpy as np
import simpy

from .actions import (
    ACT,
    ACTION_NAMES,
    LEVEL_MAX_TOKENS,
    N_ACTIONS,
    PLANNER,
    ROLE_SETS,
    decode_action,
)
from .budget import Budget
from .config import PAIR_DIM, Limits, ShockSpec, WorldConfig, think_limits
from .reasoning import Guidance
from .records import EpisodeRecord, StepRecord
from .rng import EpisodeStreams
from .robot import ACTION_KINDS
from .tasks import TASKS, Task

#: Queue length at which the ``llm_queue`` feature saturates at 1.
QUEUE_REF = 10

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

    def obs_values(self) -> list[float]:
        """``obs()`` as Python floats (before the float32 conversion): many rows become one
        array in one call (``np.array(rows, dtype=np.float32)``, the same values)."""
        return self._agent().observation_values()

    def observed_latency(self) -> float:
        """The robot's recent mean call latency (its last ``history_k`` calls) over
        ``observation.latency_ref_s``, 0 before its first call: the ``recent_llm_latency``
        feature x 10 without its cap, whether or not the observation holds it."""
        agent = self._agent()
        recent = agent.recent_latency
        if not recent:
            return 0.0
        return sum(x[0] for x in recent) / len(recent) / agent.cfg.observation.latency_ref_s

    def action_mask(self) -> np.ndarray:
        return np.array(self.feasible, dtype=bool)

    def policy_stream(self) -> Any:
        """The episode's reserved ``policy`` stream: a sampling decider's draws, the same for
        every policy on the same episode (common random numbers)."""
        return self._agent().streams.policy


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
        limits: Limits | None = None,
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
        #: Set to a list to log ``(level, CallResult)`` of every LLM call (request records).
        self.requests: list[tuple[int, Any]] | None = None
        self.priority = robot_id if cfg.priority_by_robot else 0  # of its LLM calls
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
        """The observation vector (float32; docs/model.md lists its features)."""
        return np.asarray(self.observation_values(), dtype=np.float32)

    def observation_values(self) -> list[float]:
        """The observation's features as Python floats, in order."""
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
        if ospec.include_load:
            # Requests waiting for a slot (saturating: 10 or more read 1), and the time left
            # before the deadline (without one, the steps left before the horizon).
            f += [min(self.endpoint.queue_length, QUEUE_REF) / QUEUE_REF,
                  1.0 - self._time_used()]
        if ospec.latency_inflation is not None:  # (x10 saturates at 1, as the latencies)
            f.append(min(ospec.latency_inflation, 10.0) / 10.0)
        return f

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

    def uncertainty(self) -> float:
        """u(s) in [0, 1]: the stage's uncertainty, raised by recent failures (noisy-or).

        ``u = 1 - (1 - u_stage) * (1 - blend * recent_failure_rate)``: routine stages become
        uncertain when things keep failing (a cluttered scene), uncertain ones stay so.
        """
        b = self.cfg.reasoning.uncertainty_blend
        fail_rate = self.n_recent_fail / len(self.recent_fail)
        return 1.0 - (1.0 - self.task.stage_uncertainty()) * (1.0 - b * fail_rate)

    # -- the decision loop ---------------------------------------------------------------

    def run(self):
        """The robot's SimPy process: one decision step per iteration until the episode ends."""
        env, task, guidance = self.env, self.task, self.guidance
        outcomes, durations = self.streams.outcomes, self.streams.durations
        sample_duration = self.cfg.durations.sample
        tracing = self.steps is not None
        while True:
            t0 = env.now
            ctx = self._fill_context()
            a = self.decider.decide(ctx)
            if isinstance(a, simpy.Event):
                a = yield a  # an external agent answers (sim.driver)
            a = int(a)
            if a != ACT and not ctx.feasible[a]:
                self.rec.downgraded += 1
                a = ACT
            before_shock = math.isnan(self.shock_time) or t0 < self.shock_time
            calls: list | None = [] if tracing else None
            if a != ACT:
                tokens, llm_time = yield from self._think(a, before_shock, calls)
            else:
                tokens, llm_time = 0, 0.0
            # Execute one action of the fixed executor under the guidance in force (its
            # outcome drawn first, then its duration).
            t_exec = env.now
            u = self.uncertainty()
            stage_name = task.STAGES[task.stage] if tracing else ""
            kind, arg, failed = task.step(guidance, u, outcomes)
            duration = sample_duration(kind, durations)
            if duration > 0:
                yield env.timeout(duration)
            if self._complete_step(a, kind, arg, failed, before_shock, t0, t_exec, u, stage_name,
                                   tokens, llm_time, calls):
                break
        self._finish_episode()

    def _think(self, a: int, before_shock: bool, calls: list | None):
        """THINK ``a``: call its roles in order (a SimPy sub-process); ``(tokens, llm time)``.

        The worst case is reserved from the budget first and settled to what was spent. Each
        successful call leaves its guidance; a failed one leaves none and the robot goes on.
        """
        rec, budget, guidance, rp = self.rec, self.budget, self.guidance, self.cfg.reasoning
        _, role_set, level = _DECODED[a]
        rec.ri += 1
        if before_shock:
            rec.ri_before_shock += 1
        else:
            rec.ri_after_shock += 1
        reserved = self.worst_case[a]
        budget.reserve(reserved)
        max_tokens = LEVEL_MAX_TOKENS[level]
        tokens = 0
        llm_time = 0.0
        for role in ROLE_SETS[role_set]:
            res = yield from self.endpoint.call(role, max_tokens, self.priority)
            rec.n_calls += 1
            tokens += res.tokens
            llm_time += res.latency_s
            rec.llm_wait_s += res.wait_s
            self.recent_latency.append((res.latency_s, res.wait_s))
            if calls is not None:
                calls.append((role, res.t_request, res.wait_s, res.latency_s, res.ok))
            if self.requests is not None:
                self.requests.append((level, res))
            if not res.ok:
                rec.n_failed_calls += 1
                continue
            strength = rp.strength(role, level)
            if role == PLANNER:
                guidance.set_plan(strength, rp.plan_horizon)
                rec.ri_planner += 1
            else:
                guidance.verify_strength = strength
                rec.ri_verifier += 1
        budget.settle(reserved, tokens)
        rec.tokens += tokens
        rec.llm_time_s += llm_time
        return tokens, llm_time

    def _complete_step(self, a: int, kind: int, arg: int, failed: bool, before_shock: bool,
                       t0: float, t_exec: float, u: float, stage_name: str, tokens: int,
                       llm_time: float, calls: list | None) -> bool:
        """The step's reward, history and records (DESIGN.md 3.7); whether the episode ends."""
        rec, cfg, task = self.rec, self.cfg, self.task
        rw = cfg.reward
        self.guidance.after_step()
        step = self.step_index = self.step_index + 1
        rec.steps = step
        if before_shock:
            rec.steps_before_shock += 1
        else:
            rec.steps_after_shock += 1
        now = self.env.now
        dt = now - t0
        deadline = cfg.deadline_s
        late = deadline is not None and now > deadline
        done = task.done
        success = done and task.success and not late
        reward = -rw.lam * dt / rw.t_ref_s
        if success:
            reward += rw.success
        if failed:
            reward -= rw.mu
            rec.failures += 1
        if rw.lam_tokens:
            reward -= rw.lam_tokens * tokens / self.budget.total
        rec.return_ += reward
        self.repeated = kind == self.last_kind and arg == self.last_arg
        self.last_kind, self.last_arg, self.last_failed = kind, arg, failed
        self.last_thought = think = a != ACT
        recent_fail = self.recent_fail
        self.n_recent_fail += failed - recent_fail[0]  # the entry about to drop out
        recent_fail.append(1 if failed else 0)
        self.history.append(_PAIRS[a][failed])
        if calls is not None:
            self.steps.append(StepRecord(  # type: ignore[union-attr]
                robot=self.robot_id, step=step, t_start=t0, t_end=now,
                action=ACTION_NAMES[a], executed=f"{ACTION_KINDS[kind]}({arg})",
                failed=failed, stage=stage_name, u=u, tokens=tokens, reward=reward,
                budget_left=self.budget.remaining, calls=calls, exec_start=t_exec))
        self.last_info = {"dt": dt, "tokens": float(tokens), "llm_time_s": llm_time,
                          "reward": reward, "failed": float(failed), "think": float(think)}
        if done or late or step >= cfg.horizon:
            rec.terminated = done and not late
            rec.truncated = not rec.terminated
            rec.deadline_hit = late
            rec.success = success
            return True
        return False

    def _finish_episode(self) -> None:
        rec, budget = self.rec, self.budget
        rec.time_s = self.env.now
        rec.progress = self.task.progress
        rec.budget_left = budget.remaining + budget.reserved
        rec.shock_time_s = self.shock_time
        self.finished.succeed()

    def shock_process(self, spec: ShockSpec):
        """A SimPy process: cut the remaining budget once, at a time drawn in the window."""
        lo, hi = spec.window_s
        t = lo + (hi - lo) * self.streams.shocks.random()
        yield self.env.timeout(t)
        if not self.finished.triggered:
            self.budget.shock(self.env.now, spec.fraction)
            if math.isnan(self.shock_time):
                self.shock_time = self.env.now
