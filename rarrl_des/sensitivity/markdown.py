"""``sensitivity.md``: what the study ran, each output's ranking of the parameters, the figures."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from .._io import atomic_write_text
from .study import Study

__all__ = ["ranking", "write_markdown"]


def ranking(indices: pd.DataFrame, output: str, method: str) -> pd.DataFrame:
    """One output's parameters, most influential first (Morris: mu*; Sobol: ST), with the
    index values and their 95 % half-widths as columns."""
    sub = indices[(indices["output"] == output) & (indices["index"] != "S2")]
    wide = sub.pivot_table(index="parameter", columns="index", values="value", sort=False)
    conf = sub.pivot_table(index="parameter", columns="index", values="conf", sort=False)
    key = "mu_star" if method == "morris" else "ST"
    order = wide[key].sort_values(ascending=False, kind="stable").index
    cols = ["mu_star", "sigma"] if method == "morris" else ["S1", "ST"]
    out = pd.DataFrame(index=order)
    for c in cols:
        out[c] = wide.loc[order, c]
        out[f"{c}_conf"] = conf.loc[order, c] if c in conf.columns else float("nan")
    return out


def _cell(v: float, c: float) -> str:
    return f"{v:.3g}" if pd.isna(c) else f"{v:.3g} ± {c:.2g}"


def write_markdown(out: Path, study: Study, samples: pd.DataFrame, indices: pd.DataFrame,
                   figures: list[str], backend: str) -> Path:
    """Write ``sensitivity.md`` into ``out``."""
    lines = [f"# Sensitivity study: {study.name}", ""]
    if study.spec.description:
        lines += [study.spec.description.strip(), ""]
    ev = study.base.evaluation
    lines += [
        f"- study file: `{study.path}`; base scenario: `{study.base.source}`",
        f"- method: {study.size_text()}: {len(study.cells)} cells "
        f"({len({c.cell_id for c in study.cells})} distinct){' (--quick)' if study.quick else ''},"
        f" run on the {backend} backend",
        f"- every cell: test seeds {ev.base_seed}..{ev.base_seed + ev.seeds - 1} x {ev.episodes} "
        "episodes, the same seeds in every cell (common random numbers); tuned baselines tuned "
        "in each cell on its validation seeds",
        f"- sampler and bootstrap seed {study.spec.seed}; intervals are SALib's 95 % bootstrap "
        "half-widths", "", "## Parameters", "", "| parameter | range | distribution |",
        "|---|---|---|"]
    for p in study.spec.parameters:
        dist = p.dist + (" (integer)" if p.integer else "")
        lines.append(f"| `{p.path}` | [{p.range[0]:g}, {p.range[1]:g}] | {dist} |")
    cols = ["mu*", "sigma"] if study.method == "morris" else ["S1", "ST"]
    for o in [*study.spec.outputs, *study.spec.decisions]:
        r = ranking(indices, o.name, study.method)
        y = samples[o.name].astype(float)
        lines += ["", f"## {o.name}", "", f"over the cells: mean {y.mean():.4g}, "
                  f"min {y.min():.4g}, max {y.max():.4g}", "",
                  f"| parameter | {' | '.join(cols)} |", "|---" * (len(cols) + 1) + "|"]
        keys = ["mu_star", "sigma"] if study.method == "morris" else ["S1", "ST"]
        for name, row in r.iterrows():
            lines.append(f"| `{name}` | " + " | ".join(_cell(row[k], row[f"{k}_conf"])
                                                      for k in keys) + " |")
    lines += ["", "## Figures", ""] + [f"![{f}]({f})" for f in figures]
    lines += ["", "Files: `samples.parquet` (one row per cell), `indices.csv` (every index "
              "with its interval), `sweep/` (the cells; re-running resumes)."]
    return atomic_write_text(out / "sensitivity.md", "\n".join(lines) + "\n")
