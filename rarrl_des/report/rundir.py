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

import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import pandas as pd

from .._io import commit_dir, stage_dir
from ..errors import UserError
from ..metrics import summarize
from . import figures
from .markdown import write_report
from .tables import write_csv

__all__ = ["RecordedEpisode", "RunContents", "SeedPlan", "commit_out_dir", "episodes_file",
           "prepare_out_dir", "rewrite_report", "write_run_dir"]

#: The figures of a run directory, in the order ``report.md`` shows them.
FIGURES = ("tsr_vs_tokens.png", "tsr_by_condition.png", "timeline.png")


class RecordedEpisode(Protocol):
    """What the timeline needs of a recorded episode (``experiment.trace.EpisodeTrace``)."""

    condition: str
    seed: int
    episode: int
    records: Sequence[Any]  # one per robot (``.success``)
    steps: Sequence[Any]  # ``StepRecord``s of every robot (``.robot``, ``.segments()``)


@dataclass(frozen=True)
class SeedPlan:
    """Which seeds a run used: test seeds x episodes, and the validation seeds of tuning."""

    base_seed: int
    seeds: int
    episodes: int
    validation_seeds: int
    validation_episodes: int

    def describe(self) -> str:
        b = self.base_seed
        return (f"test seeds {b}..{b + self.seeds - 1} x {self.episodes} episodes; "
                f"tuning on validation seeds {b}..{b + self.validation_seeds - 1}"
                f" x {self.validation_episodes} episodes (split 'validation')")


@dataclass(frozen=True)
class RunContents:
    """Everything a run directory holds, as data.

    ``tuned``: the chosen parameters of tuned baselines, described (``"k=3"``), by policy;
    ``traces``: the designated recorded episode of each policy, in the order drawn;
    ``episodes``: the records, when they are not in the folder's ``episodes.parquet`` yet.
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


def prepare_out_dir(out: Path, overwrite: bool) -> Path:
    """Check that ``out`` may be written (an existing folder only if ours and ``overwrite``);
    returns a fresh temporary folder beside it."""
    return stage_dir(out, overwrite, "run directory")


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
        run.summary.to_csv(tmp / "summary.csv", index=False)
        if not (tmp / "episodes.parquet").exists():
            if run.episodes is None:
                raise ValueError("write_run_dir: no episodes given and none in the folder")
            run.episodes.to_parquet(tmp / "episodes.parquet", index=False)
        (tmp / "scenario.resolved.yaml").write_text(run.scenario_yaml)
        figures.plot_tsr_vs_tokens(run.summary, tmp / "tsr_vs_tokens.png")
        figures.plot_metric_bars(run.summary, "tsr", tmp / "tsr_by_condition.png", "TSR (%)")
        figs = list(FIGURES[:2])
        if run.traces:
            _draw_timeline(run.traces, tmp / "timeline.png")
            figs.append("timeline.png")
        notes = [f"{k}: tuned {v} on validation seeds (best mean return)"
                 for k, v in run.tuned.items()]
        write_report(tmp, run.name, run.description, run.summary, figs, notes, run.command,
                     run.seeds.describe())
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return commit_out_dir(tmp, out, overwrite)


def _draw_timeline(traces: Mapping[str, RecordedEpisode], path: Path) -> None:
    """One recorded episode per policy (robot 0), titled by where it ran."""
    first = next(iter(traces.values()))
    figures.plot_timeline(
        {label: [s for s in t.steps if s.robot == 0] for label, t in traces.items()}, path,
        title=f"One episode per policy ({first.condition}, seed {first.seed}, episode "
              f"{first.episode})",
        outcomes={label: bool(t.records[0].success) for label, t in traces.items()})


def episodes_file(run_dir: Path) -> Path:
    """A run directory's ``episodes.parquet``; a ``UserError`` if there is none."""
    path = Path(run_dir) / "episodes.parquet"
    if not path.is_file():
        raise UserError(f"{run_dir}: not a run directory (no episodes.parquet)")
    return path


def rewrite_report(run_dir: Path, name: str, description: str, reference: str,
                   command: str) -> pd.DataFrame:
    """Recompute ``summary.csv`` (paired tests against ``reference``), the summary figures and
    ``report.md`` from a run directory's episodes; returns the summary. The timeline, drawn
    from the run's recorded episodes, is kept as it is."""
    episodes = pd.read_parquet(episodes_file(run_dir))
    labels = list(dict.fromkeys(episodes["policy"]))
    if reference not in labels:
        raise UserError(f"--reference {reference!r}: not a policy of this run ({labels})")
    params = {(p, c): v for (p, c), v in
              episodes.groupby(["policy", "condition"], sort=False)["params"].first().items()}
    summary = summarize(episodes, reference, params)
    write_csv(summary, run_dir / "summary.csv")
    figures.plot_tsr_vs_tokens(summary, run_dir / "tsr_vs_tokens.png")
    figures.plot_metric_bars(summary, "tsr", run_dir / "tsr_by_condition.png", "TSR (%)")
    figs = [f for f in FIGURES if (run_dir / f).exists()]
    seeds = sorted(episodes.loc[episodes["split"] == "test", "seed"].unique())
    per_seed = int(episodes.groupby(["policy", "condition", "seed"]).size().max() /
                   max(1, int(episodes["robot"].max()) + 1))
    seeds_info = f"test seeds {seeds[0]}..{seeds[-1]} x {per_seed} episodes" if seeds else ""
    write_report(run_dir, name, description, summary, figs, [], command, seeds_info)
    return summary
