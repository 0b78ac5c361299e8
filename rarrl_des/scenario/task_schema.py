"""The ``task`` section of the schema: one model per task kind, tagged by ``kind``.

Each kind's keys, their order and their defaults are the keyword parameters of its task class
(``sim.tasks``), so the simulation stays their single source; the schema adds the bounds.
"""

from __future__ import annotations

import inspect
from typing import Annotated, Any, Literal, Union

from pydantic import AfterValidator, Field, ValidationInfo, create_model, model_validator

from ..sim.tasks import TASKS
from .fields import (
    MAX_HORIZON,
    Float,
    Int,
    NonNegInt,
    Pos,
    Prob,
    SizeInt,
    Strict,
    range_pair,
)


class DifficultyCfg(Strict):
    """Latent episode difficulty ~ U[low, high], multiplying every failure probability."""

    low: Pos = 0.5
    high: Pos = 1.75

    @model_validator(mode="after")
    def _order(self) -> DifficultyCfg:
        range_pair((self.low, self.high), "difficulty")
        return self


class TaskBase(Strict):
    horizon: Annotated[Int, Field(ge=1, le=MAX_HORIZON)] = 50
    deadline_s: Pos | None = None
    difficulty: DifficultyCfg = DifficultyCfg()

    def task_params(self) -> dict[str, Any]:
        return self.model_dump(exclude={"kind", "horizon", "deadline_s", "difficulty"})


def _int_range(v: tuple[int, int], info: ValidationInfo) -> tuple[int, int]:
    return tuple(int(x) for x in range_pair(v, str(info.field_name)))  # type: ignore[return-value]


#: A ``(low, high)`` count (legs, items, sub-goals), drawn per episode; low <= high.
IntRange = Annotated[tuple[SizeInt, SizeInt], AfterValidator(_int_range)]


def _task_model(kind: str, **types: Any) -> type[TaskBase]:
    """The section of task ``kind``: the keyword parameters of its sim class, in their order
    and with their defaults (the simulation is their single source), each a probability
    (``p_*``, ``u_*``) unless ``types`` gives its type."""
    task = TASKS[kind]
    fields: dict[str, Any] = {"kind": (Literal[kind], ...)}
    for name, param in inspect.signature(task.__init__).parameters.items():
        if param.kind is not param.KEYWORD_ONLY:
            continue
        if name not in types and not name.startswith(("p_", "u_")):
            raise TypeError(f"{task.__name__}({name}=...): give the schema its type")
        fields[name] = (types.pop(name, Prob), param.default)
    if types:
        raise TypeError(f"{task.__name__} has no parameter {', '.join(types)}")
    name = "".join(w.title() for w in kind.split("_")) + "Cfg"
    return create_model(name, __base__=TaskBase, __module__=__name__, **fields)


DeliveryCfg = _task_model("delivery", regions=SizeInt, wrong_delivery=Literal["fail", "retry"])
NavigationCfg = _task_model("navigation", legs=IntRange, detour_steps=NonNegInt)
InspectionCfg = _task_model("inspection", items=IntRange)
DecompositionCfg = _task_model("decomposition", subgoals=IntRange,
                               choices=Annotated[Int, Field(ge=2)])
StructuredNavigationCfg = _task_model(
    "structured_navigation", size=Annotated[Int, Field(ge=2, le=32)],
    obstacle_density=Annotated[Float, Field(ge=0.0, le=0.6)])

TASK_MODELS = (DeliveryCfg, NavigationCfg, InspectionCfg, DecompositionCfg, StructuredNavigationCfg)
TaskCfg = Annotated[Union[TASK_MODELS], Field(discriminator="kind")]  # type: ignore[valid-type]
