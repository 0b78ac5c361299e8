"""From the sweep's rows (one per cell x policy x condition) to one row per cell: the
parameters, each output, and each decision (its value, and the number its indices read).

A stage decision is the tuned stage rule's action at the stage (``<policy>.<stage>.action``)
and 1 or 0 as that action is one of the decision's ``actions`` (``<policy>.<stage>``); a
k decision is the fixed rule's tuned k (``<policy>.k``).
"""

from __future__ import annotations

import re
from typing import Any

import pandas as pd

from ..errors import UserError
from .spec import DecisionSpec, OutputSpec
from .study import Study, counted_actions, output_specs

__all__ = ["index_columns", "parse_params", "samples_frame"]

_PARAM = re.compile(r"(?:^|, )(\w+)=")


def parse_params(text: str) -> dict[str, str]:
    """The ``params`` column (``search=ACT, pick=THINK(verifier,2), ...``) as a mapping."""
    if not isinstance(text, str) or not text:
        return {}
    marks = list(_PARAM.finditer(text))
    out = {}
    for m, nxt in zip(marks, [*marks[1:], None], strict=True):
        out[m.group(1)] = text[m.end(): nxt.start() if nxt is not None else len(text)]
    return out


def _condition(study: Study, o: OutputSpec | DecisionSpec, frame: pd.DataFrame) -> str:
    if o.condition is not None:
        return o.condition
    return str(frame["condition"].iloc[0])


def samples_frame(study: Study, frame: pd.DataFrame) -> pd.DataFrame:
    """One row per cell (in the order of the points): cell, cell_id, each parameter's value,
    each output and decision. A cell missing from ``frame`` (it failed) has no outputs."""
    cells = study.cells
    rows: list[dict[str, Any]] = [{"cell": c.index, "cell_id": c.cell_id, **c.values}
                                  for c in cells]
    if frame.empty:
        return pd.DataFrame(rows)
    by = {key: df for key, df in frame.groupby(["cell", "policy", "condition"], sort=False)}
    for row in rows:
        for o in output_specs(study):
            got = by.get((row["cell"], o.policy, _condition(study, o, frame)))
            if got is None:
                continue
            r = got.iloc[0]
            if isinstance(o, OutputSpec):
                row[o.name] = float(r[o.metric])
            elif o.stage is None:
                row[o.name] = int(parse_params(r["params"])["k"])
            else:
                action = parse_params(r["params"]).get(o.stage, "ACT")
                row[f"{o.name}.action"] = action
                row[o.name] = int(action in counted_actions(o))
    return pd.DataFrame(rows)


def index_columns(study: Study, samples: pd.DataFrame) -> pd.DataFrame:
    """The numeric outputs the indices read, one column each, every cell present."""
    names = [o.name for o in output_specs(study)]
    missing = [n for n in names if n not in samples.columns]
    if missing:
        raise UserError(f"{study.path}: outputs: {missing[0]!r} is in no cell's results")
    return samples[names].astype(float)
