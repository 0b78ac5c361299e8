"""The public Python surface: load a scenario, run it (into a run directory), the Gymnasium env.

    >>> import logging; logging.basicConfig(level=logging.INFO)   # to see the plan and progress
    >>> from rarrl_des import load_scenario, run_scenario
    >>> scn = load_scenario("scenarios/budget_shock.yaml", ["evaluation.seeds=2"])
    >>> res = run_scenario(scn, "runs/bs")        # res.summary, res.episodes (DataFrames)

``run_scenario`` is where a run is composed: the plan and the episodes (``experiment``), then
the run directory (``report``), written atomically. ``experiment`` never writes one and
``report`` never runs anything. Before anything runs, the plan (what will be trained, how many
episodes, roughly how long) goes to ``on_plan`` or to the ``rarrl_des`` logger; progress goes
to ``progress`` or, as periodic lines, to the same logger.
"""

from __future__ import annotations

import logging
import os
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from . import envs as _envs  # noqa: F401 - registers the gymnasium ids of the shipped tasks
from ._pool import check_backend
from ._progress import periodic_progress
from .experiment import Results
from .experiment.plan import make_plan
from .experiment.preview import Preview, check_fits, learned_records, preview
from .experiment.run import ProgressFactory, run_plan
from .policies.factory import describe_params
from .report.requests import write_request_summary
from .report.rundir import RunContents, SeedPlan, prepare_out_dir, write_run_dir
from .rl.env import make_env
from .rl.spec import check_randomize
from .scenario import Scenario, load_scenario

__all__ = ["Results", "Scenario", "load_scenario", "make_env", "run_scenario"]

log = logging.getLogger("rarrl_des")


def _log_plan(pv: Preview) -> None:
    for line in pv.lines():
        log.info("plan: %s", line)


def _contents(plan, res: Results, command: str) -> RunContents:
    """What the run directory of ``plan``'s results holds (``report.rundir``)."""
    scenario, ev = plan.scenario, plan.scenario.evaluation
    return RunContents(
        name=scenario.name, description=scenario.description,
        scenario_yaml=scenario.to_yaml(), summary=res.summary, command=command,
        seeds=SeedPlan(ev.base_seed, plan.seeds, plan.episodes,
                       ev.validation_seeds, ev.validation_episodes),
        tuned={k: describe_params(v) for k, v in res.tuned.items()}, traces=res.traces,
        chosen=res.tuned, learned=learned_records(plan), eval_overrides=plan.eval_overrides)


def _checked(scenario: Any) -> Scenario:
    """``run_scenario``'s scenario: a path is loaded (it gave an AttributeError, issue 30),
    anything else but a ``Scenario`` refused; its randomize ranges checked before the plan."""
    if isinstance(scenario, (str, os.PathLike)):
        scenario = load_scenario(scenario)
    elif not isinstance(scenario, Scenario):
        raise TypeError(f"run_scenario: scenario must be a Scenario or the path of a scenario "
                        f"file, got {type(scenario).__name__}")
    if any(p.is_learned and not p.checkpoint for p in scenario.policies):
        check_randomize(scenario)
    return scenario


def run_scenario(
    scenario: Scenario | str | Path,
    out_dir: str | Path | None = None,
    *,
    seeds: int | None = None,
    episodes: int | None = None,
    workers: int | None = None,
    progress: ProgressFactory | None = None,
    overwrite: bool = False,
    command: str = "",
    eval_overrides: Sequence[str] = (),
    on_plan: Callable[[Preview], None] | None = None,
    slo_e2el_ms: float | None = None,
    train_backend: str = "process",
    train_address: str | None = None,
) -> Results:
    """Run every policy x condition x seed x episode of ``scenario`` (or its file) and summarize.

    ``seeds``, ``episodes``, ``workers`` default to the scenario's ``evaluation`` block
    (workers at most one per CPU). ``eval_overrides`` (``key=value``, as ``--eval-set``)
    change only the evaluation worlds: learned policies are trained and baselines tuned on
    the scenario as given. ``on_plan(preview)`` hears the plan before anything runs (default:
    logged); a run too big for the memory or the disk is refused first (``UserError``).
    ``progress(description, total)`` returns a callback advanced by episodes done (default:
    periodic lines on the ``rarrl_des`` logger).
    With ``out_dir`` the run directory is written atomically: its temporary folder is made
    (and checked to be writable, an existing ``out_dir`` replaced only with ``overwrite`` and
    only if this tool wrote it) before anything runs, episode records stream into it, and it
    is renamed into place at the end; on any error or Ctrl-C it is removed, so the run
    directory either does not exist or is complete. ``command`` is recorded in ``report.md``.
    The run directory also gets ``requests.parquet`` (one row per LLM call of the test
    episodes) and ``latency_summary.json`` (``report.requests``; ``slo_e2el_ms``: its goodput).
    ``train_backend`` / ``train_address``: where missing learned policies train (``_pool``:
    "process", "serial", or "ray" at an address), ``workers`` at a time.
    """
    scenario = _checked(scenario)
    check_backend(train_backend)  # before the plan is said
    plan = make_plan(scenario, seeds, episodes, workers, eval_overrides)
    pv = preview(plan)
    out = None if out_dir is None else Path(out_dir)
    check_fits(pv, out)
    if progress is None:
        progress = periodic_progress(log.info)
    train = dict(train_backend=train_backend, train_address=train_address)
    if out is None:
        (on_plan or _log_plan)(pv)
        return run_plan(plan, progress=progress, **train)
    tmp = prepare_out_dir(out, overwrite)  # refuse an existing or unwritable folder first
    try:
        (on_plan or _log_plan)(pv)  # after the checks: a refused run prints only its error
        res = run_plan(plan, progress=progress, store_dir=tmp, record=True, requests=True,
                       **train)
        write_request_summary(tmp, slo_e2el_ms)
        res.out_dir = write_run_dir(_contents(plan, res, command), out, overwrite=overwrite,
                                    tmp=tmp)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    res.episodes_path = res.out_dir / "episodes.parquet"
    return res
