"""How far each training on the pool has got: a side channel for progress, never for results.

A worker that trains a policy writes its ``global_step`` after each PPO update into a small
file (``report_step``); the parent reads the files while it waits for results
(``_pool.imap_unordered``'s ``idle``) and advances its progress by what is new
(``StepFiles.poll``), so a run that trains on the pool shows progress from the first update
instead of from the first finished training. The files live in a temporary folder that the
parent makes and removes. A worker on another machine (a Ray cluster) writes where the parent
cannot read: its training then advances the progress when it finishes, as before.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def report_step(path: str, step: int) -> None:
    """In a worker: ``step`` environment steps of this training are done.

    Written in place, without a rename or fsync (0.35 ms CPU, 3 ms wall per update against
    1.0 ms and 11 ms with ``_io``'s durable writer, on the loaded 2-core Xeon; an update is
    about 1.6 s): a scratch file of progress, not an output. A read that
    catches it half-written sees nothing or a prefix of the digits, a smaller number, which
    ``StepFiles.poll`` ignores (steps only grow).
    """
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(f"{step}\n")


class StepFiles:
    """One step file per training (``path(i)``) and what of each was reported so far.

    ``totals[i]``: what training ``i`` counts for in the progress; what a file says is capped
    at it, and ``finish(i)`` gives the rest, so the progress ends at ``sum(totals)`` exactly.
    """

    def __init__(self, totals: Sequence[int]) -> None:
        self.totals = list(totals)
        self.reported = [0] * len(self.totals)
        self.dir = Path(tempfile.mkdtemp(prefix="rarrl-des-progress-"))

    def path(self, i: int) -> str:
        return str(self.dir / f"{i}.step")

    def poll(self) -> int:
        """Steps done since the last ``poll`` or ``finish``, over all trainings."""
        new = 0
        for i, total in enumerate(self.totals):
            try:
                step = int(Path(self.path(i)).read_text())
            except (OSError, ValueError):  # not started yet (or not readable here)
                continue
            step = min(step, total)
            if step > self.reported[i]:
                new += step - self.reported[i]
                self.reported[i] = step
        return new

    def finish(self, i: int) -> int:
        """Training ``i`` has finished: the steps of it not reported yet."""
        rest = self.totals[i] - self.reported[i]
        self.reported[i] = self.totals[i]
        return rest

    def close(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)

    def __enter__(self) -> StepFiles:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
