"""The switched rule: two stage tables, switched on the latency the robot observes.

``table`` (the low table) at every decision until the robot's recent mean call latency over
``observation.latency_ref_s`` (``DecisionContext.observed_latency``) reaches ``threshold``,
then ``high``, back to ``table`` if it falls below again. Before its first call a robot
observes 0, so it starts on the low table. Tuned by ``experiment.tune_rules`` (docs/model.md,
"The switched rule").
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ..sim.actions import ACT, ACTION_NAMES
from ..sim.agent import DecisionContext
from .stage_rule import Table, table_from_params

__all__ = ["HIGH", "SwitchedRuleDecider", "split_params", "switched_params", "tables_of"]

#: The prefix of the high table's stages in a switched rule's parameters.
HIGH = "high:"


@dataclass
class SwitchedRuleDecider:
    """``high[stage]`` once the observed latency is at least ``threshold``, else ``low[stage]``."""

    low: dict[str, int]
    high: dict[str, int]
    threshold: float
    name: str = "switched_rule"

    def reset(self, episode: Any = None) -> None:
        pass

    def decide(self, ctx: DecisionContext) -> int:
        table = self.high if ctx.observed_latency() >= self.threshold else self.low
        return table.get(ctx.stage_name, ACT)

    @classmethod
    def from_params(cls, params: Mapping[str, Any], name: str = "switched_rule"
                    ) -> SwitchedRuleDecider:
        """The decider of ``switched_params``' mapping."""
        threshold, low, high = split_params(params)
        return cls({s: ACTION_NAMES.index(a) for s, a in low.items()},
                   {s: ACTION_NAMES.index(a) for s, a in high.items()}, threshold, name)


def switched_params(stages: Sequence[str], low: Table, high: Table, threshold: float
                    ) -> dict[str, Any]:
    """``{"threshold": x, stage: action, ..., "high:" + stage: action, ...}``: a switched rule
    as the parameters of a job and of the report."""
    out: dict[str, Any] = {"threshold": float(threshold)}
    out.update({s: ACTION_NAMES[a] for s, a in zip(stages, low, strict=True)})
    out.update({HIGH + s: ACTION_NAMES[a] for s, a in zip(stages, high, strict=True)})
    return out


def split_params(params: Mapping[str, Any]) -> tuple[float, dict[str, str], dict[str, str]]:
    """``(threshold, low {stage: action}, high {stage: action})`` of a switched rule's params."""
    low = {k: v for k, v in params.items() if k != "threshold" and not k.startswith(HIGH)}
    high = {k[len(HIGH):]: v for k, v in params.items() if k.startswith(HIGH)}
    return float(params["threshold"]), low, high


def tables_of(stages: Sequence[str], params: Mapping[str, Any]) -> tuple[float, Table, Table]:
    """``(threshold, low, high)`` as tables (a ``ValueError`` naming an unknown stage)."""
    threshold, low, high = split_params(params)
    return threshold, table_from_params(stages, low), table_from_params(stages, high)
