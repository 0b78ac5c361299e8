"""One episode's files: its event log as ``trace.csv`` and its ``timeline.png``."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from . import figures

__all__ = ["TRACE_COLUMNS", "trace_table", "write_episode"]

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
                  title: str) -> tuple[Path, Path]:
    """``out/trace.csv`` (every robot) and ``out/timeline.png`` (robot 0); returns both."""
    out.mkdir(parents=True, exist_ok=True)
    trace_table(steps).to_csv(out / "trace.csv", index=False)
    figures.plot_timeline({policy: [s for s in steps if s.robot == 0]}, out / "timeline.png",
                          title=title, outcomes={policy: success})
    return out / "trace.csv", out / "timeline.png"
