"""The ``--set`` path language: ``llm.latency.inflation``, ``policies[0].k``, ``budget.shocks[1]``.

One owner for the paths that ``--set``, a scenario's ``conditions``, sweeps and the studies
write into a scenario's dict form (``Scenario.model_dump(mode="json")``): split a path, set a
value at a path (refusing keys the scenario does not have, with the closest key suggested),
get a value at a path, and parse ``KEY=VALUE``. The paths are the file's keys as written; this
module knows nothing else of the schema than which mappings are open (their keys are data).
"""

from __future__ import annotations

import difflib
import re
from typing import Any

import yaml

from ..errors import ScenarioError
from .strict_yaml import load_yaml

__all__ = ["get_path", "parse_override", "set_path", "shown_path", "split_path"]

_SEGMENT = re.compile(r"^(?P<key>[^\[\]]+)(?P<idx>(\[\d+\])*)$")
#: Mappings whose keys are data, not schema: ``--set`` may add new keys to them.
OPEN_MAPPINGS = frozenset({"durations", "prompt_tokens", "set", "unit_ranges"})


def split_path(path: str) -> list[str | int]:
    """``"policies[0].k"`` -> ``["policies", 0, "k"]``; a malformed path is a ScenarioError."""
    parts: list[str | int] = []
    for seg in path.split("."):
        m = _SEGMENT.match(seg)
        if not m:
            raise ScenarioError(f"bad override path {path!r}")
        parts.append(m.group("key"))
        parts += [int(i) for i in re.findall(r"\[(\d+)\]", m.group("idx"))]
    return parts


def set_path(d: dict, path: str, value: Any, where: str = "--set") -> None:
    """Set ``value`` at ``path`` in ``d`` (in place); ``where`` starts every error message.

    Only keys that exist may be set (except inside :data:`OPEN_MAPPINGS` and mappings that
    are null so far, which are created); list items must exist.
    """
    try:
        parts = split_path(path)
    except ScenarioError as e:
        raise ScenarioError(f"{where}: {e}") from None
    cur: Any = d
    fresh = False  # the mapping at this level was null and has just been created
    for i, p in enumerate(parts):
        last = i == len(parts) - 1
        shown = shown_path(parts[: i + 1])
        if isinstance(p, int):
            if not isinstance(cur, list) or not -len(cur) <= p < len(cur):
                raise ScenarioError(f"{where}: {path}: there is no item [{p}] at {shown}")
        elif not isinstance(cur, dict):
            raise ScenarioError(f"{where}: {path}: {shown_path(parts[:i])} is not a mapping")
        elif p not in cur and not fresh and not _is_open_mapping(parts[:i]):
            hint = difflib.get_close_matches(str(p), list(cur), n=1)
            raise ScenarioError(f"{where}: {path}: no key {p!r} at {shown}"
                                + (f" (did you mean {hint[0]!r}?)" if hint else ""))
        if last:
            cur[p] = value
            return
        fresh = False
        if isinstance(cur, dict) and cur.get(p) is None:
            cur[p] = {}
            fresh = True
        cur = cur[p]


def get_path(d: Any, path: str) -> Any:
    """The value at ``path`` in ``d``, or None where the path leads nowhere."""
    cur = d
    for p in split_path(path):
        try:
            cur = cur[p]
        except (KeyError, IndexError, TypeError):
            return None
    return cur


def parse_override(item: str) -> tuple[str, Any]:
    """``a.b.c=value`` -> (path, YAML-parsed value)."""
    if "=" not in item:
        raise ScenarioError(f"--set {item!r}: expected KEY=VALUE, e.g. llm.latency.inflation=1.5")
    key, raw = item.split("=", 1)
    try:
        value = load_yaml(raw).data if raw.strip() else None
    except yaml.YAMLError:
        value = raw
    return key.strip(), value


def shown_path(parts: list[str | int]) -> str:
    """A path as written in the file: ``policies[9].k``."""
    return ".".join(f"[{x}]" if isinstance(x, int) else str(x) for x in parts).replace(".[", "[")


def _is_open_mapping(parts: list[str | int]) -> bool:
    tail = [p for p in parts if isinstance(p, str)][-1:] if parts else []
    return bool(tail) and tail[0] in OPEN_MAPPINGS
