"""``report.md`` for a run directory: the question, how the numbers were made, the tables,
the paired tests in words, and the figures; and the ``report.md`` page of a study."""

from __future__ import annotations

import os
from collections.abc import Sequence
from importlib.metadata import version
from pathlib import Path

import pandas as pd

from .._io import atomic_write_text
from .tables import (
    FLEET_COLUMNS,
    MISSING,
    SHOCK_COLUMNS,
    format_num,
    format_p,
    format_summary,
    significance_mark,
    table_legend,
    to_markdown,
)

#: Metrics the paired tests cover, with how a difference is written.
PAIRED_METRICS: tuple[tuple[str, str, str, float, int], ...] = (
    # (column, name, unit, scale, decimals)
    ("tsr", "TSR", " pp", 100.0, 1),
    ("time_s", "time", " s", 1.0, 1),
    ("llm_time_s", "LLM time", " s", 1.0, 1),
    ("tokens", "tokens", "", 1.0, 0),
)
_REPO_ROOT = Path(__file__).resolve().parents[2]

FigureSpec = str | os.PathLike[str] | tuple[str | os.PathLike[str], str]


def write_report(
    out_dir: str | os.PathLike[str],
    scenario_name: str,
    description: str,
    summary: pd.DataFrame,
    figures: Sequence[FigureSpec],
    notes: Sequence[str],
    command: str,
    seeds_info: str,
    *,
    spread: str = "se",
) -> Path:
    """Write ``out_dir/report.md`` atomically and return its path.

    ``figures`` are PNG paths (absolute, or relative to ``out_dir``), optionally as
    ``(path, caption)``; they are linked relative to ``out_dir``. ``notes`` become bullets.
    """
    out = Path(out_dir)
    parts: list[str] = [f"# {scenario_name}", ""]
    parts += ["## Question", "", (description or "").strip() or "_No description given._", ""]
    parts += ["## How this was produced", "", "```", command.strip(), "```", ""]
    parts += [f"Seeds: {seeds_info.strip()}" if seeds_info else "Seeds: not recorded.", ""]
    n_info = _counts(summary)
    if n_info:
        parts += [n_info, ""]
    parts += [f"rarrl-des {_version()}.", ""]
    parts += _results_section(summary, spread)
    if figures:
        parts += ["## Figures", ""]
        for spec in figures:
            fig_path, caption = spec if isinstance(spec, tuple) else (spec, None)
            link = _relative(Path(fig_path), out)
            caption = caption or _caption(Path(fig_path))
            parts += [f"![{caption}]({link})", "", f"*{caption}.*", ""]
    if notes:
        parts += ["## Notes", ""]
        parts += [f"- {n.strip()}" for n in notes if n and n.strip()]
        parts += [""]
    parts += ["## Definitions", ""]
    parts += [
        f"Every metric (TSR, EL, Time, LLM-Time, Tok, RF/RI, RE, the shock splits) and "
        f"every spread is defined in {_metrics_link(out)}.",
        "",
    ]
    return atomic_write_text(out / "report.md", "\n".join(parts))


def _results_section(summary: pd.DataFrame, spread: str) -> list[str]:
    """The tables (all metrics, the shock split, the fleet), tuned parameters, paired tests."""
    parts = ["## Results", ""]
    if summary.empty:
        return parts + ["_The summary is empty._", ""]
    parts += [to_markdown(format_summary(summary, spread=spread)), ""]
    legend = table_legend(summary, spread=spread)
    if legend:
        parts += [legend[0].upper() + legend[1:], ""]
    shock = [c for c in SHOCK_COLUMNS if c in summary.columns]
    if shock:
        parts += ["### Before and after the budget shock", ""]
        parts += [to_markdown(format_summary(summary, ["policy", "condition", *shock],
                                             spread=spread)), ""]
        parts += [
            "RI counts reasoning invocations per episode in each part; the think rate "
            "is the fraction of decision steps that thought.",
            "",
        ]
    fleet = [c for c in FLEET_COLUMNS if c in summary.columns]
    if fleet:
        parts += ["### Fleet", ""]
        parts += [to_markdown(format_summary(summary, ["policy", "condition", *fleet],
                                             spread=spread)), ""]
    parts += _training_seeds_section(summary)
    parts += ["## Tuned parameters", ""]
    parts += _tuned_section(summary)
    parts += ["## Paired tests", ""]
    parts += _paired_section(summary)
    return parts


