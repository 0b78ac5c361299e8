"""Policy labels as the paper names them (table rows, figure legends).

A learned policy evaluated by sampling its actions (``deterministic: false``) instead of taking
the mode of its action distribution (the default, "greedy") is labelled ``<label>_sampled``.
"""

from __future__ import annotations

#: The paper's names of our policy kinds.
PAPER_NAMES: dict[str, str] = {
    "never": "No Reasoning", "always": "Full Reasoning", "fixed": "Fixed", "heuristic": "Heuristic",
    "ppo": "RARRL", "constrained_ppo": "Constrained PPO",
    "stage_rule": "Stage rule",  # ours (issue 12), not a row of the paper: named alike
    "switched_rule": "Switched rule",  # ours (issue 25): two stage tables, switched on latency
    # the latency study's RARRL trained without the scenario's training.randomize
    "ppo_nominal": "RARRL (trained at 1x)",
}
#: Label suffix of a learned policy evaluated by sampling.
SAMPLED = "_sampled"


def base_label(label: str) -> str:
    """``ppo_sampled`` -> ``ppo``: the policy a sampled entry evaluates."""
    return label[: -len(SAMPLED)] if label.endswith(SAMPLED) else label


def paper_key(label: str) -> str:
    """The paper's row a policy compares with (``ppo`` and ``ppo_sampled``: ``RARRL``)."""
    return PAPER_NAMES.get(base_label(label), base_label(label))


def paper_name(label: str) -> str:
    """A row label in the paper's terms: ``Heuristic``, ``RARRL`` (greedy evaluation, the
    default), ``RARRL (sampled)``; other labels unchanged."""
    name = paper_key(label)
    return f"{name} (sampled)" if label.endswith(SAMPLED) else name
