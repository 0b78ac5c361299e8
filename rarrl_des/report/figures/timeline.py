"""The timeline: a Gantt chart of recorded episodes (steps with ``segments()``), one row each."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from .style import is_nan, new_figure, save

__all__ = ["SPAN_COLORS", "plot_timeline"]

#: Timeline span colours by kind (``StepRecord.segments``), thinking split by role.
SPAN_COLORS: dict[str, str] = {
    "execute": "#9ecae1",
    "queue": "#fdae6b",
    "think": "#d62728",
    "think:planner": "#d62728",
    "think:verifier": "#6a3d9a",
}
_SPAN_NAMES = {
    "execute": "executing an action",
    "queue": "waiting in the LLM queue",
    "think": "thinking (LLM call)",
    "think:planner": "thinking: planner",
    "think:verifier": "thinking: verifier",
}
_HEIGHT = 0.6


def plot_timeline(
    steps_by_policy: Mapping[str, Sequence[Any]],
    path: str | os.PathLike[str],
    title: str | None = None,
    *,
    outcomes: Mapping[str, bool | None] | None = None,
    shock_times: Mapping[str, float] | None = None,
    deadline_s: float | None = None,
) -> Path:
    """A Gantt chart of one episode per policy: one row per policy (one per robot when the
    steps come from several robots), spans from ``StepRecord.segments()`` coloured by kind —
    executing, waiting in the LLM queue, thinking (planner / verifier) — over wall-clock
    seconds. Failed actions are hatched, and so are failed LLM calls (a timeout or an error,
    before their retry). The episode's end is marked: a green star for a
    success, a red cross for a failure, a black bar when ``outcomes`` does not say; a dashed
    line marks a budget shock when ``shock_times`` gives one, a dotted red line the
    deadline (``deadline_s``) when the world has one."""
    if not steps_by_policy:
        raise ValueError("plot_timeline: no policies given")
    outcomes = outcomes or {}
    shock_times = shock_times or {}
    rows = _rows(steps_by_policy)
    fig, ax = new_figure(11.0, 1.6 + 0.65 * len(rows))
    t_max = 0.0
    seen: set[str] = set()  # span kinds, "failed", and the end marks drawn
    for i, (pol, _label, steps) in enumerate(rows):
        t_max = max(t_max, _draw_spans(ax, i, steps, seen))
        if steps:
            t_max = max(t_max, _draw_end(ax, i, steps, outcomes.get(pol), seen))
        if pol in shock_times and not is_nan(shock_times[pol]):
            ts = float(shock_times[pol])
            y0 = i - _HEIGHT / 2
            ax.plot([ts, ts], [y0 - 0.15, y0 + _HEIGHT + 0.15], color="black", ls="--", lw=1.2)
            seen.add("shock")
            t_max = max(t_max, ts)
    if deadline_s is not None and not is_nan(deadline_s) and deadline_s <= 3 * max(t_max, 1e-9):
        ax.axvline(float(deadline_s), color="#b2182b", ls=":", lw=1.5, zorder=4)
        seen.add("deadline")
        t_max = max(t_max, float(deadline_s))

    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels([r[1] for r in rows])
    ax.set_ylim(len(rows) - 0.5, -0.5)  # first policy on top
    ax.set_xlim(0, t_max * 1.03 if t_max > 0 else 1.0)
    ax.set_xlabel("wall-clock time (s)")
    ax.set_ylabel("policy")
    ax.grid(axis="x", alpha=0.3)
    handles = _legend_handles(seen)
    ncol = min(4, max(1, len(handles)))
    legend_in = 0.12 + 0.24 * math.ceil(len(handles) / ncol)  # the legend's height, inches
    fig.set_size_inches(11.0, fig.get_size_inches()[1] + legend_in)
    fig.legend(handles=handles, loc="lower center", ncol=ncol, fontsize=8, frameon=False)
    ax.set_title(title or "Episode timeline")
    return save(fig, path, rect=(0, legend_in / fig.get_size_inches()[1], 1, 1))


def _rows(steps_by_policy: Mapping[str, Sequence[Any]]) -> list[tuple[str, str, list]]:
    """``(policy, row label, steps)``: one row per policy, or per robot of a fleet."""
    rows: list[tuple[str, str, list]] = []
    for pol, steps in steps_by_policy.items():
        steps = list(steps)
        robots = sorted({getattr(s, "robot", 0) for s in steps})
        if len(robots) <= 1:
            rows.append((str(pol), str(pol), steps))
        else:
            for r in robots:
                rows.append((str(pol), f"{pol} · robot {r}",
                             [s for s in steps if getattr(s, "robot", 0) == r]))
    return rows


def _draw_spans(ax: Any, i: int, steps: list, seen: set[str]) -> float:
    """Row ``i``'s spans by kind and its failed actions hatched; returns the last span end."""
    y0 = i - _HEIGHT / 2
    spans: dict[str, list[tuple[float, float]]] = {}
    failed_spans: list[tuple[float, float]] = []
    failed_calls: list[tuple[float, float]] = []
    t_max = 0.0
    for s in steps:
        for kind, start, end, label in s.segments():
            if end <= start:
                continue
            key = kind
            if kind == "think":
                role = str(label).lower()
                key = f"think:{role}" if f"think:{role}" in SPAN_COLORS else "think"
            spans.setdefault(key, []).append((start, end - start))
            if kind == "execute" and getattr(s, "failed", False):
                failed_spans.append((start, end - start))
            t_max = max(t_max, end)
        for _role, t0, wait, latency, ok in getattr(s, "calls", ()):
            if not ok and latency > wait:  # a failed or timed-out call (then retried or not)
                failed_calls.append((t0 + wait, latency - wait))
    for key, bars in spans.items():
        ax.broken_barh(bars, (y0, _HEIGHT), facecolors=SPAN_COLORS[key],
                       edgecolor="white" if key == "execute" else "none", linewidth=0.4)
        seen.add(key)
    if failed_spans:
        ax.broken_barh(failed_spans, (y0, _HEIGHT), facecolors="none", edgecolor="#08306b",
                       hatch="///", linewidth=0.0)
        seen.add("failed")
    if failed_calls:
        ax.broken_barh(failed_calls, (y0, _HEIGHT), facecolors="none", edgecolor="black",
                       hatch="xx", linewidth=0.0)
        seen.add("failed call")
    return t_max