def _training_seeds_section(summary: pd.DataFrame) -> list[str]:
    """Learned rows: TSR and return with their crossed 95% intervals, and how far the
    training seeds agree (min - max over training seeds, and the spread max - min)."""
    if "tsr_ci_low" not in summary.columns:
        return []
    rows = summary[summary["n_train_seeds"].notna()]
    if rows.empty:
        return []

    def span(r, m: str, scale: float, dec: int) -> str:
        lo, hi = (format_num(r[f"{m}_train_{k}"], scale=scale, decimals=dec) for k in ("min", "max"))
        return f"{lo} – {hi} ({format_num(r[f'{m}_train_spread'], scale=scale, decimals=dec)})"

    def ci(r, m: str, scale: float, dec: int) -> str:
        lo, hi = (format_num(r[f"{m}_ci_{k}"], scale=scale, decimals=dec) for k in ("low", "high"))
        return f"{format_num(r[m], scale=scale, decimals=dec)} [{lo}, {hi}]"

    lines = ["| Policy | Condition | Training seeds | TSR (%) [95% CI] | TSR over seeds, "
             "min – max (spread) | Return [95% CI] | Return over seeds, min – max (spread) |",
             "|---|---|---:|---:|---:|---:|---:|"]
    for _, r in rows.iterrows():
        lines.append(f"| {r['policy']} | {r['condition']} | {int(r['n_train_seeds'])} | "
                     f"{ci(r, 'tsr', 100.0, 1)} | {span(r, 'tsr', 100.0, 1)} | "
                     f"{ci(r, 'return', 1.0, 3)} | {span(r, 'return', 1.0, 3)} |")
    return ["### Training seeds", "", "\n".join(lines), "",
            "Learned rows pool the episodes of every training seed. The intervals are crossed: "
            "over training seeds and the test episodes they all play (docs/metrics.md, "
            "\"Training seeds\"); min – max: each training seed's own TSR and return.", ""]


def _counts(summary: pd.DataFrame) -> str:
    bits = []
    for col, what in (("n_seeds", "seeds"), ("n_episodes", "episodes")):
        if col in summary.columns and not summary.empty:
            vals = sorted({int(v) for v in summary[col].dropna()})
            if vals:
                shown = str(vals[0]) if len(vals) == 1 else f"{vals[0]}–{vals[-1]}"
                bits.append(f"{shown} {what}")
    return ("Each (policy, condition) row: " + ", ".join(bits) + ".") if bits else ""


def _tuned_section(summary: pd.DataFrame) -> list[str]:
    if "params" not in summary.columns:
        return ["No tuned parameters recorded.", ""]
    df = summary.assign(params=summary["params"].fillna("").astype(str).str.strip())
    df = df[df["params"] != ""]
    if df.empty:
        return ["No policy has tuned parameters.", ""]
    rows = []
    for pol in pd.unique(df["policy"]):
        sub = df[df["policy"] == pol]
        every_row = len(sub) == int((summary["policy"] == pol).sum())
        if sub["params"].nunique() == 1 and every_row:
            rows.append({"Policy": pol, "Condition": "all", "Parameters": sub["params"].iloc[0]})
        else:
            for _, r in sub.iterrows():
                rows.append(
                    {
                        "Policy": pol,
                        "Condition": r.get("condition", MISSING),
                        "Parameters": r["params"],
                    }
                )
    return [
        to_markdown(pd.DataFrame(rows)),
        "",
        "Chosen on the validation seeds; every number above comes from the test seeds.",
        "",
    ]


