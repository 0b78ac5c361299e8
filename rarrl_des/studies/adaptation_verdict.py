"""The adaptation experiment's pre-registered verdict (docs/results-adaptation.md), by code.

The generalist **adapts** if (1) at both ends (the lowest and highest inflation) its mean test
return is within ``RETURN_TOL`` and its TSR within ``TSR_TOL`` of the specialist trained
there (regret = specialist - generalist; a generalist above the specialist has no regret),
(2) its P(think) at the decisive stage falls from the low end to the high end by at least
``FOLLOW_SHARE`` of the specialists' fall (specialist-low at low minus specialist-high at
high), and (3) the intervention moves its P(think) at that stage by at least ``MOVE_ADAPTS``
(the mean of the absolute moves of both directions: fed the high end's latency features
while playing the low end, and back). It **does not adapt** if its TSR regret is at least
``REGRET_FAILS`` at either end, or the intervention moves it by less than ``MOVE_FAILS``.
Otherwise the verdict is **inconclusive**. The decisive stage is ``pick`` where the task has
one (delivery: checking the pick), else the stage where the two specialists' P(think)
differ most (chosen from the specialists alone). Point estimates (means over training seeds
and test episodes) decide; the intervals are reported beside them.
"""

from __future__ import annotations

from typing import Any

import pandas as pd

__all__ = ["FOLLOW_SHARE", "MOVE_ADAPTS", "MOVE_FAILS", "REGRET_FAILS", "RETURN_TOL", "TSR_TOL",
           "decisive_stage", "verdict"]

RETURN_TOL = 0.02
TSR_TOL = 0.02
FOLLOW_SHARE = 0.5
MOVE_ADAPTS = 0.3
REGRET_FAILS = 0.05
MOVE_FAILS = 0.05


def _p(think: pd.DataFrame, policy: str, condition: str, stage: str) -> float:
    """P(think) of ``policy`` at ``stage`` in ``condition`` (0 where it never decided there)."""
    hit = think[(think["policy"] == policy) & (think["condition"] == condition)
                & (think["stage"] == stage)]
    return float(hit["p_think"].iloc[0]) if len(hit) else 0.0


def decisive_stage(think: pd.DataFrame, stages: list[str], spec_low: str, spec_high: str,
                   low: str, high: str) -> str:
    """``pick`` if a stage of the task, else the stage of the largest specialists' gap."""
    if "pick" in stages:
        return "pick"
    return max(stages, key=lambda s: abs(_p(think, spec_low, low, s)
                                         - _p(think, spec_high, high, s)))


def verdict(perf: pd.DataFrame, think: pd.DataFrame, move: float | None, *, low: str,
            high: str, stage: str, generalist: str, spec_low: str, spec_high: str
            ) -> dict[str, Any]:
    """The verdict and every number it used. ``perf``: rows of policy, condition, ``return_``,
    ``tsr``; ``think``: rows of policy, condition, stage, ``p_think``; ``move``: the
    intervention's move at ``stage`` (None: not measured, so neither (3) nor its failure)."""
    p = perf.set_index(["policy", "condition"])
    out: dict[str, Any] = {"stage": stage, "move": move}
    close = True
    worst_tsr = 0.0
    for end, cond, spec in (("low", low, spec_low), ("high", high, spec_high)):
        r = float(p.loc[(spec, cond), "return_"] - p.loc[(generalist, cond), "return_"])
        t = float(p.loc[(spec, cond), "tsr"] - p.loc[(generalist, cond), "tsr"])
        out[f"return_regret_{end}"], out[f"tsr_regret_{end}"] = r, t
        close = close and r <= RETURN_TOL and t <= TSR_TOL
        worst_tsr = max(worst_tsr, t)
    spec_fall = _p(think, spec_low, low, stage) - _p(think, spec_high, high, stage)
    gen_fall = _p(think, generalist, low, stage) - _p(think, generalist, high, stage)
    follows = gen_fall >= FOLLOW_SHARE * spec_fall
    reads = move is not None and move >= MOVE_ADAPTS
    out.update(specialists_fall=spec_fall, generalist_fall=gen_fall, close=close,
               follows=follows, reads=reads)
    if close and follows and reads:
        out["verdict"] = "adapts"
    elif worst_tsr >= REGRET_FAILS or (move is not None and move < MOVE_FAILS):
        out["verdict"] = "does not adapt"
    else:
        out["verdict"] = "inconclusive"
    return out
