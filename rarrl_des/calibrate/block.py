"""The ``llm.latency`` block of a scenario, as YAML, from a calibration."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from ..errors import UserError
from ..traces import is_number
from .fit import FIT_DISTS, CalibrationReport

__all__ = ["BLOCK_DISTS", "latency_block"]

#: Every ``dist`` a latency block may name.
BLOCK_DISTS: tuple[str, ...] = (*FIT_DISTS, "empirical")


def latency_block(
    report: CalibrationReport,
    dist: str | None = None,
    *,
    path: str | os.PathLike[str] | None = None,
    column: str | None = None,
    indent: int = 0,
) -> str:
    """YAML ``latency:`` block for a scenario's ``llm:`` section.

    ``dist`` defaults to the best fit. Lognormal gives ``mean_s`` and ``p95_s`` of the fit,
    gamma and Weibull ``mean_s`` and ``std_s``; ``empirical`` replays the samples from ``path``
    (default: the report's source file; it is read relative to the scenario file) and
    ``column``. ``inflation`` and ``cv_scale`` are written at their neutral value 1.0.
    ``indent`` shifts the whole block right, e.g. 2 to paste it straight under ``llm:``.
    """
    dist = report.best if dist is None else dist
    if dist not in BLOCK_DISTS:
        raise UserError(f"unknown latency dist {dist!r}; choose one of {', '.join(BLOCK_DISTS)}")
    src = report.source or "samples"
    if dist == "empirical":
        trace = path if path is not None else report.source
        if trace is None:
            raise UserError("an empirical latency block needs the path of the trace file")
        head = f"# empirical replay of {report.n} samples (mean {report.mean:.4g} s); path is relative to the scenario file"
        body = {"dist": "empirical", "path": Path(trace).as_posix()}
        if column is not None:
            body["column"] = column
    else:
        f = report.fit(dist)
        head = (
            f"# {dist} fitted to {report.n} samples from {src} ({f.params_text()}; "
            f"KS {f.ks_stat:.3f}, AIC {f.aic:.1f}{', best' if dist == report.best else ''})"
        )
        body = {"dist": dist, "mean_s": _sig(f.mean)}
        if dist == "lognormal":
            body["p95_s"] = _sig(f.p95)
        else:
            body["std_s"] = _sig(f.std)
    body["inflation"] = 1.0
    body["cv_scale"] = 1.0
    lines = [head, "latency:"] + [f"  {k}: {_yaml_scalar(v)}" for k, v in body.items()]
    pad = " " * indent
    return "".join(f"{pad}{line}\n" for line in lines)


def _sig(x: float, digits: int = 4) -> float:
    return float(f"{x:.{digits}g}")


def _yaml_scalar(v: Any) -> str:
    if isinstance(v, float):
        return repr(v)
    s = str(v)
    # Quote strings that YAML would read as something else (numbers, booleans, null, syntax).
    plain = (
        s
        and not any(ch in s for ch in ":#{}[],&*!|>'\"%@`")
        and s.strip() == s
        and s.lower() not in {"true", "false", "yes", "no", "on", "off", "null", "~"}
        and not is_number(s)
    )
    return s if plain else json.dumps(s)