def _paired_section(summary: pd.DataFrame) -> list[str]:
    metrics = [m for m in PAIRED_METRICS if f"p_{m[0]}" in summary.columns and m[0] in summary]
    if not metrics or "reference" not in summary.columns:
        return ["No paired tests recorded.", ""]
    df = summary if "condition" in summary.columns else summary.assign(condition="default")
    lines: list[str] = []
    for cond in pd.unique(df["condition"]):
        sub = df[df["condition"] == cond]
        refs = [r for r in pd.unique(sub["reference"].dropna())]
        if not refs:
            continue
        ref = str(refs[0])
        ref_rows = sub[sub["policy"].astype(str) == ref]
        lines += [f"**{cond}** (reference `{ref}`)", ""]
        if ref_rows.empty:
            lines += [f"- the reference policy `{ref}` has no row in this condition.", ""]
            continue
        base = ref_rows.iloc[0]
        others = sub[sub["policy"].astype(str) != ref]
        if others.empty:
            lines += ["- no other policy.", ""]
            continue
        for _, row in others.iterrows():
            diffs = []
            for col, name, unit, scale, dec in metrics:
                d = round((float(row[col]) - float(base[col])) * scale, dec) + 0.0  # no -0.0
                p = row[f"p_{col}"]
                mark = significance_mark(p)
                diffs.append(
                    f"{name} {d:+,.{dec}f}{unit} ({format_p(p)}{' ' + mark if mark else ''})"
                )
            lines.append(f"- `{row['policy']}` − `{ref}`: " + "; ".join(diffs))
        lines.append("")
    lines += [
        "Differences are policy minus reference on the same episode seeds (common random "
        "numbers); p-values from the paired t-test recorded in the summary. `*` p < 0.05, "
        "`**` p < 0.01; with several comparisons, read single marks with care.",
        "",
    ]
    return lines


def _relative(path: Path, out_dir: Path) -> str:
    if not path.is_absolute():
        return path.as_posix()
    try:
        return Path(os.path.relpath(path.resolve(), out_dir.resolve())).as_posix()
    except ValueError:  # another drive (Windows)
        return path.as_posix()


def _caption(path: Path) -> str:
    words = path.stem.replace("_", " ").replace("-", " ").strip()
    for short, long in (("tsr", "TSR"), ("llm", "LLM"), (" vs ", " vs. ")):
        words = words.replace(short, long)
    return words[:1].upper() + words[1:] if words else path.name


def _metrics_link(out_dir: Path) -> str:
    doc = _REPO_ROOT / "docs" / "metrics.md"
    if (_REPO_ROOT / "pyproject.toml").exists():
        try:
            out_abs = out_dir.resolve()
            if out_abs.is_relative_to(_REPO_ROOT):
                return f"[docs/metrics.md]({Path(os.path.relpath(doc, out_abs)).as_posix()})"
        except ValueError:
            pass
    return "[docs/metrics.md](docs/metrics.md) of the rarrl-des repository"


def _version() -> str:
    try:
        return version("rarrl-des")
    except Exception:  # not installed (source tree on sys.path)
        return "(version unknown)"


def study_markdown(title: str, question: str, command: str, sections: Sequence[str],
                   figures: Sequence[tuple[str, str]], runs: Sequence[tuple[str, str]],
                   notes: Sequence[str] = (), elapsed_s: float | None = None) -> str:
    """A study's ``report.md``: the question, the command, each run directory (its relative
    path and its seeds in words), notes, the tables' Markdown blocks, figures with captions."""
    parts = [f"# {title}", "", question.strip(), "", "## Command", "", "```", command, "```", ""]
    parts += ["## Runs and seeds", ""]
    for run_rel, seeds in runs:
        parts.append(f"- [`{run_rel}`]({run_rel}/report.md) (`{run_rel}/scenario.resolved.yaml`): {seeds}")
    parts.append("")
    if notes:
        parts += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    parts += ["## Tables", ""]
    for s in sections:
        parts += [s, ""]
    if figures:
        parts += ["## Figures", ""]
        for fn, cap in figures:
            parts += [f"![{cap}]({fn})", "", f"*{cap}*", ""]
    if elapsed_s is not None:
        parts += [f"_Wall-clock time of this study: {elapsed_s:.0f} s._", ""]
    return "\n".join(parts)
