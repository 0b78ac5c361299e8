"""The run directory: every file a run leaves, written atomically from the run's data.

Files are written into a temporary sibling folder (``.<name>.tmp-<pid>-<random>``) that is
renamed into place at the end, so an interrupted or failed run never leaves a half-written run
directory: the target either does not exist or is complete. A run killed outright (kill -9,
power loss) leaves its temporary folder behind; the next run into the same directory removes
the ones whose process is gone. ``--overwrite`` replaces only a run directory this tool wrote
(it carries ``_io.MARKER``); see ``rarrl_des._io``.

A pure writer: it takes the run's data (``RunContents``) and never runs anything; the timeline
is drawn from the episodes the run recorded while it evaluated them.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import pandas as pd
import pyarrow.parquet as pq

from .._io import atomic_write_text, commit_dir, stage_dir
from . import figures
from .markdown import write_report
from .tables import write_csv

__all__ = ["RUN_RECORD", "RecordedEpisode", "RunContents", "SeedPlan", "commit_out_dir",
           "learned_notes", "prepare_out_dir", "summary_figures", "write_run_dir"]

#: The figures of a run directory, in the order ``report.md`` shows them.
FIGURES = ("tsr_vs_tokens.png", "tsr_by_condition.png", "timeline.png")
#: The run's provenance as data (``RunContents.record``): what ``report`` and ``trace`` read.
RUN_RECORD = "run.json"
#: The episode columns the condition-change panel reads back.
_CHANGE_COLUMNS = ["policy", "condition", "seed", "episode", "robot", "success"]


class RecordedEpisode(Protocol):
    """What the timeline needs of a recorded episode (``experiment.trace.EpisodeTrace``)."""

    condition: str
    seed: int
    episode: int
    records: Sequence[Any]  # one per robot (``.success``, ``.shock_time_s``)
    steps: Sequence[Any]  # ``StepRecord``s of every robot (``.robot``, ``.segments()``)
    deadline_s: float | None


@dataclass(frozen=True)
class SeedPlan:
    """Which seeds a run used: test seeds x episodes, and the validation seeds of tuning."""

    base_seed: int
    seeds: int
    episodes: int
    validation_seeds: int
    validation_episodes: int

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)

    def describe(self) -> str:
        b = self.base_seed
        return (f"test seeds {b}..{b + self.seeds - 1} x {self.episodes} episodes; "
                f"tuning on validation seeds {b}..{b + self.validation_seeds - 1}"
                f" x {self.validation_episodes} episodes (split 'validation')")


@dataclass(frozen=True)
class RunContents:
    """Everything a run directory holds, as data.

    ``tuned``: the chosen parameters of tuned baselines, described (``"k=3"``), by policy,
    and ``chosen`` as values (``{"k": 3}``: what ``trace`` replays); ``traces``: the designated
    recorded episode of each policy, in the order drawn; ``episodes``: the records, when they
    are not in the folder's ``episodes.parquet`` yet; ``learned``: how each learned policy was
    trained (policy, kind, variant, checkpoint, id, steps, seed); ``eval_overrides``: the
    ``--eval-set`` of the run.
    """

    name: str
    description: str
    scenario_yaml: str
    summary: pd.DataFrame
    seeds: SeedPlan
    command: str = ""
    tuned: Mapping[str, str] = field(default_factory=dict)
    traces: Mapping[str, RecordedEpisode] = field(default_factory=dict)
    episodes: pd.DataFrame | None = None
    chosen: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    learned: Sequence[Mapping[str, Any]] = ()
    eval_overrides: Sequence[str] = ()

    def record(self) -> dict[str, Any]:
        """``run.json``: the command, seeds, evaluation overrides, tuned parameters and learned
        policies, as data (``report`` keeps them; ``trace RUN_DIR`` replays with them)."""
        return {"format": 1, "name": self.name, "command": self.command,
                "seeds": self.seeds.as_dict(), "eval_overrides": list(self.eval_overrides),
                "tuned": {k: dict(v) for k, v in self.chosen.items()},
                "learned": [dict(r) for r in self.learned]}


def prepare_out_dir(out: Path, overwrite: bool) -> Path:
    """Check that ``out`` may be written (an existing folder only if ours and ``overwrite``);
    returns a fresh temporary folder beside it."""
    return stage_dir(out, overwrite, "run directory", "run")


def commit_out_dir(tmp: Path, out: Path, overwrite: bool = True) -> Path:
    """Move the finished temporary folder into place (replacing an old run if allowed)."""
    return commit_dir(tmp, out, "run", overwrite)


def write_run_dir(run: RunContents, out: Path, *, overwrite: bool = False,
                  tmp: Path | None = None) -> Path:
    """Write summary.csv, episodes.parquet, scenario.resolved.yaml, figures and report.md.

    ``tmp``: the run's temporary folder from ``prepare_out_dir`` (episode records may already
    be in it); by default a fresh one is made. It is renamed to ``out`` at the end, or removed
    if anything fails.
    """
    tmp = prepare_out_dir(out, overwrite) if tmp is None else tmp
    try:
        write_csv(run.summary, tmp / "summary.csv")
        if not (tmp / "episodes.parquet").exists():
            if run.episodes is None:
                raise ValueError("write_run_dir: no episodes given and none in the folder")
            run.episodes.to_parquet(tmp / "episodes.parquet", index=False)
        atomic_write_text(tmp / "scenario.resolved.yaml", run.scenario_yaml)
        atomic_write_text(tmp / RUN_RECORD, json.dumps(run.record(), indent=1) + "\n")
        figs = summary_figures(run.summary, tmp / "episodes.parquet", tmp)
        if run.traces:
            _draw_timeline(run.traces, tmp / "timeline.png")
            figs.append("timeline.png")
        notes = [f"{k}: tuned {v} on validation seeds (best mean return)"
                 for k, v in run.tuned.items()]
        notes += learned_notes(run.learned) + _eval_notes(run.eval_overrides)
        write_report(tmp, run.name, run.description, run.summary, figs, notes, run.command,
                     run.seeds.describe())
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return commit_out_dir(tmp, out, overwrite)


def summary_figures(summary: pd.DataFrame, episodes: Path, folder: Path) -> list[str]:
    """``tsr_vs_tokens.png`` and ``tsr_by_condition.png`` (with several conditions: the TSR
    in each and its paired change from the first, per policy) in ``folder``; their names."""
    figures.plot_tsr_vs_tokens(summary, folder / "tsr_vs_tokens.png")
    conditions = list(dict.fromkeys(summary["condition"]))
    if len(conditions) > 1:
        names = pq.ParquetFile(episodes).schema_arrow.names
        cols = [c for c in _CHANGE_COLUMNS if c in names]
        figures.plot_condition_change(summary, pd.read_parquet(episodes, columns=cols),
                                      folder / "tsr_by_condition.png")
    else:
        figures.plot_metric_bars(summary, "tsr", folder / "tsr_by_condition.png", "TSR (%)")
    return list(FIGURES[:2])


def learned_notes(learned: Sequence[Mapping[str, Any]]) -> list[str]:
    """A note per learned policy: how it was trained (checkpoint id, steps, seed)."""
    out = []
    for r in learned:
        steps = r.get("steps")
        out.append(f"{r['policy']} ({r.get('kind')}, {r.get('variant')}): checkpoint "
                   f"`{r.get('id')}` (weights sha256 {r.get('sha256') or 'unknown'}), trained "
                   f"{'?' if steps is None else f'{steps:,}'} steps with training seed "
                   f"{r.get('seed', '?')}; file `{r.get('checkpoint')}`"
                   + ("" if r.get("select", "last") == "last" else
                      f" (select: {r['select']}: the weights of its best validation return, "
                      f"taken at step {r.get('selected_step', '?')})"))
    return out


def _eval_notes(overrides: Sequence[str]) -> list[str]:
    if not overrides:
        return []
    return [f"evaluated with --eval-set {' '.join(overrides)}: learned policies were trained "
            "and baselines tuned on the scenario without it (scenario.resolved.yaml); every "
            "condition was evaluated with it"]


def _draw_timeline(traces: Mapping[str, RecordedEpisode], path: Path) -> None:
    """One recorded episode per policy (robot 0), titled by where it ran, with its shock and
    deadline marked."""
    first = next(iter(traces.values()))
    robots = len(first.records)
    figures.plot_timeline(
        {label: [s for s in t.steps if s.robot == 0] for label, t in traces.items()}, path,
        title=f"One episode per policy ({first.condition}, seed {first.seed}, episode "
              f"{first.episode}" + (f"; robot 0 of {robots}" if robots > 1 else "") + ")",
        outcomes={label: bool(t.records[0].success) for label, t in traces.items()},
        shock_times={label: t.records[0].shock_time_s for label, t in traces.items()},
        deadline_s=first.deadline_s)
