"""One episode's files: its event log as ``trace.csv`` and its ``timeline.png``."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from .._io import atomic_write_text
from . import figures

__all__ = ["TRACE_COLUMNS", "end_reason", "trace_lines", "trace_table", "write_episode"]

#: The step fields of ``trace.csv``, in order (then ``calls``).
TRACE_COLUMNS = ("robot", "step", "t_start", "exec_start", "t_end", "action", "executed",
                 "failed", "stage", "u", "tokens", "reward", "budget_left")


def trace_table(steps: Sequence[Any]) -> pd.DataFrame:
    """One row per step; ``calls`` as ``role:t_request:wait:latency:ok`` joined by ``;``."""
    return pd.DataFrame([
        {**{k: getattr(s, k) for k in TRACE_COLUMNS},
         "calls": ";".join(f"{r}:{t:.4f}:{w:.4f}:{lat:.4f}:{int(ok)}" for r, t, w, lat, ok in s.calls)}
        for s in steps])


def write_episode(out: Path, policy: str, steps: Sequence[Any], success: bool,
                  title: str, *, shock_s: float | None = None,
                  deadline_s: float | None = None) -> tuple[Path, Path]:
    """``out/trace.csv`` (every robot) and ``out/timeline.png`` (robot 0, with the shock and
    the deadline marked); returns both."""
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "trace.csv", trace_table(steps).to_csv(index=False))
    robots = len({s.robot for s in steps})
    figures.plot_timeline({policy: [s for s in steps if s.robot == 0]}, out / "timeline.png",
                          title=title + (f"; robot 0 of {robots}" if robots > 1 else ""),
                          outcomes={policy: success},
                          shock_times={} if shock_s is None else {policy: shock_s},
                          deadline_s=deadline_s)
    return out / "trace.csv", out / "timeline.png"


#: The console trace's columns (``trace_lines``).
HEADER = (f"{'t start-end (s)':>17}  {'step':>4}  {'robot':>5}  {'stage':>16}  {'u':>4}  "
          f"{'decision':<26} {'executed':<14} {'exec':<4}  {'tok':>4}  {'reward':>6}  "
          "LLM calls (role, queue wait, latency, outcome)")


def end_reason(rec: Any) -> str:
    """Why an episode ended: task done, task failed, deadline, or horizon."""
    if rec.success:
        return "task done (success)"
    if rec.deadline_hit:
        return "deadline reached"
    if rec.truncated:
        return "horizon reached (step limit)"
    if rec.terminated:
        return "task failed (a fatal failure)"
    return "stopped"


def _calls(s: Any) -> str:
    """Each call of a step: role, wait, latency, ok / FAILED, and ``retry`` after a failure."""
    out, failed_before = [], set()
    for role, _t, wait, lat, ok in s.calls:
        tag = "ok" if ok else "FAILED"
        if role in failed_before:
            tag = f"retry {tag}"
        if not ok:
            failed_before.add(role)
        out.append(f"{role} wait {wait:.2f}s latency {lat:.2f}s {tag}")
    return "; ".join(out)


def trace_lines(steps: Sequence[Any], records: Sequence[Any],
                deadline_s: float | None = None) -> list[str]:
    """The console trace: a header, one line per step (every LLM call, failed and retried
    ones named), a line where the budget shock falls, and each robot's end and why."""
    shock = next((float(r.shock_time_s) for r in records if r.shock_time_s == r.shock_time_s),
                 None)
    lines, shown = [HEADER], shock is None
    for s in steps:
        if not shown and s.t_start >= shock:
            lines.append(f"{'':>17}  ---- budget shock at t={shock:.2f}s ----")
            shown = True
        calls = _calls(s)
        lines.append(f"{s.t_start:7.2f}-{s.t_end:7.2f}s  {s.step:4d}  {s.robot:5d}  "
                     f"{s.stage:>16}  {s.u:4.2f}  {s.action:<26} {s.executed:<14} "
                     f"{'FAIL' if s.failed else 'ok':<4}  {s.tokens:4d}  {s.reward:+6.3f}"
                     + (f"  {calls}" if calls else ""))
    if not shown:
        lines.append(f"{'':>17}  ---- budget shock at t={shock:.2f}s (after the last step) ----")
    for r in records:
        lines.append(f"robot {r.robot}: {end_reason(r)} after {r.steps} steps, {r.time_s:.2f} s,"
                     f" {r.tokens} tokens, {r.n_calls} LLM calls ({r.n_failed_calls} failed), "
                     f"return {r.return_:+.3f}")
    if deadline_s is not None:
        lines.append(f"deadline: {deadline_s:g} s")
    return lines
