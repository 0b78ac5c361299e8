"""The public Python surface: load a scenario, run it (into a run directory), the Gymnasium env.

    >>> from rarrl_des import load_scenario, run_scenario
    >>> scn = load_scenario("scenarios/budget_shock.yaml", ["evaluation.seeds=2"])
    >>> res = run_scenario(scn, "runs/bs")        # res.summary, res.episodes (DataFrames)

``run_scenario`` is where a run is composed: the plan and the episodes (``experiment``), then
the run directory (``report``), written atomically. ``experiment`` never writes one and
``report`` never runs anything.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from .experiment import Results
from .experiment import run_scenario as run_experiment
from .experiment.run import ProgressFactory
from .policies.factory import describe_params
from .report.rundir import RunContents, SeedPlan, prepare_out_dir, write_run_dir
from .rl.env import make_env
from .scenario import Scenario, load_scenario

__all__ = ["Results", "Scenario", "load_scenario", "make_env", "run_scenario"]


def run_scenario(
    scenario: Scenario,
    out_dir: str | Path | None = None,
    *,
    seeds: int | None = None,
    episodes: int | None = None,
    workers: int | None = None,
    progress: ProgressFactory | None = None,
    overwrite: bool = False,
    command: str = "",
    train_backend: str = "process",
    train_address: str | None = None,
) -> Results:
    """Run every policy x condition x seed x episode of ``scenario`` and summarize.

    ``seeds``, ``episodes``, ``workers`` default to the scenario's ``evaluation`` block.
    ``progress(description, total)`` returns a callback advanced by episodes done.
    With ``out_dir`` the run directory is written atomically: its temporary folder is made
    (and checked to be writable, an existing ``out_dir`` replaced only with ``overwrite`` and
    only if this tool wrote it) before anything runs, episode records stream into it, and it
    is renamed into place at the end; on any error or Ctrl-C it is removed, so the run
    directory either does not exist or is complete. ``command`` is recorded in ``report.md``.
    ``train_backend`` / ``train_address``: where missing learned policies train (``_pool``:
    "process", "serial", or "ray" at an address), ``workers`` at a time.
    """
    if out_dir is None:
        return run_experiment(scenario, seeds=seeds, episodes=episodes, workers=workers,
                              progress=progress, train_backend=train_backend,
                              train_address=train_address)
    out = Path(out_dir)
    tmp = prepare_out_dir(out, overwrite)  # refuse an existing or unwritable folder first
    try:
        res = run_experiment(scenario, seeds=seeds, episodes=episodes, workers=workers,
                             progress=progress, store_dir=tmp, record=True,
                             train_backend=train_backend, train_address=train_address)
        ev = scenario.evaluation
        contents = RunContents(
            name=scenario.name, description=scenario.description,
            scenario_yaml=scenario.to_yaml(), summary=res.summary, command=command,
            seeds=SeedPlan(ev.base_seed, seeds or ev.seeds, episodes or ev.episodes,
                           ev.validation_seeds, ev.validation_episodes),
            tuned={k: describe_params(v) for k, v in res.tuned.items()}, traces=res.traces)
        res.out_dir = write_run_dir(contents, out, overwrite=overwrite, tmp=tmp)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    res.episodes_path = res.out_dir / "episodes.parquet"
    return res
