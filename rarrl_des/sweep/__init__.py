"""Parameter sweeps: a grid (or list, or zip) of scenario variants, run on a backend, resumable.

A sweep file names a base scenario and the keys to vary::

    base: ../runtime_delivery.yaml        # relative to the sweep file
    set: {fleet.robots: 4}                # optional overrides of the base
    grid:                                 # or list: [{key: value, ...}, ...], or zip: {key: [...]}
      llm.latency.inflation: [1.0, 1.5, 2.0]
      llm.concurrency: [1, 2]

Keys are the dotted paths of ``--set`` (list items as ``budget.shocks[0].fraction``). Each
*cell* is the base scenario with the cell's values applied; every cell is validated (schema
and world) before anything runs. A cell runs every policy x condition of its scenario
(``run_scenario``, tuned baselines tuned on the cell's own validation seeds) and gives one
summary row per policy x condition.

The sweep folder::

    sweep.json            manifest: the sweep file, settings, and every cell (values and id)
    sweep.source.yaml     a copy of the sweep file
    cells/<cell_id>.parquet   one file per finished cell (written to a temporary file, then renamed)
    sweep.parquet, sweep.csv  one row per cell x policy x condition: swept values + summary
    failures.csv          cells that raised (values, seeds, error, traceback), if any
    plots/*.png           TSR, time, tokens and queue wait against the swept parameters
    sweep.md              what was run and the figures

``cell_id`` is a hash of the cell's resolved scenario (seeds and episodes included), so a
re-run into the same folder skips finished cells, and a resumed sweep gives exactly the
results of an uninterrupted one: each cell's seeds come from its scenario, never from the
order in which cells happen to run, and results are assembled in cell order.

Modules, bottom first: ``spec`` (the sweep file's schema, reading it), ``cells`` (cells, their
ids, ``load_sweep``), ``store`` (the resumable folder), ``plots`` (figures through
``report.figures``), ``markdown`` (``sweep.md``), ``preview`` (the plan: cells, episodes, rough
time), ``run`` (``run_sweep`` on the one process pool), ``command`` (``sweep_command``, the body of ``rarrl-des sweep``).
"""

from .._pool import BACKENDS
from ..errors import SweepCellsFailed, SweepError
from .cells import Cell, Sweep, cell_id_of, load_sweep
from .command import sweep_command
from .plots import PLOT_METRICS, write_plots
from .run import ProgressFactory, run_sweep
from .spec import SweepSpec

__all__ = [
    "BACKENDS", "PLOT_METRICS", "Cell", "ProgressFactory", "Sweep", "SweepCellsFailed",
    "SweepError", "SweepSpec", "cell_id_of", "load_sweep", "run_sweep", "sweep_command",
    "write_plots",
]
