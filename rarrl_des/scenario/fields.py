"""The value types every scenario section is built from, and the shared base model.

Each bound here says where the model stops making sense; a value outside is refused by the
schema with one line naming the file and the field, before anything is simulated.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field

Prob = Annotated[float, Field(ge=0.0, le=1.0)]
Pos = Annotated[float, Field(gt=0.0)]
NonNeg = Annotated[float, Field(ge=0.0)]
PosInt = Annotated[int, Field(ge=1)]
# Guards: sizes that the simulation allocates per episode (lists of regions, legs, items,
# robots, history slots) and the horizon are bounded, so a typo cannot exhaust memory or
# make an episode that practically never ends.
SizeInt = Annotated[int, Field(ge=1, le=10_000)]
MAX_HORIZON = 1_000_000


class Strict(BaseModel):
    """A scenario section: unknown keys refused, immutable, no NaN or infinity."""

    # NaN and infinity are refused everywhere: no parameter means anything with them (an
    # infinite duration would stall an episode, a NaN probability compares false to all).
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def sim_default(owner: Any, name: str) -> Any:
    """The default of parameter ``name`` of a sim class or function (the single source).

    ``owner`` is a dataclass (its field default), a class (its ``__init__`` parameter) or a
    function (its parameter).
    """
    if dataclasses.is_dataclass(owner):
        f = {f.name: f for f in dataclasses.fields(owner)}[name]
        return f.default_factory() if f.default is dataclasses.MISSING else f.default  # type: ignore[misc]
    fn = owner.__init__ if isinstance(owner, type) else owner
    return inspect.signature(fn).parameters[name].default


def range_pair(v: Any, what: str) -> tuple[float, float]:
    """``(low, high)`` as floats; refuses ``low > high``."""
    lo, hi = v
    if lo > hi:
        raise ValueError(f"{what}: low {lo} is above high {hi}")
    return float(lo), float(hi)
