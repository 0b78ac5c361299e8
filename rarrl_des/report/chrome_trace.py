"""One episode as a Chrome trace (``chrome://tracing``, https://ui.perfetto.dev): complete
events (``ph: "X"``, microseconds) on one track per robot (queue, think, execute spans) and
one per endpoint slot (the calls in service).

The slot of a call is not recorded by the simulation; it is reconstructed: calls are placed,
in order of their start of service, on the lowest-numbered slot free at that time (any
schedule within the endpoint's ``concurrency`` is one the FIFO endpoint could have run). A
retried call's span runs from its first service to its answer (backoff included). Other
tenants' requests (``llm.background``) are not in the event log and get no track.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .._io import atomic_write_text, check_replaceable_file
from ..errors import UserError

__all__ = ["check_trace_path", "chrome_trace", "is_our_trace", "write_chrome_trace"]

_ROBOTS_PID, _ENDPOINT_PID = 1, 2

#: ``otherData.generator`` of a trace this tool wrote: the only file ``--overwrite`` replaces.
GENERATOR = "rarrl-des"
_US = 1e6


def _x(name: str, cat: str, start: float, end: float, pid: int, tid: int,
       args: dict[str, Any] | None = None) -> dict[str, Any]:
    return {"name": name, "cat": cat, "ph": "X", "ts": round(start * _US, 3),
            "dur": round(max(end - start, 0.0) * _US, 3), "pid": pid, "tid": tid,
            "args": args or {}}


def _meta(pid: int, tid: int | None, name: str) -> dict[str, Any]:
    if tid is None:
        return {"name": "process_name", "ph": "M", "pid": pid, "args": {"name": name}}
    return {"name": "thread_name", "ph": "M", "pid": pid, "tid": tid, "args": {"name": name}}


def chrome_trace(steps: list[Any], concurrency: int) -> dict[str, Any]:
    """The trace document of an episode's recorded steps (``sim.records.StepRecord``)."""
    events: list[dict[str, Any]] = [_meta(_ROBOTS_PID, None, "robots"),
                                    _meta(_ENDPOINT_PID, None, "LLM endpoint")]
    robots = sorted({s.robot for s in steps})
    events += [_meta(_ROBOTS_PID, r, f"robot {r}") for r in robots]
    calls = []
    for s in steps:
        for kind, start, end, label in s.segments():
            events.append(_x(label, kind, start, end, _ROBOTS_PID, s.robot,
                             {"step": s.step, "action": s.action}))
        for role, t0, wait, latency, ok in s.calls:
            calls.append((t0 + wait, t0 + latency, role, s.robot, ok))
    free_at = [0.0] * max(int(concurrency), 1)
    for start, end, role, robot, ok in sorted(calls):
        slot = next((i for i, t in enumerate(free_at) if t <= start + 1e-9),
                    min(range(len(free_at)), key=free_at.__getitem__))
        free_at[slot] = end
        events.append(_x(f"{role} (robot {robot})", "service", start, end, _ENDPOINT_PID, slot,
                         {"robot": robot, "ok": ok}))
    events += [_meta(_ENDPOINT_PID, i, f"slot {i}") for i in range(len(free_at))]
    return {"traceEvents": events, "displayTimeUnit": "ms", "otherData": {"generator": GENERATOR}}


def is_our_trace(path: Path) -> bool:
    """Whether ``path`` holds a Chrome trace this tool wrote (``otherData.generator``)."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return False
    other = doc.get("otherData") if isinstance(doc, dict) else None
    return isinstance(other, dict) and other.get("generator") == GENERATOR


def check_trace_path(path: Path, overwrite: bool = False) -> None:
    """One line (``UserError``) for a trace path that may not be written, before any work: a
    folder, a file inside a folder of ours (a run's ``run.json``), an existing file without
    ``overwrite``, or one with it that is not a trace this tool wrote."""
    if Path(path).is_dir():
        raise UserError(f"{path}: --chrome-trace names a folder; give a file name")
    check_replaceable_file(path, overwrite, "Chrome trace", ours=is_our_trace)


def write_chrome_trace(path: Path, steps: list[Any], concurrency: int,
                       overwrite: bool = False) -> Path:
    """Write ``chrome_trace(steps, concurrency)`` as JSON (atomically; one-line errors)."""
    path = Path(path)
    check_trace_path(path, overwrite)
    try:
        return atomic_write_text(path, json.dumps(chrome_trace(steps, concurrency)))
    except OSError as e:
        raise UserError(f"{path}: cannot write the trace ({e.strerror or e})") from None
