"""Building the simulation's ``WorldConfig`` from a validated scenario.

The sim's constructors check what the schema cannot (a p95/mean beyond any lognormal, a
``cv_scale`` of 0, an empty token table): their ``ValueError`` (or an overflow or division by
zero while a model is set up) becomes a ``ScenarioError`` naming the file and the block.
"""

from __future__ import annotations

from ..errors import DataFileError, ScenarioError
from ..sim.background import BackgroundLoad
from ..sim.config import ObservationSpec, ShockSpec, WorldConfig
from ..sim.endpoint import LLMEndpoint
from ..sim.faults import EndpointFaults
from ..sim.latency import LatencyModel
from ..sim.latency_build import make_latency_model
from ..sim.robot import ActionDurations
from ..sim.tokens import TokenCostModel, TokenModel, UnitCostModel
from ..traces import load_arrivals, load_latency_samples
from .schema import FaultsCfg, Scenario

__all__ = ["world_config"]


def world_config(scn: Scenario, variant: str = "full",
                 include_latency: bool | None = None) -> WorldConfig:
    """The simulation's ``WorldConfig`` for ``scn`` (``variant``: an ablation's switches).

    ``include_latency`` overrides ``observation.include_latency``. A parameter combination
    the simulation refuses is reported as a ``ScenarioError``.
    """
    try:
        return _world_config(scn, variant, include_latency)
    except ValueError as e:
        raise ScenarioError(f"{_where(scn)}: {e}") from None
    except ArithmeticError as e:
        raise ScenarioError(f"{_where(scn)}: {_not_computable(e)}") from None


def _not_computable(e: ArithmeticError) -> str:
    # The schema's bounds keep each value computable; a combination at their edges can still
    # divide by zero or overflow while a model is set up. Say so rather than crash later.
    return f"these values cannot be computed ({type(e).__name__}: {e})"


def _where(scn: Scenario) -> str:
    return str(scn.source) if scn.source else "<scenario>"


def _world_config(scn: Scenario, variant: str, include_latency: bool | None) -> WorldConfig:
    latency, tokens = _latency_model(scn), _token_model(scn)
    faults = _faults(scn.llm.faults) if scn.llm.faults is not None else None
    concurrency, discipline = scn.llm.concurrency, scn.llm.discipline

    background = _background(scn, latency)

    def make_endpoint(env, streams):
        ep = LLMEndpoint(env, latency, tokens, streams.llm_latency, streams.llm_tokens,
                         concurrency=concurrency, discipline=discipline, faults=faults,
                         fault_stream=streams.faults)
        if background is not None:
            background.start(env, ep, streams.background)
        return ep

    obs = scn.observation
    durations = ActionDurations(
        {k: (v.mean_s, v.cv) for k, v in scn.robot.durations.items()},
        inflation=scn.robot.inflation, cv_scale=scn.robot.cv_scale,
    )
    return WorldConfig(
        task_kind=scn.task.kind,
        task_params=scn.task.task_params(),
        horizon=scn.task.horizon,
        deadline_s=scn.task.deadline_s,
        difficulty=(scn.task.difficulty.low, scn.task.difficulty.high),
        durations=durations,
        reasoning=scn.reasoning.params(),
        reward=scn.reward.params(),
        budget_tokens=scn.budget.token_range(),
        shocks=tuple(ShockSpec(s.fraction, tuple(s.window_s)) for s in scn.budget.shocks),
        make_endpoint=make_endpoint,
        allowed_actions=scn.allowed_actions(variant),
        observation=ObservationSpec(
            history_k=obs.history_k,
            include_budget=obs.include_budget and variant != "no_budget",
            include_history=obs.include_history and variant != "no_history",
            include_latency=(obs.include_latency if include_latency is None else include_latency)
            and variant != "blind",
            latency_ref_s=obs.latency_ref_s,
            include_load=obs.include_load and variant != "blind",
            latency_inflation=scn.llm.latency.inflation if variant == "privileged" else None,
        ),
        robots=scn.fleet.robots,
        priority_by_robot=scn.fleet.priority_by_robot,
    )


