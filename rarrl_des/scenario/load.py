"""Loading scenarios: a YAML file or a mapping -> a validated :class:`Scenario`.

Every mistake is a :class:`ScenarioError` whose one-line message names the file and the field.
``--set`` overrides and a scenario's ``conditions`` are applied to the dict form and validated
again, so an override can never produce a scenario the schema would refuse.
"""

from __future__ import annotations

import copy
import itertools
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pydantic import ValidationError

from ..errors import ScenarioError
from .messages import validation_message
from .overrides import parse_override, set_path
from .schema import Scenario
from .strict_yaml import YamlDocument, load_yaml

__all__ = ["MAX_VALUES", "condition_scenarios", "load_scenario", "randomize_grid",
           "scenario_from_dict", "validate_scenario", "with_overrides"]

#: Most values a scenario may hold once YAML aliases are expanded (a guard against alias
#: bombs: a few lines of anchors can stand for billions of values).
MAX_VALUES = 100_000


def validate_scenario(data: Any, source: Path | None = None, context: str = "",
                      document: YamlDocument | None = None) -> Scenario:
    """Validate a scenario's dict form; ``source`` (the file, resolved) is kept on the result.

    ``context`` (e.g. ``"after --set"``) is put before the field in an error message;
    ``document`` (the parsed file) lets a message name the line of a value.
    """
    where = str(source) if source else "<scenario>"
    if not isinstance(data, dict):
        raise ScenarioError(f"{where}: a scenario must be a YAML mapping, got {type(data).__name__}")
    try:
        return Scenario.model_validate(data, context={"source": source})
    except ValidationError as e:
        scalar_at = document.scalar_at if document is not None else None
        raise ScenarioError(f"{where}: {validation_message(e.errors(), context, scalar_at)}") from None


def scenario_from_dict(data: dict, source: str | Path | None = None) -> Scenario:
    """Validate a scenario given as a mapping (for tests and programmatic use)."""
    return validate_scenario(data, Path(source).resolve() if source else None)


def load_scenario(path: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """Read, validate and apply ``--set`` overrides to a scenario file."""
    if not isinstance(path, (str, os.PathLike)):  # None gave a TypeError from pathlib
        raise TypeError(f"load_scenario: path must be the path of a scenario file (str or "
                        f"Path), got {type(path).__name__}")
    check_overrides(overrides, "overrides")
    p = Path(path)
    if not p.exists():
        raise ScenarioError(f"{p}: no such scenario file")
    if p.is_dir():
        raise ScenarioError(f"{p}: is a directory, not a scenario file")
    if not p.is_file():  # a FIFO or a device: reading it would block or never end
        raise ScenarioError(f"{p}: not a regular file, not a scenario file")
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise ScenarioError(f"{p}: cannot read: {e}") from None
    try:
        document = load_yaml(text)  # safe YAML that refuses duplicate keys and deep nesting
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        line = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(e, "problem", None) or "invalid YAML"
        raise ScenarioError(f"{p}: not valid YAML{line}: {problem}") from None
    _check_size(document.data, p)
    source = p.resolve()
    return with_overrides(validate_scenario(document.data, source, document=document), overrides)


def check_overrides(overrides: Any, option: str) -> None:
    """Overrides are a sequence of ``key=value`` strings: one string was iterated as
    characters, and ``[1]`` failed inside the parser (issue 30 item 14)."""
    if isinstance(overrides, (str, bytes)):
        raise TypeError(f"{option}: a list of 'key=value' strings, got one string "
                        f"{overrides!r} (write [{overrides!r}])")
    if not isinstance(overrides, Sequence):
        raise TypeError(f"{option}: a list of 'key=value' strings, got "
                        f"{type(overrides).__name__}")
    bad = [o for o in overrides if not isinstance(o, str)]
    if bad:
        raise TypeError(f"{option}: a list of 'key=value' strings, got {bad[0]!r} "
                        f"({type(bad[0]).__name__})")


def with_overrides(scn: Scenario, overrides: Sequence[str], option: str = "--set") -> Scenario:
    """``scn`` with ``key=value`` overrides applied and validated again; an error names the
    scenario file, ``option`` (``--set``, ``--eval-set``) and the key."""
    check_overrides(overrides, option)
    if not overrides:
        return scn
    source = scn.source
    where = str(source) if source else "<scenario>"
    d = scn.model_dump(mode="json")
    for item in overrides:
        try:
            key, value = parse_override(item)
        except ScenarioError as e:
            raise ScenarioError(f"{where}: {'' if option == '--set' else option + ': '}{e}") from None
        set_path(d, key, value, where=f"{where}: {option}")
    return validate_scenario(d, source, context=f"after {option}")


def condition_scenarios(scn: Scenario) -> list[tuple[str, Scenario]]:
    """``(name, scenario)`` for each condition of ``scn`` (the base alone if there are none).

    Each condition's ``set`` is applied to the base and the result validated again.
    """
    if not scn.conditions:
        return [("default", scn)]
    base = scn.model_dump(mode="json")
    base["conditions"] = []
    return [(c.name, _condition(scn, base, c)) for c in scn.conditions]


def nominal_scenario(scn: Scenario) -> Scenario:
    """The first condition of ``scn`` (``scn`` itself without conditions): the world its
    learned policies train on and its baselines are tuned in. Builds that condition alone,
    not every one as ``condition_scenarios`` does."""
    if not scn.conditions:
        return scn
    base = scn.model_dump(mode="json")
    base["conditions"] = []
    return _condition(scn, base, scn.conditions[0])


def _condition(scn: Scenario, base: dict[str, Any], c: Any) -> Scenario:
    """``base`` (``scn`` dumped, without conditions) with condition ``c``'s ``set``, validated."""
    d = copy.deepcopy(base)
    for key, value in c.set.items():
        set_path(d, key, value, where=f"{scn.source or '<scenario>'}: conditions[{c.name}].set")
    return validate_scenario(d, scn.source, context=f"condition {c.name!r}")


def _check_size(data: Any, p: Path) -> None:
    count = 0
    stack = [data]
    while stack:
        x = stack.pop()
        count += 1
        if count > MAX_VALUES:
            raise ScenarioError(f"{p}: more than {MAX_VALUES:,} values once YAML aliases are "
                                "expanded; not a scenario")
        if isinstance(x, dict):
            stack.extend(x.keys())
            stack.extend(x.values())
        elif isinstance(x, list):
            stack.extend(x)


def randomize_grid(world: Scenario, ranges: dict[str, tuple[float, float]], points: int
                   ) -> list[Scenario]:
    """The worlds of a ``training.randomize`` mapping: ``points`` evenly spaced values of each
    range (one where low == high), every combination, paths in sorted order (the grid
    ``rl.train.training_worlds`` trains on; the mix a rule with ``tune_on: mix`` is tuned on)."""
    axes = [(path, np.linspace(lo, hi, points) if hi > lo else np.array([lo]))
            for path, (lo, hi) in sorted(ranges.items())]
    base = world.model_dump(mode="json")
    where = f"{world.source or '<scenario>'}: training.randomize"
    out = []
    for values in itertools.product(*(a for _, a in axes)):
        d = copy.deepcopy(base)
        for (path, _), v in zip(axes, values, strict=True):
            set_path(d, path, float(v), where=where)
        out.append(scenario_from_dict(d, source=world.source))
    return out
