"""The world model (DESIGN.md 3): latency, the LLM endpoint, tokens, budget, the robot and its
tasks, what thinking does, the robot's decision loop, the world, and the driver that pauses a
world at its decisions. Imports only simpy, numpy and the standard library.

Modules, bottom up: ``rng`` (per-purpose random streams), ``latency`` (service-time
models) and ``latency_build`` (a model from scenario fields), ``tokens`` (tokens per call),
``faults`` and ``endpoint_stats`` (what ``endpoint``, the shared LLM endpoint, applies and
keeps), ``budget``, ``robot`` (executor actions and durations), ``tasks``, ``actions`` (the 7
orchestration actions: the one encoding), ``reasoning`` (guidance), ``records``, ``config``
(``WorldConfig`` and its parts), ``agent`` (one robot's decision loop and observation),
``world`` (one episode), ``driver`` (pausing a world at its decisions for an outside agent).
"""

from .actions import (
    ACT,
    ACTION_NAMES,
    FULL_REASONING,
    LEVEL_MAX_TOKENS,
    N_ACTIONS,
    PAPER_PRESET,
    PLANNER,
    ROLE_SETS,
    VERIFIER,
    action_index,
    action_name,
    decode_action,
)
from .agent import DecisionContext, RobotAgent
from .budget import Budget
from .config import ObservationSpec, RewardParams, ShockSpec, WorldConfig, think_limits
from .driver import DecideBatch, ExternalDecider, WorldDriver, run_episodes
from .endpoint import CallResult, LLMEndpoint
from .faults import EndpointFaults
from .latency import (
    EmpiricalLatency,
    ExponentialLatency,
    GammaLatency,
    HeavyTailMixture,
    LatencyModel,
    LognormalLatency,
    TokenLinearLatency,
    WeibullLatency,
)
from .latency_build import make_latency_model
from .reasoning import Guidance, ReasoningParams
from .records import EpisodeRecord, StepRecord
from .rng import EpisodeStreams, SeedKey, episode_seed_key, episode_seed_sequence
from .robot import ACTION_KINDS, ActionDurations
from .tasks import (
    TASKS,
    DecompositionTask,
    DeliveryTask,
    InspectionTask,
    NavigationTask,
    StructuredNavigationTask,
    Task,
)
from .tokens import COST_UNIT_TOKENS, TokenModel, UnitCostModel
from .world import World

__all__ = [
    # the world and its configuration
    "World", "WorldConfig", "RewardParams", "ShockSpec", "ObservationSpec", "think_limits",
    "RobotAgent", "DecisionContext", "EpisodeRecord", "StepRecord",
    # driving a world from outside
    "WorldDriver", "ExternalDecider", "DecideBatch", "run_episodes",
    # the LLM endpoint, latency and tokens
    "LLMEndpoint", "EndpointFaults", "CallResult", "LatencyModel", "LognormalLatency",
    "GammaLatency", "WeibullLatency", "ExponentialLatency", "EmpiricalLatency",
    "HeavyTailMixture", "TokenLinearLatency", "make_latency_model", "TokenModel",
    "UnitCostModel", "COST_UNIT_TOKENS",
    # budget, robot, tasks, reasoning
    "Budget", "ActionDurations", "ACTION_KINDS", "TASKS", "Task", "DeliveryTask",
    "NavigationTask", "InspectionTask", "DecompositionTask", "StructuredNavigationTask",
    "Guidance", "ReasoningParams",
    # the 7 orchestration actions
    "ACT", "N_ACTIONS", "ACTION_NAMES", "ROLE_SETS", "LEVEL_MAX_TOKENS", "PLANNER", "VERIFIER",
    "PAPER_PRESET", "FULL_REASONING", "action_index", "action_name", "decode_action",
    # seeds
    "EpisodeStreams", "SeedKey", "episode_seed_key", "episode_seed_sequence",
]
