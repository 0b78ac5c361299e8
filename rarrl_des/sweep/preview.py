"""What a sweep will run and roughly how long, before any cell runs.

Each distinct cell is a run of its own scenario with one worker (``run.run_sweep``), so its
size and time are that run's plan (``experiment.preview``: test episodes, tuning with the
stage rules' searches at their most, learned policies to train for the cell's world), with
the same measured rates; cells run ``workers`` at a time.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..experiment import make_plan
from ..experiment.preview import Preview, format_duration, preview
from .cells import Cell

__all__ = ["SweepPreview", "sweep_preview"]


@dataclass(frozen=True)
class SweepPreview:
    """A sweep's plan in numbers: the plan of each distinct cell, and the parallel cells."""

    cells: int
    runs: list[Preview]  # one per distinct cell (cells with the same scenario are one run)
    workers: int

    @property
    def test_episodes(self) -> int:
        return sum(pv.test_episodes for pv in self.runs)

    @property
    def tuning_episodes(self) -> int:
        """Validation episodes of the grids and, at their most, of the stage rules' searches."""
        return sum(pv.tuning_episodes + pv.search_episodes for pv in self.runs)

    @property
    def to_train(self) -> int:
        """Distinct learned policies to train (cells with the same training world share one)."""
        return len({t.checkpoint for pv in self.runs for t in pv.trainings
                    if t.status == "to train"})

    @property
    def seconds(self) -> float:
        """Rough time on ``workers`` processes: each cell's training, tuning and test episodes."""
        once: dict = {}
        for pv in self.runs:
            for t in pv.trainings:
                once.setdefault(t.checkpoint, t.seconds)
        return (sum(once.values()) + sum(pv.episodes_s for pv in self.runs)) / self.workers

    def lines(self) -> list[str]:
        searched = any(pv.searches for pv in self.runs)
        tuning = (f", {'up to ' if searched else ''}{self.tuning_episodes:,} validation "
                  "episodes of tuning" if self.tuning_episodes else "")
        out = [f"{self.cells:,} cells, {self.test_episodes:,} test episodes in all{tuning}; cells "
               "already in the sweep folder are not run again"]
        if self.to_train:
            out.append(f"{self.to_train} learned polic{'y' if self.to_train == 1 else 'ies'} to "
                       "train for the cells' worlds (each cell's world is its training world)")
        out.append(f"estimated time: ~{format_duration(self.seconds)} on {self.workers} "
                   f"worker{'s' if self.workers != 1 else ''} (every cell, finished ones "
                   "included; on an idle CPU, longer on a loaded machine)")
        return out


def sweep_preview(cells: list[Cell], workers: int = 1) -> SweepPreview:
    """The plan of every distinct cell (each a run with one worker), ``workers`` at a time."""
    distinct = {c.cell_id: c for c in cells}
    runs = [preview(make_plan(c.scenario, workers=1)) for c in distinct.values()]
    return SweepPreview(len(cells), runs, max(1, min(workers, len(runs) or 1)))
