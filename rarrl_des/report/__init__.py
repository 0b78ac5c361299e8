"""The report layer, a pure writer: tables (markdown, CSV, console), figures (PNG),
``report.md``, one episode's files and the run directory.

It writes what it is given and never runs a simulation or a training: timelines are drawn from
episodes recorded while they ran. Imports only ``metrics``, ``_io`` and ``errors`` of the
package.
"""

from .console import console_table
from .episode import trace_table, write_episode
from .figures import (
    plot_condition_change,
    plot_heatmap,
    plot_learning_curve,
    plot_lines,
    plot_metric_bars,
    plot_timeline,
    plot_tsr_vs_tokens,
    policy_colors,
)
from .markdown import write_report
from .recompute import recompute_report
from .rundir import RunContents, SeedPlan, write_run_dir
from .tables import (
    format_num,
    format_pm,
    format_summary,
    significance_mark,
    to_markdown,
    write_csv,
    write_table,
)

__all__ = ["RunContents", "SeedPlan", "console_table", "format_num", "format_pm",
           "format_summary", "recompute_report", "significance_mark", "to_markdown", "trace_table",
           "write_csv", "write_episode", "write_report", "write_run_dir", "write_table",
           # figures
           "plot_condition_change", "plot_heatmap", "plot_learning_curve", "plot_lines",
           "plot_metric_bars", "plot_timeline", "plot_tsr_vs_tokens", "policy_colors"]
