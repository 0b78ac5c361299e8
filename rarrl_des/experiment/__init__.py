"""Policies x conditions x seeds x episodes -> episode records -> summary.

Modules, in the order a run uses them: ``plan`` (the conditions resolved once, the policies
and their candidates, the world configs built once per condition and variant, the jobs),
``run`` (tuning on validation seeds, evaluation on test seeds, serially or in the process
pool, batched for deterministic learned policies), ``store`` (episode records in memory or
streamed to parquet; ``Results``), ``trace`` (one episode's event log). Writing a run
directory is the report's job (``rarrl_des.api.run_scenario`` composes the two).
"""

from .plan import MAX_JOB_EPISODES, Job, PolicyPlan, RunPlan, make_plan
from .run import EVAL_BATCH, JobResult, run_job, run_scenario
from .store import NOT_SUMMARIZED, EpisodeSink, Results
from .trace import EpisodeTrace, trace_episode

__all__ = [
    "EVAL_BATCH",
    "MAX_JOB_EPISODES",
    "NOT_SUMMARIZED",
    "EpisodeSink",
    "EpisodeTrace",
    "Job",
    "JobResult",
    "PolicyPlan",
    "Results",
    "RunPlan",
    "make_plan",
    "run_job",
    "run_scenario",
    "trace_episode",
]
