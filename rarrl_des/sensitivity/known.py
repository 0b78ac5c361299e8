"""A known answer through the study's code path: the Ishigami function as a "scenario".

``ishigami_cell`` stands in for the simulator (``run_sweep(..., evaluate=...)``): it reads three
keys of the cell's scenario, maps each from its range onto [-pi, pi] and returns a summary
row per policy of the scenario (each policy's ``return`` is the function's value)

    f(x) = sin x1 + a sin^2 x2 + b x3^4 sin x1,   a = 7, b = 0.1,

whose Sobol indices are known analytically (Ishigami and Homma 1990): S1 = (0.3139, 0.4424,
0), ST = (0.5576, 0.4424, 0.2437). Everything else (sampling, cells, the resumable store, the
backends, the analysis) is the study's own.
"""

from __future__ import annotations

import math

import pandas as pd

from ..scenario import Scenario, get_path

__all__ = ["ISHIGAMI_KEYS", "ISHIGAMI_S1", "ISHIGAMI_ST", "ishigami_cell"]

#: The scenario keys read as x1, x2, x3, and the range of each that maps onto [-pi, pi].
ISHIGAMI_KEYS = (("llm.latency.inflation", (1.0, 1.0 + 2 * math.pi)),
                 ("llm.latency.cv_scale", (1.0, 1.0 + 2 * math.pi)),
                 ("task.deadline_s", (10.0, 10.0 + 2 * math.pi)))
_A, _B = 7.0, 0.1
_V = _A ** 2 / 8 + _B * math.pi ** 4 / 5 + _B ** 2 * math.pi ** 8 / 18 + 0.5
_V1 = 0.5 * (1 + _B * math.pi ** 4 / 5) ** 2
_V2 = _A ** 2 / 8
_V13 = _B ** 2 * math.pi ** 8 * (1 / 18 - 1 / 50)
#: The analytic first-order and total indices of x1, x2, x3.
ISHIGAMI_S1 = (_V1 / _V, _V2 / _V, 0.0)
ISHIGAMI_ST = ((_V1 + _V13) / _V, _V2 / _V, _V13 / _V)


def ishigami_cell(scn: Scenario) -> pd.DataFrame:
    """The Ishigami function of the cell's three keys as every policy's ``return``."""
    d = scn.model_dump(mode="json")
    x = []
    for key, (lo, hi) in ISHIGAMI_KEYS:
        v = float(get_path(d, key))
        x.append(-math.pi + 2 * math.pi * (v - lo) / (hi - lo))
    y = math.sin(x[0]) + _A * math.sin(x[1]) ** 2 + _B * x[2] ** 4 * math.sin(x[0])
    n = len(scn.policies)
    return pd.DataFrame({"policy": [p.label for p in scn.policies], "condition": ["default"] * n,
                         "params": [""] * n, "return": [y] * n})
