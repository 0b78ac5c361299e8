"""What an episode leaves behind: one record per robot, and optionally its event log and its
LLM requests."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any


@dataclass(slots=True)
class EpisodeRecord:
    """Outcome and resource use of one robot's episode (one row of ``episodes.parquet``)."""

    robot: int = 0
    success: bool = False
    terminated: bool = False  # the task ended (successfully or not)
    truncated: bool = False  # horizon or deadline reached first
    deadline_hit: bool = False
    steps: int = 0
    time_s: float = 0.0
    llm_time_s: float = 0.0  # queue wait + service of every call
    llm_wait_s: float = 0.0  # queue wait alone
    tokens: int = 0
    n_calls: int = 0
    n_failed_calls: int = 0
    ri: int = 0  # reasoning invocations (THINK decisions actually carried out)
    ri_planner: int = 0
    ri_verifier: int = 0
    downgraded: int = 0  # THINK decisions turned into ACT (infeasible under the budget)
    failures: int = 0  # visible action failures
    return_: float = 0.0
    difficulty: float = 1.0
    progress: float = 0.0
    budget_total: float = 0.0
    budget_left: float = 0.0
    shock_time_s: float = math.nan
    steps_before_shock: int = 0
    ri_before_shock: int = 0
    steps_after_shock: int = 0
    ri_after_shock: int = 0
    # Fleet-level figures of the episode (the same in every robot's row; one robot: its own).
    fleet_robots: int = 1
    makespan_s: float = 0.0  # until the last robot finished
    endpoint_utilization: float = 0.0  # busy slot-seconds / (concurrency * makespan)
    wait_p50_s: float = math.nan  # queue wait quantiles over the episode's calls
    wait_p95_s: float = math.nan

    def as_dict(self) -> dict:
        return {name: getattr(self, name) for name in _EPISODE_FIELDS}


#: Field names of ``EpisodeRecord``, in order (``as_dict`` runs once per robot and episode).
_EPISODE_FIELDS = tuple(f.name for f in fields(EpisodeRecord))


@dataclass(slots=True)
class StepRecord:
    """One decision step, for traces and timelines."""

    robot: int
    step: int
    t_start: float
    t_end: float
    action: str  # orchestration action name, e.g. ACT or THINK(planner,2)
    executed: str  # executor action, e.g. navigate(2)
    failed: bool
    stage: str
    u: float
    tokens: int
    reward: float
    budget_left: float
    calls: list[tuple[str, float, float, float, bool]] = field(default_factory=list)
    # each call: (role, t_request, wait_s, latency_s, ok); latency includes the wait
    exec_start: float = 0.0

    def segments(self) -> list[tuple[str, float, float, str]]:
        """``(kind, start, end, label)`` spans: queue (waiting for a slot), think, execute."""
        out = []
        for role, t0, wait, latency, _ok in self.calls:
            if wait > 0:
                out.append(("queue", t0, t0 + wait, role))
            out.append(("think", t0 + wait, t0 + latency, role))
        out.append(("execute", self.exec_start, self.t_end, self.executed))
        return out


#: Columns of a request record (one row of ``requests.parquet`` per LLM call), after the
#: job's ``policy, condition, split, seed, episode``.
REQUEST_COLUMNS = ("robot", "role", "level", "max_tokens", "t_request_s", "wait_s", "service_s",
                   "ttft_s", "latency_s", "prompt_tokens", "completion_tokens", "ok", "error",
                   "attempts", "backoff_s")


def request_rows(robot: int, calls: list[tuple[int, Any]]) -> list[dict[str, Any]]:
    """One robot's logged calls ``(level, CallResult)`` as request records (``REQUEST_COLUMNS``).

    ``ttft_s`` is the time to the first token of the call's last attempt where the latency
    model has one (``token_linear``), else NaN; ``error`` is ``""`` on success.
    """
    return [{"robot": robot, "role": r.role, "level": level, "max_tokens": r.max_tokens,
             "t_request_s": r.t_request, "wait_s": r.wait_s, "service_s": r.service_s,
             "ttft_s": r.ttft_s, "latency_s": r.latency_s, "prompt_tokens": r.prompt_tokens,
             "completion_tokens": r.completion_tokens, "ok": r.ok, "error": r.error or "",
             "attempts": r.attempts, "backoff_s": r.backoff_s} for level, r in calls]
