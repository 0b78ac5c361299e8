"""YAML for scenario files and ``--set`` values: PyYAML's safe loader, strict where silence misleads.

- A duplicate key in a mapping is an error naming its line (PyYAML keeps the last one).
- Nesting deeper than :data:`MAX_DEPTH` is an error naming its line (PyYAML composes
  recursively, so a 20,000-deep file ended in a RecursionError).
- :meth:`YamlDocument.scalar_at` gives the line and the text of a value by its path, so that
  a message about a value (``horizon: yes``, which YAML 1.1 reads as true) can name its line.

Errors are ``yaml.YAMLError`` with a ``problem_mark``, like PyYAML's own.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import yaml
from yaml.composer import ComposerError
from yaml.constructor import ConstructorError

__all__ = ["MAX_DEPTH", "StrictLoader", "YamlDocument", "load_yaml"]

#: Deepest nesting of mappings and lists accepted (a scenario needs about 6 levels).
MAX_DEPTH = 64
_MERGE = "tag:yaml.org,2002:merge"


class StrictLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses duplicate keys and nesting deeper than MAX_DEPTH."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise ComposerError(None, None, f"nested more than {MAX_DEPTH} levels deep",
                                    self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, int] = {}
            for key_node, _ in node.value:
                if key_node.tag == _MERGE:  # merged keys may be overridden: not duplicates
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key)
                except TypeError:  # an unhashable key: PyYAML's own check reports it
                    continue
                if first is not None:
                    raise ConstructorError(None, None, f"duplicate key {key!r} (first at line "
                                           f"{first + 1})", key_node.start_mark)
                seen[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep=deep)


@dataclass(frozen=True)
class YamlDocument:
    """A loaded YAML document: its data, and its node tree for finding lines."""

    data: Any
    root: yaml.Node | None

    def scalar_at(self, path: Sequence[str | int]) -> tuple[int, str] | None:
        """``(line, text as written)`` of the scalar at ``path`` (keys and list indices)."""
        node = self.root
        for part in path:
            if isinstance(node, yaml.MappingNode):
                node = next((v for k, v in reversed(node.value)
                             if isinstance(k, yaml.ScalarNode) and k.value == str(part)), None)
            elif isinstance(node, yaml.SequenceNode) and isinstance(part, int):
                node = node.value[part] if -len(node.value) <= part < len(node.value) else None
            else:
                return None
        if isinstance(node, yaml.ScalarNode):
            return node.start_mark.line + 1, node.value
        return None


def load_yaml(text: str) -> YamlDocument:
    """Parse one YAML document with :class:`StrictLoader` (raises ``yaml.YAMLError``)."""
    loader = StrictLoader(text)
    try:
        root = loader.get_single_node()
        return YamlDocument(loader.construct_document(root) if root is not None else None, root)
    finally:
        loader.dispose()
