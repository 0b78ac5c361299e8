"""The study file: its schema (``StudySpec``), reading it, its errors on one line.

A study file names a base scenario (relative to the study file), optional ``set`` overrides
of it, the uncertain parameters (``--set`` paths with a range and a distribution in it), the
outputs (per policy: a summary metric; decisions: a tuned stage rule's action at a stage, a
fixed rule's tuned k), the method and its sample size. Unknown keys are refused.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ..errors import ScenarioError, SweepError
from ..scenario import FileName, split_path
from ..sweep.spec import format_spec_error, read_yaml_file

__all__ = ["METHODS", "METRICS", "DecisionSpec", "MorrisSpec", "OutputSpec", "ParameterSpec",
           "SobolSpec", "StudySpec", "read_study"]

METHODS = ("morris", "sobol")
#: The summary metrics an output may name (``docs/metrics.md``).
METRICS = ("tsr", "return", "tokens", "llm_time_s", "ri", "time_s", "llm_wait_s", "el", "re")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)


class ParameterSpec(_Strict):
    """One uncertain input: a ``--set`` path, its range and the distribution within it."""

    path: str
    range: tuple[float, float]
    dist: Literal["uniform", "triangular", "normal"] = "uniform"
    mode: float | None = None   # triangular: the peak (default: the middle of the range)
    mean: float | None = None   # normal: truncated to the range (default: its middle)
    sd: float | None = None     # normal: required
    integer: bool = False       # rounded to the nearest integer (robots, slots, k ...)

    @model_validator(mode="after")
    def _check(self) -> ParameterSpec:
        lo, hi = self.range
        if not lo < hi:
            raise ValueError(f"range: empty ([{lo}, {hi}]): give low < high")
        if self.integer and round(hi) - round(lo) < 1:
            raise ValueError(f"range: [{lo}, {hi}] holds one integer only")
        if self.mode is not None and (self.dist != "triangular" or not lo <= self.mode <= hi):
            raise ValueError("mode: a triangular distribution's peak, within the range")
        if self.dist == "normal" and (self.sd is None or self.sd <= 0):
            raise ValueError("sd: a normal distribution needs sd > 0")
        if (self.mean is not None or self.sd is not None) and self.dist != "normal":
            raise ValueError("mean, sd: only for dist: normal")
        if self.mean is not None and not lo <= self.mean <= hi:
            raise ValueError("mean: must lie within the range")
        return self

    @property
    def name(self) -> str:
        return self.path


class OutputSpec(_Strict):
    """A policy's summary metric (in ``condition``; default: the base's only condition)."""

    policy: str
    metric: Literal[METRICS]  # type: ignore[valid-type]
    condition: str | None = None

    @property
    def name(self) -> str:
        return f"{self.policy}.{self.metric}" + (f"@{self.condition}" if self.condition else "")


class DecisionSpec(_Strict):
    """A tuned decision: a stage rule's action at ``stage`` (1 when it is one of ``actions``,
    default any THINK), or, without ``stage``, a fixed rule's tuned k."""

    policy: str
    stage: str | None = None
    actions: list[str] | None = None
    condition: str | None = None

    @property
    def name(self) -> str:
        return f"{self.policy}.{self.stage or 'k'}" + (f"@{self.condition}" if self.condition else "")


class MorrisSpec(_Strict):
    """Morris screening: ``trajectories`` x (parameters + 1) cells on a ``levels`` grid."""

    trajectories: Annotated[int, Field(ge=2, le=1000)] = 10
    levels: Annotated[int, Field(ge=2, le=20)] = 4

    @model_validator(mode="after")
    def _even(self) -> MorrisSpec:
        if self.levels % 2:
            raise ValueError(f"levels: {self.levels} is odd; Morris needs an even number")
        return self


class SobolSpec(_Strict):
    """Sobol indices: ``n`` (a power of 2) x (parameters + 2) cells (2 x parameters + 2 with
    ``second_order``)."""

    n: Annotated[int, Field(ge=8, le=65536)] = 64
    second_order: bool = False

    @model_validator(mode="after")
    def _power(self) -> SobolSpec:
        if self.n & (self.n - 1):
            raise ValueError(f"n: {self.n} is not a power of 2 (Sobol's sequence needs one)")
        return self


class StudySpec(_Strict):
    """The schema of a study file (unknown keys are rejected)."""

    name: FileName | None = None
    description: str = ""
    base: str
    set_: dict[str, Any] = Field(default_factory=dict, alias="set")
    parameters: Annotated[list[ParameterSpec], Field(min_length=2)]
    outputs: list[OutputSpec] = Field(default_factory=list)
    decisions: list[DecisionSpec] = Field(default_factory=list)
    method: Literal[METHODS] = "morris"  # type: ignore[valid-type]
    morris: MorrisSpec = MorrisSpec()
    sobol: SobolSpec = SobolSpec()
    seed: Annotated[int, Field(ge=0)] = 0   # the sampler's and the bootstrap's
    learned: Literal["deploy", "retrain"] = "deploy"

    @model_validator(mode="after")
    def _check(self) -> StudySpec:
        paths = [p.path for p in self.parameters]
        dup = sorted({p for p in paths if paths.count(p) > 1})
        if dup:
            raise ValueError(f"parameters: {dup[0]!r} is given twice")
        if not self.outputs and not self.decisions:
            raise ValueError("outputs: give at least one output or decision")
        names = [o.name for o in [*self.outputs, *self.decisions]]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"outputs: {dup[0]!r} is given twice")
        return self


def read_study(path: str | Path) -> tuple[Path, str, StudySpec]:
    """Read a study file and validate its schema and key paths: (the resolved path, its text,
    the spec). Every mistake is a one-line ``SweepError`` that names the file."""
    p = Path(path)
    if not p.is_file():
        raise SweepError(f"{p}: no such study file" if not p.exists()
                         else f"{p}: is not a study file")
    p = p.resolve()
    text, data = read_yaml_file(p)
    if not isinstance(data, dict):
        raise SweepError(f"{p}: a study file must be a YAML mapping, got {type(data).__name__}")
    try:
        spec = StudySpec.model_validate(data)
    except ValidationError as e:
        errs = e.errors()
        more = f" (and {len(errs) - 1} more)" if len(errs) > 1 else ""
        raise SweepError(f"{p}: {_format_error(errs[0])}{more}") from None
    for i, prm in enumerate(spec.parameters):
        try:
            split_path(prm.path)
        except ScenarioError:
            raise SweepError(f"{p}: parameters[{i}].path: {prm.path!r} is not a key path "
                             "(expected e.g. llm.latency.inflation)") from None
    return p, text, spec


def _format_error(err: dict) -> str:
    """A pydantic error as ``field: message`` (unknown keys: did you mean)."""
    return format_spec_error(err, StudySpec, {
        "parameters": ParameterSpec, "outputs": OutputSpec, "decisions": DecisionSpec,
        "morris": MorrisSpec, "sobol": SobolSpec})
