"""The value types every scenario section is built from, and the shared base model.

Each bound here says where the model stops making sense; a value outside is refused by the
schema with one line naming the file and the field, before anything is simulated.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Annotated, Any

from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field
from pydantic_core import PydanticCustomError


def _not_bool(v: Any) -> Any:
    # YAML 1.1 reads yes/no/on/off/true/false as booleans, and pydantic would take a boolean
    # as 1 or 0 where a number belongs (``horizon: yes`` ran with horizon 1).
    if isinstance(v, bool):
        raise PydanticCustomError(BOOL_NOT_NUMBER, "Input should be a number, not the boolean "
                                  "{value}", {"value": str(v).lower()})
    return v


#: pydantic error type of a boolean where a number belongs (messages.py adds the line).
BOOL_NOT_NUMBER = "bool_not_number"
Int = Annotated[int, BeforeValidator(_not_bool)]
Float = Annotated[float, BeforeValidator(_not_bool)]

Prob = Annotated[Float, Field(ge=0.0, le=1.0)]
Pos = Annotated[Float, Field(gt=0.0)]
NonNeg = Annotated[Float, Field(ge=0.0)]
PosInt = Annotated[Int, Field(ge=1)]
NonNegInt = Annotated[Int, Field(ge=0)]
# Guards: sizes that the simulation allocates per episode (lists of regions, legs, items,
# robots, history slots) and the horizon are bounded, so a typo cannot exhaust memory or
# make an episode that practically never ends.
SizeInt = Annotated[Int, Field(ge=1, le=10_000)]
MAX_HORIZON = 1_000_000

# Magnitudes where the model stops making sense (docs/scenarios.md lists them with their keys).
#: One LLM call, one robot action, one timeout or backoff lasts at most a day: longer is no
#: robot task, and 1e308 s overflows the clock or the figures.
MAX_SECONDS = 86_400.0
#: Slow-downs (``inflation``) and heavy-tail stalls (``heavy_tail.scale``) at most 1000x: at
#: a day per call that is already 3 years, and 1e308 overflows the variance.
MAX_FACTOR = 1_000.0
#: Coefficients of variation a latency or token model can compute: below 1e-3 it is a
#: constant for any purpose of this model (and a gamma shape 1/cv^2 overflows), above 100
#: one draw in 10^4 carries the mean.
MIN_CV, MAX_CV = 1e-3, 100.0
#: Seeds fit numpy (non-negative) and int64 (the episode table) with room for the offsets of
#: every seed and episode (``base_seed + i``).
MAX_SEED = 2**62
#: Training seeds of one learned entry: each is a whole training (the paper trains 5), and
#: every one is planned (its cache key computed) before anything runs: a million took 90 s
#: and 633 MB of silence before the plan.
MAX_TRAIN_SEEDS = 1_000

Seconds = Annotated[Float, Field(ge=0.0, le=MAX_SECONDS)]
PosSeconds = Annotated[Float, Field(gt=0.0, le=MAX_SECONDS)]
Factor = Annotated[Float, Field(gt=0.0, le=MAX_FACTOR)]
CV = Annotated[Float, Field(ge=MIN_CV, le=MAX_CV)]
Seed = Annotated[Int, Field(ge=0, le=MAX_SEED)]
TrainSeeds = Annotated[Int, Field(ge=1, le=MAX_TRAIN_SEEDS)]


#: The longest name that still makes a file name with the suffixes added to it (a run
#: directory ``<name>-YYYYmmdd-HHMMSS``; file names are at most 255 bytes).
MAX_NAME_BYTES = 200


def _file_name(v: str) -> str:
    bad = sorted({repr(c)[1:-1] for c in v if c in "/\\" or ord(c) < 32 or ord(c) == 127})
    if bad:
        raise ValueError(f"{v!r} names the output folder: no path separators or control "
                         f"characters (found {', '.join(bad)})")
    if v.strip() in ("", ".", ".."):
        raise ValueError(f"{v!r} names the output folder: give it a word, e.g. 'my_study'")
    if len(v.encode()) > MAX_NAME_BYTES:
        raise ValueError(f"names the output folder: at most {MAX_NAME_BYTES} bytes, "
                         f"got {len(v.encode())}")
    return v


#: A name that becomes a file or folder name (a run or sweep directory): one path component.
FileName = Annotated[str, AfterValidator(_file_name)]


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
