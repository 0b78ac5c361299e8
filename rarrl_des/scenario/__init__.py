"""Scenario files: the schema of a study, loading, the ``--set`` path language, world building.

A scenario is one YAML mapping. Unknown keys are rejected (with the closest valid key
suggested), ranges are checked, and every error names the file and the field. Paths in a
scenario (latency traces, checkpoints) resolve relative to the scenario file.

Modules, bottom first: ``strict_yaml`` (the YAML loader), ``fields`` (bounded value types),
``task_schema``, ``policy_schema`` and ``schema`` (the pydantic models; ``schema`` exports
them all), ``overrides`` (the ``--set`` path language), ``messages`` (pydantic error -> one
line), ``load`` (files and mappings -> ``Scenario``, conditions), ``build`` (``WorldConfig``).
"""

from .build import world_config
from .fields import FileName
from .load import (
    MAX_VALUES,
    condition_scenarios,
    load_scenario,
    nominal_scenario,
    randomize_grid,
    scenario_from_dict,
    validate_scenario,
    with_overrides,
)
from .overrides import get_path, parse_override, set_path, split_path
from .schema import LEARNED_KINDS, PolicyCfg, Scenario

__all__ = [
    "FileName",
    "LEARNED_KINDS",
    "MAX_VALUES",
    "PolicyCfg",
    "Scenario",
    "condition_scenarios",
    "get_path",
    "load_scenario",
    "nominal_scenario",
    "randomize_grid",
    "parse_override",
    "scenario_from_dict",
    "set_path",
    "split_path",
    "validate_scenario",
    "with_overrides",
    "world_config",
]
