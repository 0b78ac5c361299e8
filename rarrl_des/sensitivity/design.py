"""The design and the analysis: SALib's samplers and analyzers behind two functions.

``sample`` draws the study's points (Morris trajectories on a grid, or Saltelli's scheme on a
scrambled Sobol sequence), each a ``{path: value}`` in the parameters' own units (integer
parameters rounded); ``analyze`` turns one output per point into indices with SALib's
bootstrap intervals (95 %, half-widths), the same seed for both, so a study is reproducible.
SALib is an optional extra (``pip install 'rarrl-des[sensitivity]'``); it is imported here, when
a study samples or analyzes.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd

from ..errors import UserError
from .spec import StudySpec

__all__ = ["INDEX_COLUMNS", "analyze", "cell_count", "problem", "sample"]

#: The columns of ``indices.csv``: one row per output x parameter (x parameter for S2) x index.
INDEX_COLUMNS = ["output", "parameter", "index", "value", "conf"]


def _salib() -> Any:
    """SALib's sampler and analyzer modules, or a one-line error naming the extra."""
    try:
        # (an optional extra: imported only when a study samples or analyzes)
        from SALib.analyze import morris as morris_a
        from SALib.analyze import sobol as sobol_a
        from SALib.sample import morris as morris_s
        from SALib.sample import sobol as sobol_s
    except ImportError:
        raise UserError("rarrl-des sensitivity needs SALib, an optional extra: "
                        "pip install 'rarrl-des[sensitivity]'") from None
    return morris_s, sobol_s, morris_a, sobol_a


def problem(spec: StudySpec) -> dict[str, Any]:
    """SALib's problem: names, bounds and distributions of the parameters."""
    bounds, dists = [], []
    for p in spec.parameters:
        lo, hi = p.range
        if p.integer:  # each integer in the range gets an equal share of [lo - 0.5, hi + 0.5)
            lo, hi = round(lo) - 0.5, round(hi) + 0.5 - 1e-9
        if p.dist == "triangular":
            peak = (lo + hi) / 2 if p.mode is None else p.mode
            bounds.append([lo, hi, (peak - lo) / (hi - lo)])
            dists.append("triang")
        elif p.dist == "normal":
            bounds.append([lo, hi, (lo + hi) / 2 if p.mean is None else p.mean, p.sd])
            dists.append("truncnorm")
        else:
            bounds.append([lo, hi])
            dists.append("unif")
    return {"num_vars": len(spec.parameters), "names": [p.path for p in spec.parameters],
            "bounds": bounds, "dists": dists}


def cell_count(spec: StudySpec, method: str) -> int:
    """How many points ``sample`` draws (before any is drawn)."""
    d = len(spec.parameters)
    if method == "morris":
        return spec.morris.trajectories * (d + 1)
    return spec.sobol.n * ((2 * d + 2) if spec.sobol.second_order else (d + 2))


def sample(spec: StudySpec, method: str) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """The design matrix (points x parameters, as SALib drew it) and each point's
    ``{path: value}`` (integers rounded; floats to 12 significant digits, so that a point's
    scenario, and so its cell id, is the same on every machine)."""
    morris_s, sobol_s, _, _ = _salib()
    prob = problem(spec)
    if method == "morris":
        x = morris_s.sample(prob, spec.morris.trajectories, num_levels=spec.morris.levels,
                            seed=spec.seed)
    else:
        x = sobol_s.sample(prob, spec.sobol.n, calc_second_order=spec.sobol.second_order,
                           seed=spec.seed)
    points = []
    for row in x:
        pt: dict[str, Any] = {}
        for p, v in zip(spec.parameters, row, strict=True):
            if p.integer:  # (Morris' grid includes the ends of [lo - 0.5, hi + 0.5))
                pt[p.path] = int(min(max(round(v), round(p.range[0])), round(p.range[1])))
            else:
                pt[p.path] = float(f"{v:.12g}")
        points.append(pt)
    return x, points


def analyze(spec: StudySpec, method: str, x: np.ndarray, outputs: pd.DataFrame) -> pd.DataFrame:
    """One row per output x parameter x index (``INDEX_COLUMNS``): Morris mu*, mu and sigma
    (mu* with its interval), or Sobol S1, ST (and S2) with their intervals. An output that
    does not vary gets zeros (Sobol's ratios are undefined there)."""
    _, _, morris_a, sobol_a = _salib()
    prob = problem(spec)
    names = prob["names"]
    rows: list[dict[str, Any]] = []
    for out in outputs.columns:
        y = outputs[out].to_numpy(dtype=float)
        if not np.isfinite(y).all():
            raise UserError(f"output {out}: {int((~np.isfinite(y)).sum())} of {len(y)} cells "
                            "have no value (a policy that never ran?): indices need every cell")
        constant = bool(np.ptp(y) == 0)
        if method == "morris":
            res = morris_a.analyze(prob, x, y, num_levels=spec.morris.levels, seed=spec.seed)
            for i, n in enumerate(names):
                for idx, conf in (("mu_star", "mu_star_conf"), ("mu", None), ("sigma", None)):
                    c = math.nan if conf is None else 0.0 if constant else res[conf][i]
                    rows.append(_row(out, n, idx, 0.0 if constant else res[idx][i], c))
        else:
            res = None if constant else sobol_a.analyze(
                prob, y, calc_second_order=spec.sobol.second_order, seed=spec.seed)
            for i, n in enumerate(names):
                for idx in ("S1", "ST"):
                    rows.append(_row(out, n, idx, 0.0 if res is None else res[idx][i],
                                     0.0 if res is None else res[f"{idx}_conf"][i]))
            if spec.sobol.second_order:
                pairs = [(a, b) for a in range(len(names)) for b in range(a + 1, len(names))]
                for a, b in pairs:
                    rows.append(_row(out, f"{names[a]} x {names[b]}", "S2",
                                     0.0 if res is None else res["S2"][a][b],
                                     0.0 if res is None else res["S2_conf"][a][b]))
    return pd.DataFrame(rows, columns=INDEX_COLUMNS)


def _row(out: str, parameter: str, index: str, value: float, conf: float) -> dict[str, Any]:
    return {"output": out, "parameter": parameter, "index": index,
            "value": float(f"{float(value):.6g}"), "conf": float(f"{float(conf):.6g}")}
