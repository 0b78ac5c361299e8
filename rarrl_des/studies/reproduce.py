"""Reproduce every table and figure of the RARRL paper: the seven studies of this package.

``reproduce(out_dir, quick, progress)`` is what ``rarrl-des reproduce`` and
``analysis/reproduce_all.py`` run:

1. **Training.** Every learned policy any study needs is trained first, ``workers`` trainings
   at a time (one per world; policies of equal worlds share a checkpoint and train in turn).
   Checkpoints go to ``$RARRL_DES_CACHE`` if it is set, else to ``<out_dir>/cache``, and are
   reused by every study and by later runs into the same folder.
2. **Studies.** The seven studies run, ``workers`` at a time, each in its own folder
   ``<out_dir>/<study>/`` (run directories, CSV and Markdown tables, PNG figures, a
   ``report.md`` with the command and every seed).
3. ``<out_dir>/README.md`` indexes them with every table, and ends with every learned row
   against the tuned stage rule and the best baseline of its run (``learned_vs_rules``, also
   ``learned_vs_rules.csv``); ``timing.json`` has the times.

``quick=True`` runs the same code paths with 2 test seeds x 20 episodes, 1 validation seed x 20
episodes, 2,048 training steps and 2 training seeds per learned entry (smaller grids in the
ceiling and latency studies): a smoke test whose numbers mean nothing, but whose learned rows
go through the statistics over training seeds as the full mode's do. The full mode uses each
scenario's own sizes (5 seeds x 200 episodes for most; 10 x 100 for the runtime table, from
docs/metrics.md's power calculation), 60,000 training steps and 5 training seeds.

The studies read the shipped scenarios in the repository's ``scenarios/``: this needs a
checkout of the repository (an editable install), not only the installed package.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

from .._io import atomic_write_text, claim_folder
from .._pool import check_backend, imap_unordered
from ..errors import UserError
from . import (
    ablation,
    budget_shock,
    calibration_transfer,
    ceiling,
    latency_robustness,
    learned_vs_rules,
    main_results,
    runtime_table,
)
from .study import REPO, SCENARIOS, ProgressFactory, StudyOpts, code_version, pretrain, write_json

#: The studies, in the order of the paper.
MODULES: dict[str, ModuleType] = {
    "main_results": main_results, "runtime_table": runtime_table, "budget_shock": budget_shock,
    "latency_robustness": latency_robustness, "ceiling": ceiling, "ablation": ablation,
    "calibration_transfer": calibration_transfer,
}
STUDIES: tuple[str, ...] = tuple(MODULES)
TITLES = {
    "main_results": "Main results on the abstract tasks",
    "runtime_table": "Runtime evaluation with calibrated latency",
    "budget_shock": "Robustness to a budget shock",
    "latency_robustness": "Robustness to latency uncertainty and inflation",
    "ceiling": "Performance ceiling",
    "ablation": "Ablations",
    "calibration_transfer": "Calibration and transfer",
}
#: Wall seconds of each study in full mode with a warm cache, two at a time on 2 workers (the
#: 5-seed run of D66, 2026-12-18, on an idle Intel Xeon @ 2.00GHz, docs/benchmarks.md 9): the
#: plan's estimate of the studies.
STUDY_WALL_S = {"main_results": 215, "runtime_table": 80, "budget_shock": 192,
                "latency_robustness": 487, "ceiling": 754, "ablation": 433,
                "calibration_transfer": 63}
#: Longest first, so that parallel studies finish together (measured in full mode).
_SCHEDULE = ("ceiling", "ablation", "main_results", "latency_robustness", "calibration_transfer",
             "budget_shock", "runtime_table")


def check_checkout() -> None:
    """Refuse to run without the repository's ``scenarios/`` (an installed package alone)."""
    if not SCENARIOS.is_dir():
        raise UserError(f"{REPO}: reproduce needs the repository checkout (scenarios/); "
                        "install it with `pip install -e .` from a clone")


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


#: Training seeds per learned policy in a full reproduction (issue 12: results carry their
#: training-seed uncertainty) ...
TRAIN_SEEDS = 5
#: ... and with ``quick``: more than one, so that the quick run takes the multi-seed paths.
QUICK_TRAIN_SEEDS = 2


def _opts(name: str, out: Path, quick: bool, log: Callable[[str], None] | None) -> StudyOpts:
    return StudyOpts(out=out / name, quick=quick, workers=1, log=log,
                     train_seeds=QUICK_TRAIN_SEEDS if quick else TRAIN_SEEDS)


def study_scenarios(out_dir: Path, quick: bool, studies: Sequence[str],
                    log: Callable[[str], None] | None = None) -> list[Any]:
    """The scenarios the chosen studies run, as ``reproduce`` runs them (its training seeds):
    what it trains first, and what ``rarrl-des reproduce`` says it will train."""
    out = Path(out_dir).resolve()
    return [s for name in studies for s in MODULES[name].plan(_opts(name, out, quick, log))]


def _run_study(name: str, out: str, quick: bool) -> tuple[str, float]:
    """One study (in a worker process, or inline)."""
    t0 = time.perf_counter()
    MODULES[name].run(_opts(name, Path(out), quick, None))
    return name, time.perf_counter() - t0


