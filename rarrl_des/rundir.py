"""The run directory: every file a run leaves, written atomically.

Files are written into a temporary sibling folder (``.<name>.tmp-<pid>-<random>``) that is
renamed into place at the end, so an interrupted or failed run never leaves a half-written run
directory: the target either does not exist or is complete. A run killed outright (kill -9,
power loss) leaves its temporary folder behind; the next run into the same directory removes
the ones whose process is gone. ``--overwrite`` replaces only a run directory this tool wrote
(it carries ``_io.MARKER``); see ``rarrl_des._io``.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from ._io import commit_dir, stage_dir


def prepare_out_dir(out: Path, overwrite: bool) -> Path:
    """Check that ``out`` may be written (an existing folder only if ours and ``overwrite``);
    returns a fresh temporary folder beside it."""
    return stage_dir(out, overwrite, "run directory")


def commit_out_dir(tmp: Path, out: Path, overwrite: bool = True) -> Path:
    """Move the finished temporary folder into place (replacing an old run if allowed)."""
    return commit_dir(tmp, out, "run", overwrite)


def write_run_dir(scn: Any, results: Any, out: Path, *, overwrite: bool = False, command: str = "",
                  seeds: int = 0, episodes: int = 0, tmp: Path | None = None) -> Path:
    """Write summary.csv, episodes.parquet, scenario.resolved.yaml, figures and report.md.

    ``tmp``: the run's temporary folder from ``prepare_out_dir`` (episode records may already
    be in it); by default a fresh one is made. It is renamed to ``out`` at the end, or removed
    if anything fails.
    """
    from .experiment import describe_params, trace_episode
    from .report import figures
    from .report.markdown import write_report

    tmp = prepare_out_dir(out, overwrite) if tmp is None else tmp
    try:
        results.summary.to_csv(tmp / "summary.csv", index=False)
        if not (tmp / "episodes.parquet").exists():
            results.episodes.to_parquet(tmp / "episodes.parquet", index=False)
        (tmp / "scenario.resolved.yaml").write_text(scn.to_yaml())
        figs = []
        figures.plot_tsr_vs_tokens(results.summary, tmp / "tsr_vs_tokens.png")
        figs.append("tsr_vs_tokens.png")
        figures.plot_metric_bars(results.summary, "tsr", tmp / "tsr_by_condition.png", "TSR (%)")
        figs.append("tsr_by_condition.png")
        # One episode per policy on the last condition (e.g. with the shock), seed 0, episode 0.
        conds = list(dict.fromkeys(results.summary["condition"]))
        steps_by_policy, outcomes = {}, {}
        for p in scn.policies:
            recs, steps = trace_episode(scn, p.label, seed=scn.evaluation.base_seed, episode=0,
                                        condition=conds[-1], params=results.tuned.get(p.label))
            steps_by_policy[p.label] = [s for s in steps if s.robot == 0]
            outcomes[p.label] = bool(recs[0].success)
        figures.plot_timeline(steps_by_policy, tmp / "timeline.png",
                              title=f"One episode per policy ({conds[-1]}, seed "
                                    f"{scn.evaluation.base_seed}, episode 0)", outcomes=outcomes)
        figs.append("timeline.png")
        ev = scn.evaluation
        seeds_info = (f"test seeds {ev.base_seed}..{ev.base_seed + seeds - 1} x {episodes} episodes; "
                      f"tuning on validation seeds {ev.base_seed}..{ev.base_seed + ev.validation_seeds - 1}"
                      f" x {ev.validation_episodes} episodes (split 'validation')")
        notes = [f"{k}: tuned {describe_params(v)} on validation seeds (best mean return)"
                 for k, v in results.tuned.items()]
        write_report(tmp, scn.name, scn.description, results.summary, figs, notes, command, seeds_info)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return commit_out_dir(tmp, out, overwrite)
