"""rarrl-des: when should an LLM-driven robot think? (RARRL as a discrete-event simulation)."""

from __future__ import annotations

from typing import Any

from .scenario import Scenario, load_scenario

__version__ = "0.1.0"

__all__ = ["Scenario", "load_scenario", "run_scenario", "make_env", "__version__"]


def run_scenario(scenario: Scenario, out_dir: Any = None, **kwargs: Any):
    """Run a scenario (see ``rarrl_des.experiment.run_scenario``)."""
    from .experiment import run_scenario as _run

    return _run(scenario, out_dir, **kwargs)


def make_env(scenario: Scenario, **kwargs: Any):
    """The step-level Gymnasium adapter over the scenario's world (see ``rarrl_des.rl.env``)."""
    from .rl.env import make_env as _make_env

    return _make_env(scenario, **kwargs)