def _run_studies(order: list[str], out: Path, quick: bool, workers: int,
                 progress: ProgressFactory | None, say: Callable[[str], None]) -> dict[str, float]:
    advance = progress("studies", len(order)) if progress else None
    study_times: dict[str, float] = {}
    for _i, (name, secs) in imap_unordered(_run_study, [(s, str(out), quick) for s in order], workers):
        study_times[name] = secs
        say(f"study {name} done in {secs:.0f} s")
        if advance:
            advance(1)
    return study_times


def reproduce(
    out_dir: str | os.PathLike[str],
    quick: bool = False,
    progress: ProgressFactory | None = None,
    *,
    workers: int = 2,
    studies: Sequence[str] | None = None,
    log: Callable[[str], None] | None = None,
    backend: str = "process",
    address: str | None = None,
) -> Path:
    """Run the studies into ``out_dir`` and return the path of its ``README.md``.

    The trainings run ``workers`` at a time on ``backend``: "process" (this machine) or "ray"
    (a local Ray instance, or the cluster at ``address``, whose workers must see the cache
    folder); the studies themselves run on this machine's process pool.

    ``progress(description, total)`` returns ``advance(n)``; it is advanced once per trained
    world and once per finished study. ``log`` receives one line per step (default: stderr).
    ``studies`` restricts the run to some of ``STUDIES``.
    """
    say = log or (lambda m: print(m, file=sys.stderr, flush=True))
    chosen = list(studies or STUDIES)
    unknown = [s for s in chosen if s not in STUDIES]
    if unknown:
        raise UserError(f"unknown stud{'y' if len(unknown) == 1 else 'ies'} {unknown}; choose from {list(STUDIES)}")
    check_backend(backend)
    check_checkout()
    out = claim_folder(Path(out_dir), "reproduce", "reproduce folder")  # never a user's folder
    t_start = time.perf_counter()
    times: dict[str, Any] = {"quick": quick, "workers": workers, "train_backend": backend,
                             "cpus": os.cpu_count(),
                             "load_at_start": _load(), "code": code_version()}
    with _cache_env(out) as cache:
        say(f"reproduce ({'quick' if quick else 'full'}) -> {out}; trained policies in {cache}")
        t0 = time.perf_counter()  # 1. training, every world at once
        scns = study_scenarios(out, quick, chosen, log)
        pretrain(scns, workers, log=say, progress=progress, backend=backend, address=address)
        times["training_s"] = time.perf_counter() - t0
        say(f"training done in {times['training_s']:.0f} s")
        t0 = time.perf_counter()  # 2. the studies
        study_times = _run_studies([s for s in _SCHEDULE if s in chosen], out, quick, workers,
                                   progress, say)
        times["studies_s"] = time.perf_counter() - t0
        times["study_s"] = {s: study_times[s] for s in chosen}
    times["total_s"] = time.perf_counter() - t_start
    times["cpu_s"] = _cpu_seconds()
    times["load_at_end"] = _load()
    write_json(out / "timing.json", times)
    readme = _write_index(out, chosen, quick, times, cache)
    say(f"all done in {times['total_s']:.0f} s: {readme}")
    return readme


def _load() -> list[float] | None:
    """The 1, 5 and 15 minute load averages (other work on the machine slows the run)."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except (AttributeError, OSError):  # pragma: no cover
        return None


def _cpu_seconds() -> float | None:
    """User + system CPU seconds of this process and its finished children (None if unknown)."""
    try:
        # here, not at the top: the module does not exist on Windows
        import resource
    except ImportError:  # pragma: no cover (Windows)
        return None
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _write_index(out: Path, chosen: Sequence[str], quick: bool, times: dict, cache: Path) -> Path:
    mode = "quick (smoke test: the numbers are not meaningful)" if quick else "full"
    cmd = "python analysis/reproduce_all.py" + (" --quick" if quick else "") + f" --out {out}"
    code = times["code"]
    parts = [f"# RARRL reproduction: {mode}", "", "```", cmd, "```", "",
             f"Total wall-clock time {times['total_s']:.0f} s (training {times['training_s']:.0f} s, "
             f"studies {times['studies_s']:.0f} s, {times['workers']} worker processes; "
             f"{times['cpu_s'] or float('nan'):.0f} CPU seconds in all). Trained "
             f"policies: `{cache}`. Code: `{code.get('path')}`, commit "
             f"`{code.get('commit', 'unknown')}` with "
             f"{code.get('modified_tracked_files', '?')} modified tracked file(s).", "",
             "| study | report | time (s) |", "|---|---|---:|"]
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
    vs = learned_vs_rules.compare(learned_vs_rules.reproduction_runs(out))
    if len(vs):
        atomic_write_text(out / "learned_vs_rules.csv", vs.to_csv(index=False))
        parts += ["## Learned policies against the stage rule and the best baseline", "",
                  learned_vs_rules.__doc__.split("\n\n", 1)[1].strip(), "",
                  learned_vs_rules.markdown(vs)]
    path = out / "README.md"
    atomic_write_text(path, "\n".join(parts))
    return path