def _latency_model(scn: Scenario) -> LatencyModel:
    lat = scn.llm.latency
    samples = None
    if lat.dist == "empirical":
        try:
            samples = load_latency_samples(scn.resolve_path(lat.path), column=lat.column)
        except DataFileError as e:  # name the scenario file and the field too
            raise DataFileError(f"{_where(scn)}: llm.latency.path: {e}") from None
    try:
        return make_latency_model(
            lat.dist, mean_s=lat.mean_s, p95_s=lat.p95_s, std_s=lat.std_s, samples=samples,
            inflation=lat.inflation, cv_scale=lat.cv_scale,
            heavy_tail=lat.heavy_tail.model_dump() if lat.heavy_tail else None,
            token_linear=lat.token_linear.model_dump(exclude_none=True) if lat.token_linear else None,
            shift_s=lat.shift_s or 0.0,
            components=[c.model_dump(exclude_none=True) for c in lat.components]
            if lat.components is not None else None,
        )
    except ValueError as e:
        raise ScenarioError(f"{_where(scn)}: llm.latency: {e}") from None
    except ArithmeticError as e:
        raise ScenarioError(f"{_where(scn)}: llm.latency: {_not_computable(e)}") from None


def _token_model(scn: Scenario) -> TokenCostModel:
    tok = scn.llm.tokens
    try:
        if tok.model == "tokens":
            return TokenModel(tok.prompt_tokens, tok.mean_total_at_512, tok.completion_cv)
        return UnitCostModel(tok.unit_ranges, tok.tokens_per_unit)
    except ValueError as e:
        raise ScenarioError(f"{_where(scn)}: llm.tokens: {e}") from None
    except ArithmeticError as e:
        raise ScenarioError(f"{_where(scn)}: llm.tokens: {_not_computable(e)}") from None


def _background(scn: Scenario, latency: LatencyModel) -> BackgroundLoad | None:
    """``llm.background`` as a ``BackgroundLoad`` (the trace read once per world config).
    Gamma arrivals the endpoint cannot serve (offered load >= 1) with no deadline are refused:
    the queue would grow for as long as the episode, and the episode would practically never
    end (issue 30 item 5)."""
    bg = scn.llm.background
    if bg is None:
        return None
    if bg.rate_per_s is not None:
        load = bg.rate_per_s * latency.mean_s / scn.llm.concurrency
        if load >= 1.0 and scn.task.deadline_s is None:
            raise ScenarioError(
                f"{_where(scn)}: llm.background.rate_per_s: {bg.rate_per_s:g} requests/s need "
                f"{load:.3g}x what the endpoint serves (concurrency {scn.llm.concurrency}, mean "
                f"latency {latency.mean_s:.3g} s) and task.deadline_s is not set: the queue "
                "grows without end and no episode finishes; lower the rate or set a deadline")
        return BackgroundLoad(rate_per_s=bg.rate_per_s, cv=bg.cv,
                              mean_completion_tokens=bg.completion_tokens)
    try:
        trace = load_arrivals(scn.resolve_path(bg.trace))  # type: ignore[arg-type]
    except DataFileError as e:  # name the scenario file and the field too
        raise DataFileError(f"{_where(scn)}: llm.background.trace: {e}") from None
    return BackgroundLoad(trace.times_s, trace.completion_tokens, time_scale=bg.time_scale)


def _faults(f: FaultsCfg) -> EndpointFaults:
    return EndpointFaults(
        timeout_s=f.timeout_s, p_transient=f.p_transient, rpm=f.rpm, tpm=f.tpm,
        max_retries=f.max_retries, base_s=f.backoff_base_s, factor=f.backoff_factor,
        max_backoff_s=f.max_backoff_s, jitter=f.jitter, outages=[tuple(w) for w in f.outages],
    )
