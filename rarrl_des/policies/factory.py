"""Deciders from a scenario's policy entries, and the parameters a baseline is tuned over.

Every policy entry becomes one decider per robot (``make_decider``). A learned entry needs its
trained policy, which the caller brings (``rl.cache.learned_policy`` trains or loads it):
this layer knows nothing of training or checkpoints.
"""

from __future__ import annotations

from typing import Any

from ..sim.actions import ACTION_NAMES
from .base import Decider
from .baselines import AlwaysDecider, FixedDecider, HeuristicDecider, NeverDecider
from .learned import LearnedDecider
from .stage_rule import StageRuleDecider
from .switched_rule import HIGH, SwitchedRuleDecider

__all__ = ["describe_params", "make_decider", "tunable_grid"]


def tunable_grid(pcfg: Any) -> list[dict[str, Any]]:
    """Candidate parameter sets of a policy (one for non-tunable policies)."""
    if pcfg.kind == "fixed":
        ks = pcfg.k if isinstance(pcfg.k, list) else [pcfg.k]
        return [{"k": k} for k in ks]
    if pcfg.kind == "heuristic":
        ths = pcfg.threshold if isinstance(pcfg.threshold, list) else [pcfg.threshold]
        return [{"threshold": t} for t in ths]
    if pcfg.kind == "stage_rule":
        # The table as written; without one, ACT everywhere until the coordinate search
        # (experiment.run.tune) replaces it with the tuned table.
        return [dict(pcfg.table or {})]
    if pcfg.kind == "switched_rule":
        # One candidate: the written tables at the first threshold, or ACT everywhere until
        # experiment.tune_rules replaces it with the tuned threshold and tables.
        th = pcfg.threshold if isinstance(pcfg.threshold, list) else [pcfg.threshold]
        return [{"threshold": float(th[0]), **(pcfg.table or {}),
                 **{HIGH + s: a for s, a in (pcfg.high or {}).items()}}]
    return [{}]


def describe_params(params: dict[str, Any]) -> str:
    """``{"k": 3}`` -> ``"k=3"`` (the ``params`` column of episodes and summary)."""
    return ", ".join(f"{k}={v}" for k, v in params.items())


def make_decider(pcfg: Any, params: dict[str, Any], policy: Any = None) -> Decider:
    """One decider instance (a fleet gets one per robot) for a policy entry.

    ``params``: one of ``tunable_grid(pcfg)`` (a stage rule: its tuned table); ``policy``: the trained policy of a learned
    entry (required for one, ignored otherwise).
    """
    kind = pcfg.kind
    if kind == "never":
        return NeverDecider(name=pcfg.label)
    action = ACTION_NAMES.index(pcfg.action) if hasattr(pcfg, "action") else None
    if kind == "stage_rule":
        return StageRuleDecider.from_params(params, name=pcfg.label)
    if kind == "switched_rule":
        return SwitchedRuleDecider.from_params(params, name=pcfg.label)
    if kind == "always":
        return AlwaysDecider(name=pcfg.label, action=action)
    if kind == "fixed":
        return FixedDecider(k=params["k"], name=pcfg.label, action=action)
    if kind == "heuristic":
        return HeuristicDecider(threshold=params["threshold"], name=pcfg.label, action=action,
                                repeat_weight=pcfg.repeat_weight)
    if policy is None:
        raise ValueError(f"policy {pcfg.label!r} ({kind}): a learned entry needs its trained "
                         "policy (rl.cache.learned_policy)")
    return LearnedDecider(policy, pcfg.label, deterministic=pcfg.deterministic)
