"""The ``task`` section of the schema: one model per task kind, tagged by ``kind``.

Task defaults come from the task classes' own signatures, so the simulation stays their
single source.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Union

from pydantic import Field, field_validator, model_validator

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
    sim_default,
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


_D, _N, _I = TASKS["delivery"], TASKS["navigation"], TASKS["inspection"]
_C, _S = TASKS["decomposition"], TASKS["structured_navigation"]
IntRange = tuple[SizeInt, SizeInt]


def _int_range(v: tuple[int, int], what: str) -> tuple[int, int]:
    return tuple(int(x) for x in range_pair(v, what))  # type: ignore[return-value]


class DeliveryCfg(TaskBase):
    kind: Literal["delivery"]
    regions: SizeInt = sim_default(_D, "regions")
    p_nav: Prob = sim_default(_D, "p_nav")
    p_fp: Prob = sim_default(_D, "p_fp")
    p_fn: Prob = sim_default(_D, "p_fn")
    p_manip: Prob = sim_default(_D, "p_manip")
    p_break: Prob = sim_default(_D, "p_break")
    wrong_delivery: Literal["fail", "retry"] = sim_default(_D, "wrong_delivery")
    u_search_floor: Prob = sim_default(_D, "u_search_floor")
    u_inspect: Prob = sim_default(_D, "u_inspect")
    u_pick: Prob = sim_default(_D, "u_pick")
    u_deliver: Prob = sim_default(_D, "u_deliver")


class NavigationCfg(TaskBase):
    kind: Literal["navigation"]
    legs: IntRange = sim_default(_N, "legs")
    p_complex: Prob = sim_default(_N, "p_complex")
    p_wrong: Prob = sim_default(_N, "p_wrong")
    p_nav: Prob = sim_default(_N, "p_nav")
    p_block: Prob = sim_default(_N, "p_block")
    detour_steps: NonNegInt = sim_default(_N, "detour_steps")
    u_simple: Prob = sim_default(_N, "u_simple")
    u_complex: Prob = sim_default(_N, "u_complex")

    @field_validator("legs")
    @classmethod
    def _legs(cls, v: tuple[int, int]) -> tuple[int, int]:
        return _int_range(v, "legs")


class InspectionCfg(TaskBase):
    kind: Literal["inspection"]
    items: IntRange = sim_default(_I, "items")
    p_defective: Prob = sim_default(_I, "p_defective")
    p_fp: Prob = sim_default(_I, "p_fp")
    p_fn: Prob = sim_default(_I, "p_fn")
    p_nav: Prob = sim_default(_I, "p_nav")
    u_navigate: Prob = sim_default(_I, "u_navigate")
    u_inspect: Prob = sim_default(_I, "u_inspect")

    @field_validator("items")
    @classmethod
    def _items(cls, v: tuple[int, int]) -> tuple[int, int]:
        return _int_range(v, "items")


class DecompositionCfg(TaskBase):
    kind: Literal["decomposition"]
    subgoals: IntRange = sim_default(_C, "subgoals")
    choices: Annotated[Int, Field(ge=2)] = sim_default(_C, "choices")
    p_ambiguous: Prob = sim_default(_C, "p_ambiguous")
    p_wrong_routine: Prob = sim_default(_C, "p_wrong_routine")
    p_wrong_ambiguous: Prob = sim_default(_C, "p_wrong_ambiguous")
    p_exec: Prob = sim_default(_C, "p_exec")
    p_irreversible: Prob = sim_default(_C, "p_irreversible")
    u_routine: Prob = sim_default(_C, "u_routine")
    u_ambiguous: Prob = sim_default(_C, "u_ambiguous")

    @field_validator("subgoals")
    @classmethod
    def _subgoals(cls, v: tuple[int, int]) -> tuple[int, int]:
        return _int_range(v, "subgoals")


class StructuredNavigationCfg(TaskBase):
    kind: Literal["structured_navigation"]
    size: Annotated[Int, Field(ge=2, le=32)] = sim_default(_S, "size")
    obstacle_density: Annotated[Float, Field(ge=0.0, le=0.6)] = sim_default(_S, "obstacle_density")
    p_slip: Prob = sim_default(_S, "p_slip")
    u_open: Prob = sim_default(_S, "u_open")
    u_constrained: Prob = sim_default(_S, "u_constrained")


TASK_MODELS = (DeliveryCfg, NavigationCfg, InspectionCfg, DecompositionCfg, StructuredNavigationCfg)
TaskCfg = Annotated[Union[TASK_MODELS], Field(discriminator="kind")]  # type: ignore[valid-type]
