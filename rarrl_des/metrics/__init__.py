"""Metrics of DESIGN.md 6 from episode records (docs/metrics.md defines each exactly).

``summary``: a run's summary rows; ``studies``: spreads over seeds and paired differences
that the studies report; ``training_seeds``: uncertainty over the training seeds of learned
policies (interquartile mean, crossed intervals, probability of improvement, McNemar,
Holm); ``crossed``: intervals over training seeds and shared test episodes, and the power
calculation.
"""

from .crossed import crossed_interval, episodes_for_paired_difference
from .studies import SEED_METRICS, EpisodeMetric, paired_diff, per_seed
from .summary import (
    PAIRED,
    episode_re,
    paired_difference,
    paired_pvalue,
    summarize,
    summarize_group,
)
from .training_seeds import (
    holm,
    improvement_over,
    iqm,
    mcnemar_exact,
    probability_of_improvement,
    seed_statistics,
)

__all__ = [
    "PAIRED", "SEED_METRICS", "EpisodeMetric", "crossed_interval", "episode_re",
    "episodes_for_paired_difference", "holm", "improvement_over", "iqm",
    "mcnemar_exact", "paired_diff", "paired_difference", "paired_pvalue", "per_seed",
    "probability_of_improvement", "seed_statistics", "summarize",
    "summarize_group",
]
