"""A pydantic ``ValidationError`` of a scenario as one line: the field as written, what is wrong.

Unknown keys get the closest valid key of their section suggested; union-member and
discriminator tags, which are not keys of the file, are left out of the field.
"""

from __future__ import annotations

import difflib
import re
import typing
from collections.abc import Callable, Sequence
from typing import Any

from pydantic import BaseModel

from ..sim.tasks import TASKS
from .fields import BOOL_NOT_NUMBER
from .overrides import shown_path
from .schema import POLICY_MODELS, Scenario
from .task_schema import TASK_MODELS

__all__ = ["validation_message"]


def _kinds(model: type[BaseModel]) -> tuple[str, ...]:
    return typing.get_args(model.model_fields["kind"].annotation)


#: Discriminator tag -> the model it selects (``'ppo'`` -> ``LearnedCfg``).
_TAGGED: dict[str, type[BaseModel]] = {
    kind: m for m in (*TASK_MODELS, *POLICY_MODELS) for kind in _kinds(m)
}
_POLICY_KINDS = [k for m in POLICY_MODELS for k in _kinds(m)]
#: pydantic's names of union members (``constrained-float``, ``tuple[...]``).
_UNION_MEMBER = re.compile(r"^[a-z]+(-[a-z]+)+$|\[")


#: ``(line, text as written)`` of the value at a path of the file, if it came from one.
ScalarAt = Callable[[Sequence[str | int]], "tuple[int, str] | None"]


def validation_message(errors: list[dict], context: str = "", scalar_at: ScalarAt | None = None) -> str:
    """One line for the errors of one validation: the most specific first error, and
    ``(and N more)`` when other fields are wrong too. ``scalar_at`` finds a value's line in
    the file (used for a boolean where a number belongs)."""
    # A value that fits no member of a union (k: a number or a list) gives one error per
    # member: report the one that got furthest (k: [0, 5] -> "k[0] >= 1", not "k is not
    # an integer"), and count fields, not members, as "more".
    key0 = _field_key(errors[0])
    same = [er for er in errors if _field_key(er) == key0]
    best = max(same, key=lambda er: len(er.get("loc", ())))
    fields = {_field_key(er) for er in errors}
    more = f" (and {len(fields) - 1} more)" if len(fields) > 1 else ""
    return f"{_format_error(best, context, scalar_at)}{more}"


def _format_error(err: dict, context: str, scalar_at: ScalarAt | None = None) -> str:
    loc = tuple(err.get("loc", ()))
    # Drop discriminator tags ('delivery') and pydantic's union-member tags
    # ('constrained-float', 'tuple[...]'): they are not keys of the file.
    extra = err.get("type") == "extra_forbidden"
    shown = [p for i, p in enumerate(loc)
             if not isinstance(p, str) or (extra and i == len(loc) - 1)
             or (p not in _TAGGED and not _UNION_MEMBER.search(p))]
    field = shown_path(shown)
    msg = err.get("msg", "invalid")
    if err.get("type") == "extra_forbidden" and loc:
        valid = _field_names(_model_at(loc))
        hint = difflib.get_close_matches(str(loc[-1]), valid, n=1)
        msg = "unknown key" + (f" (did you mean {hint[0]!r}?)" if hint else "")
    elif err.get("type") == "union_tag_invalid":
        ctx = err.get("ctx", {})
        msg = f"unknown kind {ctx.get('tag')!r}; expected one of {ctx.get('expected_tags')}"
    elif err.get("type") == "union_tag_not_found":
        kinds = {"task": list(TASKS), "policies": _POLICY_KINDS}.get(str(loc[0]) if loc else "")
        msg = "no 'kind' given" + (f"; expected one of {kinds}" if kinds else "")
    elif err.get("type") == "value_error" and msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    elif err.get("type") == BOOL_NOT_NUMBER and scalar_at is not None:
        found = scalar_at(shown)
        if found is not None:
            line, text = found
            said = "" if text.lower() in ("true", "false") else f": YAML reads {text!r} as a boolean"
            msg += f" (line {line}{said})"
    prefix = f"{context}: " if context else ""
    return f"{prefix}{field}: {msg}" if field else f"{prefix}{msg}"


def _field_key(err: dict) -> tuple:
    """An error's location up to the first union-member tag (the field as the user sees it)."""
    loc = tuple(err.get("loc", ()))
    for i, p in enumerate(loc):
        if isinstance(p, str) and p not in _TAGGED and _UNION_MEMBER.search(p):
            return loc[:i]
    return loc


def _field_names(model: type[BaseModel] | None) -> list[str]:
    return list(model.model_fields) if model is not None else []


def _model_at(loc: tuple) -> type[BaseModel] | None:
    """The pydantic model that owns the field at ``loc`` (for 'did you mean' hints)."""
    model: Any = Scenario
    for part in loc[:-1]:
        if isinstance(part, int) or model is None:
            continue
        if isinstance(model, type) and issubclass(model, BaseModel):
            if part in model.model_fields:
                model = _first_model(model.model_fields[part].annotation)
            else:  # a discriminated-union tag, e.g. ('task', 'delivery', 'p_nav')
                model = _TAGGED.get(part)
    return model if isinstance(model, type) and issubclass(model, BaseModel) else None


def _first_model(ann: Any) -> Any:
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return ann
    for a in typing.get_args(ann):
        m = _first_model(a)
        if m is not None:
            return m
    return None
