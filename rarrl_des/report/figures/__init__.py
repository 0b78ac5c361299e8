"""Figures from results (PNG, matplotlib's Agg backend, no pyplot state).

Every function builds its own ``Figure``, writes the PNG atomically and returns the path.
``style`` (colours, markers, saving), ``summary`` (the run directory's summary figures),
``timeline`` (recorded episodes as a Gantt chart), ``charts`` (lines and heat maps for sweeps,
studies and training).
"""

from .change import plot_condition_change
from .charts import plot_heatmap, plot_learning_curve, plot_lines
from .style import condition_markers, policy_colors
from .summary import plot_metric_bars, plot_tsr_vs_tokens
from .timeline import plot_timeline

__all__ = ["condition_markers", "plot_condition_change", "plot_heatmap", "plot_learning_curve",
           "plot_lines", "plot_metric_bars", "plot_timeline", "plot_tsr_vs_tokens", "policy_colors"]
