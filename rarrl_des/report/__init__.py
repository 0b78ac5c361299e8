"""Tables (markdown, CSV, console) and figures (PNG) from results; ``report.md``."""

from rarrl_des.report.figures import (
    plot_heatmap,
    plot_lines,
    plot_metric_bars,
    plot_timeline,
    plot_tsr_vs_tokens,
    policy_colors,
)
from rarrl_des.report.markdown import write_report
from rarrl_des.report.tables import (
    console_table,
    format_summary,
    significance_mark,
    to_markdown,
    write_csv,
)

__all__ = [
    "console_table",
    "format_summary",
    "plot_heatmap",
    "plot_lines",
    "plot_metric_bars",
    "plot_timeline",
    "plot_tsr_vs_tokens",
    "policy_colors",
    "significance_mark",
    "to_markdown",
    "write_csv",
    "write_report",
]
