"""Reproduce every table and figure of the RARRL paper: the seven studies of ``analysis/``.

``reproduce(out_dir, quick, progress)`` is what ``analysis/reproduce_all.py`` (and a
``rarrl-des reproduce`` command) runs:

1. **Training.** Every learned policy any study needs is trained first, ``workers`` trainings
   at a time (one per world; policies of equal worlds share a checkpoint and train in turn).
   Checkpoints go to ``$RARRL_DES_CACHE`` if it is set, else to ``<out_dir>/cache``, and are
   reused by every study and by later runs into the same folder.
2. **Studies.** The seven studies run, ``workers`` at a time, each in its own folder
   ``<out_dir>/<study>/`` (run directories, CSV and Markdown tables, PNG figures, a
   ``report.md`` with the command and every seed).
3. ``<out_dir>/README.md`` indexes them with every table; ``timing.json`` has the times.

``quick=True`` runs the same code paths with 2 test seeds x 20 episodes, 1 validation seed x 20
episodes and 2,048 training steps (smaller grids in the ceiling and latency studies): a smoke
test whose numbers mean nothing. The full mode uses each scenario's own sizes (5 seeds x 200
episodes for most; 1 x 50 for the runtime table, as the paper) and 60,000 training steps.

The studies live in the repository's ``analysis/`` folder and read ``scenarios/``: this needs a
checkout of the repository (an editable install), not only the installed package.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from .errors import UserError

#: The studies, in the order of the paper; each is ``analysis/<name>.py``.
STUDIES: tuple[str, ...] = ("main_results", "runtime_table", "budget_shock", "latency_robustness",
                            "ceiling", "ablation", "calibration_transfer")
TITLES = {
    "main_results": "Main results on the abstract tasks",
    "runtime_table": "Runtime evaluation with calibrated latency",
    "budget_shock": "Robustness to a budget shock",
    "latency_robustness": "Robustness to latency uncertainty and inflation",
    "ceiling": "Performance ceiling",
    "ablation": "Ablations",
    "calibration_transfer": "Calibration and transfer",
}
#: Longest first, so that parallel studies finish together (measured in full mode).
_SCHEDULE = ("ceiling", "ablation", "main_results", "latency_robustness", "calibration_transfer",
             "budget_shock", "runtime_table")

ProgressFactory = Callable[[str, int], Callable[..., None]]


def repo_root() -> Path:
    root = Path(__file__).resolve().parents[1]
    if not (root / "analysis" / "common.py").is_file() or not (root / "scenarios").is_dir():
        raise UserError(f"{root}: reproduce needs the repository checkout (analysis/ and scenarios/); "
                        "install it with `pip install -e .` from a clone")
    return root


def _study_module(name: str) -> Any:
    import importlib

    root = str(repo_root())
    if root not in sys.path:
        sys.path.insert(0, root)
    return importlib.import_module(f"analysis.{name}")


@contextlib.contextmanager
def _cache_env(out: Path) -> Iterator[Path]:
    """``$RARRL_DES_CACHE`` if set, else ``<out>/cache`` for the duration."""
    old = os.environ.get("RARRL_DES_CACHE")
    cache = Path(old) if old else out / "cache"
    os.environ["RARRL_DES_CACHE"] = str(cache)
    try:
        yield cache
    finally:
        if old is None:
            os.environ.pop("RARRL_DES_CACHE", None)


def _opts(name: str, out: Path, quick: bool, log: Callable[[str], None] | None) -> Any:
    common = _study_module("common")
    return common.StudyOpts(out=out / name, quick=quick, workers=1, log=log)


def _run_study(name: str, out: str, quick: bool) -> tuple[str, float]:
    """One study (in a worker process, or inline)."""
    t0 = time.perf_counter()
    mod = _study_module(name)
    mod.run(_opts(name, Path(out), quick, None))
    return name, time.perf_counter() - t0


def reproduce(
    out_dir: str | os.PathLike[str],
    quick: bool = False,
    progress: ProgressFactory | None = None,
    *,
    workers: int = 2,
    studies: Sequence[str] | None = None,
    log: Callable[[str], None] | None = None,
) -> Path:
    """Run the studies into ``out_dir`` and return the path of its ``README.md``.

    ``progress(description, total)`` returns ``advance(n)``; it is advanced once per trained
    world and once per finished study. ``log`` receives one line per step (default: stderr).
    ``studies`` restricts the run to some of ``STUDIES``.
    """
    say = log or (lambda m: print(m, file=sys.stderr, flush=True))
    chosen = list(studies or STUDIES)
    unknown = [s for s in chosen if s not in STUDIES]
    if unknown:
        raise UserError(f"unknown stud{'y' if len(unknown) == 1 else 'ies'} {unknown}; choose from {list(STUDIES)}")
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    common = _study_module("common")
    t_start = time.perf_counter()
    times: dict[str, Any] = {"quick": quick, "workers": workers, "cpus": os.cpu_count(),
                             "load_at_start": _load(), "code": _code_version()}
    with _cache_env(out) as cache:
        say(f"reproduce ({'quick' if quick else 'full'}) -> {out}; trained policies in {cache}")
        # 1. training, every world at once
        t0 = time.perf_counter()
        scns = []
        for name in chosen:
            scns += _study_module(name).plan(_opts(name, out, quick, log))
        groups = common.training_groups(scns)
        say(f"training: {sum(len(g) for g in groups)} policies in {len(groups)} group(s), "
            f"{workers} at a time")
        advance = progress("training learned policies", len(groups)) if progress else None
        _pool_map(common._train_group, [(g,) for g in groups], workers,
                  (lambda _r: advance(1)) if advance else None)
        times["training_s"] = time.perf_counter() - t0
        say(f"training done in {times['training_s']:.0f} s")
        # 2. the studies
        t0 = time.perf_counter()
        order = [s for s in _SCHEDULE if s in chosen]
        advance = progress("studies", len(order)) if progress else None
        study_times: dict[str, float] = {}

        def done(r: tuple[str, float]) -> None:
            study_times[r[0]] = r[1]
            say(f"study {r[0]} done in {r[1]:.0f} s")
            if advance:
                advance(1)

        _pool_map(_run_study, [(s, str(out), quick) for s in order], workers, done)
        times["studies_s"] = time.perf_counter() - t0
        times["study_s"] = {s: study_times[s] for s in chosen}
    times["total_s"] = time.perf_counter() - t_start
    times["cpu_s"] = _cpu_seconds()
    times["load_at_end"] = _load()
    common.write_json(out / "timing.json", times)
    readme = _write_index(out, chosen, quick, times, cache)
    say(f"all done in {times['total_s']:.0f} s: {readme}")
    return readme


def _code_version() -> dict[str, Any]:
    """The code the numbers come from: the package's folder, and its git commit and the number
    of changed tracked files when it is a git checkout (read-only git commands)."""
    import subprocess

    root = Path(__file__).resolve().parents[1]
    info: dict[str, Any] = {"path": str(root)}
    try:
        info["commit"] = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                                        text=True, timeout=10, check=True).stdout.strip()
        st = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                            capture_output=True, text=True, timeout=10, check=True).stdout
        info["modified_tracked_files"] = len([ln for ln in st.splitlines() if ln.strip()])
    except (OSError, subprocess.SubprocessError):
        pass
    return info


def _load() -> list[float] | None:
    """The 1, 5 and 15 minute load averages (other work on the machine slows the run)."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except (AttributeError, OSError):  # pragma: no cover
        return None


