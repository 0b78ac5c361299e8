"""The ``llm`` section of a scenario: the endpoint, its latency model, tokens and faults.

Split from ``schema`` (which imports these models) so that the LLM endpoint's keys have one
module. ``llm_hash_view`` keeps the world hash of a scenario that uses none of the keys added
for measured providers (``shift_s``, ``components``, ``token_linear.itl``, ``background``) what it was
before they existed, so cached policies stay valid.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field, field_validator, model_validator

from ..sim.endpoint import LLMEndpoint
from ..sim.faults import EndpointFaults
from ..sim.latency import PAPER_MEAN_S
from ..sim.latency_build import make_latency_model
from ..sim.tokens import TokenModel, UnitCostModel
from .fields import (
    CV,
    MAX_CV,
    MAX_FACTOR,
    MIN_CV,
    Factor,
    Float,
    Int,
    NonNeg,
    NonNegInt,
    Pos,
    PosInt,
    PosSeconds,
    Prob,
    Seconds,
    Strict,
    sim_default,
)

__all__ = ["BackgroundCfg", "ComponentCfg", "FaultsCfg", "HeavyTailCfg", "LLMCfg", "LatencyCfg", "ParametricCfg",
           "TokenLinearCfg", "TokensCfg", "llm_hash_view"]

#: Keys added after the world hash was defined; left out of it while they are unset.
_NEW_LATENCY_KEYS = ("shift_s", "components")


def llm_hash_view(llm: dict[str, Any]) -> dict[str, Any]:
    """``llm`` (a JSON dump) without the newer keys that are unset (see the module docstring)."""
    if llm.get("background") is None:
        llm.pop("background", None)
    lat = llm["latency"]
    for k in _NEW_LATENCY_KEYS:
        if lat.get(k) is None:
            lat.pop(k, None)
    if lat.get("token_linear") is not None and lat["token_linear"].get("itl") is None:
        lat["token_linear"].pop("itl", None)
    return llm


def _check_spread(mean: float, p95_s: float | None, std_s: float | None,
                  shift_s: float | None) -> None:
    """The checks a mean, a spread and a floor share (a latency model or a component)."""
    if p95_s is not None and std_s is not None:
        raise ValueError("give p95_s or std_s, not both")
    if p95_s is not None and p95_s <= mean:
        raise ValueError(f"p95_s ({p95_s}) must be above mean_s ({mean})")
    if std_s is not None and not MIN_CV <= std_s / mean <= MAX_CV:
        raise ValueError(f"std_s ({std_s}) must be between {MIN_CV:g} and {MAX_CV:g} times "
                         f"mean_s ({mean}): no latency model computes a CV of {std_s / mean:.3g}")
    if shift_s:
        if not shift_s < mean:
            raise ValueError(f"shift_s ({shift_s}) must be below mean_s ({mean})")
        if p95_s is None and std_s is None:
            raise ValueError("a shifted latency (shift_s) needs its spread: p95_s or std_s")
        spread = std_s if std_s is not None else p95_s - shift_s  # type: ignore[operator]
        if spread / (mean - shift_s) > MAX_CV:
            raise ValueError(f"shift_s ({shift_s}) leaves a part above the floor with a CV "
                             f"above {MAX_CV:g}")


class ParametricCfg(Strict):
    """A parametric model: a mixture's component or the time per output token."""

    dist: Literal["lognormal", "gamma", "weibull", "exponential"]
    mean_s: PosSeconds
    p95_s: PosSeconds | None = None
    std_s: PosSeconds | None = None
    shift_s: Seconds | None = None

    @model_validator(mode="after")
    def _consistent(self) -> ParametricCfg:
        if self.dist == "exponential" and (self.p95_s or self.std_s or self.shift_s):
            raise ValueError("dist 'exponential' takes no p95_s, std_s or shift_s")
        _check_spread(self.mean_s, self.p95_s, self.std_s, self.shift_s)
        return self


class ComponentCfg(ParametricCfg):
    """One component of ``dist: mixture``."""

    weight: Annotated[Float, Field(gt=0.0, le=1e6)] = 1.0


class HeavyTailCfg(Strict):
    p: Prob
    scale: Annotated[Float, Field(ge=1.0, le=MAX_FACTOR)]


class TokenLinearCfg(Strict):
    tpot_s: Seconds | None = None
    itl: ParametricCfg | None = None
    mean_completion_tokens: Pos | None = None

    @model_validator(mode="after")
    def _one_per_token_time(self) -> TokenLinearCfg:
        if (self.tpot_s is None) == (self.itl is None):
            raise ValueError("give tpot_s (a fixed time per token) or itl (a drawn one), not both")
        return self


