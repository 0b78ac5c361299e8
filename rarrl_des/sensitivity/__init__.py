"""Global sensitivity analysis: which uncertain parameter moves an outcome, or a decision.

A study file names a base scenario, the uncertain parameters (``--set`` paths, each a range
and a distribution in it), the outputs (a policy's summary metric; a tuned rule's decision)
and the method (Morris screening or Sobol indices) with its sample size::

    base: ../runtime_delivery.yaml
    set: {conditions: []}
    parameters:
      - {path: llm.latency.inflation, range: [1, 3]}
      - {path: llm.concurrency, range: [1, 4], integer: true}
    outputs:
      - {policy: always, metric: time_s}
    decisions:
      - {policy: stage_rule, stage: pick, actions: ["THINK(verifier,2)"]}
    method: morris
    morris: {trajectories: 10, levels: 4}

SALib draws the points; each point is one cell of a sweep (``sweep``: validated up front,
resumable, identical on every backend, the same seeds in every cell); SALib's analyzers give
the indices with bootstrap intervals. Modules, bottom first: ``spec`` (the file's schema),
``design`` (SALib: sampling, analysis), ``study`` (``load_study``: points -> cells),
``outputs`` (cells' rows -> one row per cell), ``known`` (the Ishigami function as a stand-in
scenario), ``plots``, ``markdown``, ``run`` (``run_study``), ``command`` (the plan and
``rarrl-des sensitivity``). docs/sensitivity.md is the user's page.
"""

from .command import sensitivity_command, study_plan
from .known import ISHIGAMI_S1, ISHIGAMI_ST, ishigami_cell
from .run import run_study
from .spec import StudySpec, read_study
from .study import Study, load_study

__all__ = ["ISHIGAMI_S1", "ISHIGAMI_ST", "Study", "StudySpec", "ishigami_cell", "load_study",
           "read_study", "run_study", "sensitivity_command", "study_plan"]