def _cpu_seconds() -> float | None:
    """User + system CPU seconds of this process and its finished children (None if unknown)."""
    try:
        import resource
    except ImportError:  # pragma: no cover (Windows)
        return None
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _pool_map(fn: Callable[..., Any], args: list[tuple], workers: int,
              on_result: Callable[[Any], None] | None) -> list[Any]:
    """``fn(*a)`` for each ``a``, ``workers`` at a time in the process pool (inline for 1)."""
    from ._pool import imap_unordered

    results = []
    for _i, r in imap_unordered(fn, args, workers):
        results.append(r)
        if on_result:
            on_result(r)
    return results


def _write_index(out: Path, chosen: Sequence[str], quick: bool, times: dict, cache: Path) -> Path:
    from ._io import atomic_write_text

    mode = "quick (smoke test: the numbers are not meaningful)" if quick else "full"
    cmd = "python analysis/reproduce_all.py" + (" --quick" if quick else "") + f" --out {out}"
    parts = [f"# RARRL reproduction: {mode}", "", "```", cmd, "```", "",
             f"Total wall-clock time {times['total_s']:.0f} s (training {times['training_s']:.0f} s, "
             f"studies {times['studies_s']:.0f} s, {times['workers']} worker processes; "
             f"{times['cpu_s'] or float('nan'):.0f} CPU seconds in all). Trained "
             f"policies: `{cache}`. Code: `{times['code'].get('path')}`, commit "
             f"`{times['code'].get('commit', 'unknown')}` with "
             f"{times['code'].get('modified_tracked_files', '?')} modified tracked file(s).", "", "| study | report | time (s) |", "|---|---|---:|"]
    for s in chosen:
        parts.append(f"| {TITLES[s]} | [{s}/report.md]({s}/report.md) | {times['study_s'][s]:.0f} |")
    parts.append("")
    for s in chosen:
        parts += [f"## {TITLES[s]}", "", f"Folder `{s}/`; seeds and runs in [{s}/report.md]({s}/report.md).", ""]
        for md in sorted((out / s).glob("*.md")):
            if md.name != "report.md":
                parts += [md.read_text().strip(), ""]
        for png in sorted((out / s).glob("*.png")):
            parts += [f"![{png.stem}]({s}/{png.name})", ""]
    path = out / "README.md"
    atomic_write_text(path, "\n".join(parts))
    return path
