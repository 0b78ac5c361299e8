"""The sweep file: its schema (``SweepSpec``), reading and validating it, its errors on one line."""

from __future__ import annotations

import difflib
import itertools
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ..errors import ScenarioError, SweepError
from ..scenario import FileName, split_path
from ..scenario.strict_yaml import load_yaml

__all__ = ["SweepSpec", "read_spec"]

NonEmptyList = Annotated[list[Any], Field(min_length=1)]


class SweepSpec(BaseModel):
    """The schema of a sweep file (unknown keys are rejected)."""

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    name: FileName | None = None
    description: str = ""
    base: str
    set_: dict[str, Any] = Field(default_factory=dict, alias="set")
    grid: dict[str, NonEmptyList] | None = None
    list_: Annotated[list[dict[str, Any]], Field(min_length=1)] | None = Field(default=None, alias="list")
    zip_: dict[str, NonEmptyList] | None = Field(default=None, alias="zip")

    @model_validator(mode="after")
    def _one_kind(self) -> SweepSpec:
        given = [k for k, v in (("grid", self.grid), ("list", self.list_), ("zip", self.zip_))
                 if v is not None]
        if len(given) != 1:
            raise ValueError("give exactly one of 'grid', 'list' or 'zip'"
                             + (f" (got {', '.join(given)})" if given else ""))
        if self.grid is not None and not self.grid:
            raise ValueError("grid: give at least one key")
        if self.zip_ is not None:
            if not self.zip_:
                raise ValueError("zip: give at least one key")
            lengths = {k: len(v) for k, v in self.zip_.items()}
            if len(set(lengths.values())) > 1:
                shown = ", ".join(f"{k}: {n}" for k, n in lengths.items())
                raise ValueError(f"zip: the lists must have the same length (got {shown})")
        return self

    @property
    def kind(self) -> str:
        return "grid" if self.grid is not None else "list" if self.list_ is not None else "zip"

    def keys(self) -> list[str]:
        """The swept keys, in order of first appearance."""
        if self.grid is not None:
            return list(self.grid)
        if self.zip_ is not None:
            return list(self.zip_)
        return list(dict.fromkeys(k for cell in self.list_ or [] for k in cell))

    def cell_values(self) -> list[dict[str, Any]]:
        """One ``{key: value}`` per cell: the cartesian product (last key fastest), the list,
        or the zipped lists."""
        if self.grid is not None:
            keys = list(self.grid)
            return [dict(zip(keys, combo, strict=True))
                    for combo in itertools.product(*(self.grid[k] for k in keys))]
        if self.zip_ is not None:
            keys = list(self.zip_)
            n = len(next(iter(self.zip_.values())))
            return [{k: self.zip_[k][i] for k in keys} for i in range(n)]
        return [dict(c) for c in self.list_ or []]


def read_spec(path: str | Path) -> tuple[Path, str, SweepSpec]:
    """Read a sweep file and validate its schema and key paths: (the resolved path, its text,
    the spec). Every mistake is a one-line ``SweepError`` that names the file."""
    p = Path(path)
    if not p.exists():
        raise SweepError(f"{p}: no such sweep file")
    if p.is_dir():
        raise SweepError(f"{p}: is a directory, not a sweep file")
    p = p.resolve()
    text, data = read_yaml_file(p)
    if not isinstance(data, dict):
        raise SweepError(f"{p}: a sweep file must be a YAML mapping, got {type(data).__name__}")
    try:
        spec = SweepSpec.model_validate(data)
    except ValidationError as e:
        errs = e.errors()
        more = f" (and {len(errs) - 1} more)" if len(errs) > 1 else ""
        raise SweepError(f"{p}: {format_spec_error(errs[0])}{more}") from None
    for k in spec.keys():
        try:
            split_path(k)
        except ScenarioError:
            raise SweepError(f"{p}: {spec.kind}: {k!r} is not a key path "
                             "(expected e.g. llm.latency.inflation or budget.shocks[0].fraction)") from None
    return p, text, spec


def read_yaml_file(p: Path) -> tuple[str, Any]:
    """A study file's text and data (safe YAML); an unreadable file or bad YAML is a one-line
    ``SweepError`` naming it."""
    try:
        text = p.read_text()
        return text, load_yaml(text).data  # safe YAML: no duplicate keys, no deep nesting
    except (OSError, UnicodeDecodeError) as e:
        raise SweepError(f"{p}: cannot read: {e}") from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        line = f" at line {mark.line + 1}" if mark is not None else ""
        raise SweepError(f"{p}: not valid YAML{line}: {getattr(e, 'problem', None) or 'invalid'}") from None


def format_spec_error(err: dict, root: type[BaseModel] | None = None,
                      sections: Mapping[str, type[BaseModel]] | None = None) -> str:
    """A pydantic error of a study file as ``field: message``; an unknown key names the
    closest valid one of its model (``sections[first key]`` below the top level, else
    ``root``; the sweep file's ``SweepSpec`` by default)."""
    loc = [p for p in err.get("loc", ()) if p not in ("function-after",)]
    field_ = ""
    for p in loc:
        field_ += f"[{p}]" if isinstance(p, int) else (f".{p}" if field_ else str(p))
    msg = str(err.get("msg", "invalid"))
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    if err.get("type") == "extra_forbidden" and loc:
        root = root or SweepSpec
        model = (sections or {}).get(str(loc[0]), root) if len(loc) > 1 else root
        valid = [f.alias or n for n, f in model.model_fields.items()]
        hint = difflib.get_close_matches(str(loc[-1]), valid, n=1)
        msg = "unknown key" + (f" (did you mean {hint[0]!r}?)" if hint else "")
    return f"{field_}: {msg}" if field_ else msg