def _draw_end(ax: Any, i: int, steps: list, outcome: Any, seen: set[str]) -> float:
    """The end of row ``i``'s episode (success, failure or unknown); returns its time."""
    y0 = i - _HEIGHT / 2
    t_end = max(s.t_end for s in steps)
    if outcome is None:
        ax.plot([t_end, t_end], [y0 - 0.05, y0 + _HEIGHT + 0.05], color="black", lw=2.0)
        seen.add("end")
        return t_end
    ok = _as_success(outcome)
    ax.plot(t_end, i, marker="*" if ok else "X", markersize=15 if ok else 12,
            color="#2ca02c" if ok else "#d62728", markeredgecolor="black",
            markeredgewidth=0.8, zorder=5, ls="")
    seen.add("success" if ok else "failure")
    return t_end


def _legend_handles(seen: set[str]) -> list[Any]:
    handles: list[Any] = [Patch(facecolor=SPAN_COLORS[k], label=_SPAN_NAMES[k])
                          for k in SPAN_COLORS if k in seen]
    if "failed" in seen:
        handles.append(Patch(facecolor=SPAN_COLORS["execute"], edgecolor="#08306b",
                             hatch="///", label="failed action"))
    if "failed call" in seen:
        handles.append(Patch(facecolor=SPAN_COLORS["think"], edgecolor="black", hatch="xx",
                             label="failed LLM call (timeout or error)"))
    if "success" in seen:
        handles.append(Line2D([], [], ls="", marker="*", markersize=12, color="#2ca02c",
                              markeredgecolor="black", label="end: success"))
    if "failure" in seen:
        handles.append(Line2D([], [], ls="", marker="X", markersize=10, color="#d62728",
                              markeredgecolor="black", label="end: failure"))
    if "end" in seen:
        handles.append(Line2D([], [], color="black", lw=2.0, label="episode end"))
    if "shock" in seen:
        handles.append(Line2D([], [], color="black", ls="--", lw=1.2, label="budget shock"))
    if "deadline" in seen:
        handles.append(Line2D([], [], color="#b2182b", ls=":", lw=1.5, label="deadline"))
    return handles


def _as_success(outcome: Any) -> bool:
    if isinstance(outcome, str):
        return outcome.strip().lower() in {"success", "succeeded", "true", "ok", "1", "yes"}
    return bool(outcome)
