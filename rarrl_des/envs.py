"""Gymnasium ids of the shipped tasks: ``gym.make("rarrl-des/Delivery-v0")``.

Importing this module registers one id per shipped task (``ENV_IDS``: the scenario each one
builds); it imports gymnasium only (no torch, no pandas), and the environment itself is
built by ``rl.env.make_env`` when an id is made. ``gym.make("rarrl_des.envs:rarrl-des/
Delivery-v0")`` imports it on the way; ``import rarrl_des.api`` does too.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium

__all__ = ["ENV_IDS", "SCENARIOS", "register_envs"]

#: The shipped scenarios (a checkout's or an editable install's ``scenarios/`` folder).
SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
#: Gymnasium id -> the scenario file its environment is built from (its nominal world).
ENV_IDS: dict[str, str] = {
    "rarrl-des/Delivery-v0": "runtime_delivery.yaml",
    "rarrl-des/Inspection-v0": "runtime_inspection.yaml",
    "rarrl-des/Navigation-v0": "runtime_navigation.yaml",
    "rarrl-des/AbstractDecomposition-v0": "abstract_decomposition.yaml",
    "rarrl-des/AbstractNavigation-v0": "abstract_navigation.yaml",
}


def register_envs() -> None:
    """Register every id of ``ENV_IDS`` (again: a no-op)."""
    for env_id, file in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(env_id, entry_point="rarrl_des.rl.env:make_env",
                               kwargs={"scenario": str(SCENARIOS / file)})


register_envs()