class LatencyCfg(Strict):
    """Service-time model of one LLM call (see docs/scenarios.md)."""

    dist: Literal["lognormal", "gamma", "weibull", "empirical", "exponential", "mixture"] = "lognormal"
    mean_s: PosSeconds | None = None
    p95_s: PosSeconds | None = None
    std_s: PosSeconds | None = None
    path: str | None = None
    column: str | None = None
    inflation: Factor = sim_default(make_latency_model, "inflation")
    cv_scale: Annotated[NonNeg, Field(le=MAX_CV)] = sim_default(make_latency_model, "cv_scale")
    heavy_tail: HeavyTailCfg | None = None
    token_linear: TokenLinearCfg | None = None
    shift_s: Seconds | None = None
    components: Annotated[list[ComponentCfg], Field(min_length=1, max_length=16)] | None = None

    @model_validator(mode="after")
    def _consistent(self) -> LatencyCfg:
        # Without mean_s the latency models use the paper's mean.
        mean = self.mean_s or PAPER_MEAN_S
        if (self.dist == "mixture") != (self.components is not None):
            raise ValueError("dist 'mixture' needs 'components', and only it takes them")
        if self.dist == "mixture" and (self.mean_s or self.p95_s or self.std_s or self.shift_s):
            raise ValueError("dist 'mixture' takes its mean and spread from its components")
        if self.dist in ("empirical", "exponential") and self.shift_s:
            raise ValueError(f"dist {self.dist!r} takes no shift_s")
        _check_spread(mean, self.p95_s, self.std_s, self.shift_s)
        if self.dist == "empirical" and not self.path:
            raise ValueError("dist 'empirical' needs a 'path' to a latency trace")
        if self.dist != "empirical" and (self.path or self.column):
            raise ValueError("'path' and 'column' are only for dist 'empirical'")
        if self.dist == "exponential" and (self.p95_s or self.std_s):
            raise ValueError("dist 'exponential' takes no p95_s or std_s")
        return self


class TokensCfg(Strict):
    """Tokens per call: real token counts, or the abstract tasks' cost units."""

    model: Literal["tokens", "units"] = "tokens"
    prompt_tokens: dict[str, NonNegInt] = TokenModel().prompt_tokens
    mean_total_at_512: Pos = sim_default(TokenModel, "mean_total_at_512")
    completion_cv: CV = sim_default(TokenModel, "completion_cv")
    unit_ranges: dict[Int, dict[str, tuple[NonNeg, NonNeg]]] | None = None
    tokens_per_unit: Pos = sim_default(UnitCostModel, "tokens_per_unit")

    @field_validator("prompt_tokens")
    @classmethod
    def _every_role(cls, v: dict[str, int]) -> dict[str, int]:
        """A role left out keeps its default prompt (every call has one); an unknown role is
        refused (it would never be used, so it is a typo)."""
        default = TokenModel().prompt_tokens
        unknown = sorted(set(v) - set(default))
        if unknown:
            raise ValueError(f"unknown role(s) {unknown}; the roles are {sorted(default)}")
        return {**default, **v}


_EF = EndpointFaults()


class FaultsCfg(Strict):
    """Real endpoint behaviour: timeouts, transient errors, rate limits, outages."""

    timeout_s: PosSeconds | None = _EF.timeout_s
    p_transient: Prob = _EF.p_transient
    rpm: Pos | None = _EF.rpm
    tpm: Pos | None = _EF.tpm
    max_retries: Annotated[Int, Field(ge=0, le=100)] = _EF.max_retries
    backoff_base_s: Seconds = _EF.base_s
    backoff_factor: Annotated[Float, Field(ge=1.0)] = _EF.factor
    max_backoff_s: Seconds = _EF.max_backoff_s
    jitter: Literal["none", "full", "equal"] = _EF.jitter  # type: ignore[assignment]
    outages: list[tuple[NonNeg, NonNeg]] = list(_EF.outages)

    @field_validator("outages")
    @classmethod
    def _outages(cls, v: list[tuple[float, float]]) -> list[tuple[float, float]]:
        for lo, hi in v:
            if not lo < hi:
                raise ValueError(f"outage window ({lo}, {hi}): start must be before end")
        return v


class BackgroundCfg(Strict):
    """Other tenants' requests on the shared endpoint (``sim.background``): a replayed
    arrival trace, or Gamma arrivals with a set rate and CV."""

    trace: str | None = None
    time_scale: Factor = 1.0
    rate_per_s: Annotated[Float, Field(gt=0.0, le=1e6)] | None = None
    cv: CV = 1.0
    completion_tokens: Annotated[Int, Field(ge=0, le=1_000_000)] = 150

    @model_validator(mode="after")
    def _one_source(self) -> BackgroundCfg:
        if (self.trace is None) == (self.rate_per_s is None):
            raise ValueError("give 'trace' (an arrival trace) or 'rate_per_s' (Gamma arrivals), "
                             "not both")
        return self


class LLMCfg(Strict):
    concurrency: PosInt = sim_default(LLMEndpoint, "concurrency")
    discipline: Literal["fifo", "priority"] = sim_default(LLMEndpoint, "discipline")
    latency: LatencyCfg = LatencyCfg()
    tokens: TokensCfg = TokensCfg()
    faults: FaultsCfg | None = None
    background: BackgroundCfg | None = None
