"""The run directory: every file a run leaves, written atomically.

Files are written into a temporary sibling folder (``.<name>.tmp-<pid>-<random>``) that is
renamed into place at the end, so an interrupted or failed run never leaves a half-written run
directory: the target either does not exist or is complete. A run killed outright (kill -9,
power loss) leaves its temporary folder behind; the next run into the same directory removes
the ones whose process is gone.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

from .errors import UserError


def check_out_dir(out: Path, overwrite: bool) -> None:
    """Refuse an existing run directory unless ``overwrite`` (before any work is done)."""
    out = Path(out).resolve()
    if out.exists() and not overwrite:
        raise UserError(f"{out}: run directory already exists (pass --overwrite to replace it)")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True


def remove_stale_temporaries(out: Path) -> list[Path]:
    """Remove ``.<name>.tmp-<pid>-*`` / ``.<name>.old-<pid>`` folders beside ``out`` whose
    process no longer runs (left by a run that was killed outright); returns them."""
    out = Path(out).resolve()
    removed = []
    try:
        siblings = list(out.parent.glob(f".{out.name}.*"))
    except OSError:
        return removed
    for d in siblings:
        rest = d.name[len(out.name) + 2:]
        kind, _, tail = rest.partition("-")
        pid = tail.split("-", 1)[0]
        if kind in ("tmp", "old") and pid.isdigit() and d.is_dir() and not _pid_alive(int(pid)):
            shutil.rmtree(d, ignore_errors=True)
            removed.append(d)
    return removed


def _file_in_the_way(out: Path) -> Path | None:
    """The first ancestor of ``out`` that exists but is not a folder (a regular file)."""
    for a in reversed(out.parents):
        if a.exists() and not a.is_dir():
            return a
    return None


def check_writable(out: Path) -> None:
    """Fail now, not after the work, if a folder ``out`` could not be created."""
    out = Path(out).resolve()
    parent = out.parent
    blocker = _file_in_the_way(out)
    if blocker is not None:
        raise UserError(f"{out}: cannot be written ({blocker} is a file, not a folder)")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        probe = Path(tempfile.mkdtemp(prefix=f".{out.name}.probe-{os.getpid()}-", dir=parent))
        probe.rmdir()
    except OSError as e:
        raise UserError(f"{out}: cannot be written ({parent}: {e.strerror or e})") from None


def prepare_out_dir(out: Path, overwrite: bool) -> Path:
    """Check that ``out`` may be written; returns a fresh temporary folder beside it."""
    out = out.resolve()
    check_out_dir(out, overwrite)
    parent = out.parent
    blocker = _file_in_the_way(out)
    if blocker is not None:
        raise UserError(f"{out}: cannot write the run directory ({blocker} is a file, not a folder)")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(out)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-{os.getpid()}-", dir=parent))
    except OSError as e:
        raise UserError(f"{out}: cannot write the run directory ({parent}: {e.strerror or e})") from None
    return tmp


def commit_out_dir(tmp: Path, out: Path, overwrite: bool = True) -> Path:
    """Move the finished temporary folder into place (replacing an old run if allowed)."""
    out = out.resolve()
    if out.exists() and not overwrite:
        shutil.rmtree(tmp, ignore_errors=True)
        raise UserError(f"{out}: appeared while the run was going on; not replaced "
                        "(pass --overwrite to replace it)")
    if out.exists():
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)
    return out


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
