"""The step-level adapter (DESIGN.md 3.8): one robot's decisions as a ``gymnasium.Env``.

The world runs its decision loop (3.1) unchanged, driven by ``sim.driver.WorldDriver``: the
robot's decider is an ``ExternalDecider``, so each decision pauses the world right after the
SimPy step that asked for it. ``reset`` builds a fresh world and advances it to the first
request; ``step(a)`` answers the pending request with ``a`` and advances to the next request
or the end of the episode. So one ``step`` is exactly one decision step of the world, and its
reward is that step's reward (``r = success*[done] - lam*dt/t_ref - mu*[failed]
(- lam_tok*tokens/B)``, 3.7): everything that happens between two decision points belongs to
the decision that caused it. An episode played through the adapter is the episode
``World.run`` plays with the same answers (see ``sim.driver`` for the one degenerate
exception, a budget shock at exactly a decision instant).

Observation: ``WorldConfig.feature_names()``, all in [0, 1] (``Box(0, 1)``); the history pairs
sit at ``history_slice()``. Action: ``Discrete(7)`` (``sim.actions`` encoding, 0 = ACT).
``info["action_mask"]`` / ``action_masks()`` give the feasibility of the *next* decision
(a THINK whose worst-case token cost exceeds the remaining budget, or one the variant
disallows, is masked; ACT never is). An infeasible action passed to ``step`` is not an error:
the world downgrades it to ACT (counted in ``info["episode"]["downgraded"]``). ``cost`` is in
kilo-tokens (``COST_UNIT_TOKENS``).

Episode ends: ``terminated`` when the task ended, and also at the horizon or the deadline when
the observation shows the time (``time_used``; the time limit is then part of the MDP, so the
learner does not bootstrap it); ``truncated`` there only for a variant without the time in the
observation (``no_budget``), whose policy cannot see the cut. ``info["episode"]`` keeps the
world's own record (``terminated``: the task ended).

Seeding: each episode's ``SeedSequence`` is ``SeedSequence([split_id, draw])`` with ``draw``
taken from the env's ``np_random`` (gymnasium seeding), so ``reset(seed=s)`` is reproducible;
``reset(options={"episode_seed": ss})`` replays exactly the episode that the baseline runner
plays for ``ss`` (common random numbers), e.g. ``rng.episode_seed_sequence("test", 0, 7)``.
"""

from __future__ import annotations

import operator
from collections.abc import Sequence
from pathlib import Path
from typing import Any, get_args

import gymnasium as gym
import numpy as np

from ..scenario import Scenario, load_scenario, world_config
from ..scenario.policy_schema import Variant
from ..sim.actions import N_ACTIONS
from ..sim.agent import RobotAgent
from ..sim.config import WorldConfig
from ..sim.driver import ExternalDecider, WorldDriver
from ..sim.rng import SPLITS
from ..sim.tokens import COST_UNIT_TOKENS
from ..sim.world import World
from .worlds import WorldGrid

#: The ablations ``make_env`` builds (``variant``).
VARIANTS = get_args(Variant)

__all__ = ["SPEC_ID", "OrchestrationEnv", "make_env", "episode_stats"]

_ACT_ONLY = (True,) + (False,) * (N_ACTIONS - 1)
#: The spec id of an adapter built directly (``make_env``, the class): not registered, but a
#: spec that remakes it, as ``gymnasium.utils.env_checker.check_env`` expects (without one it
#: warns that it cannot test the render modes). ``gym.make`` of a registered id
#: (``rarrl_des.envs``) sets that id's spec instead.
SPEC_ID = "rarrl-des/Orchestration-v0"


def time_is_observed(cfg: WorldConfig) -> bool:
    """Whether the observation shows the time left (``time_used``: steps over the horizon and
    seconds over the deadline, whichever is nearer)."""
    return "time_used" in cfg.feature_names()


def episode_end(rec: Any, time_observed: bool) -> tuple[bool, bool]:
    """``(terminated, truncated)`` of an ended episode for the learner. A horizon or deadline
    end is terminal when the observation shows the time (the state is the last one of the
    MDP: no bootstrap); without the time it is a cut the policy cannot see (bootstrapped)."""
    terminated, truncated = bool(rec.terminated), bool(rec.truncated) and not rec.terminated
    if truncated and time_observed:
        return True, False
    return terminated, truncated


class OrchestrationEnv(gym.Env):
    """One robot's orchestration decisions (ACT or THINK(roles, level)) as a gymnasium env.

    Parameters: ``cfg`` (a single-robot ``WorldConfig``), ``split`` (seed split of the episodes
    drawn on ``reset``: "train", "validation" or "test"), ``seed`` (seeds ``np_random`` when
    ``reset`` is first called without a seed; give each env of a vector its own),
    ``record_steps`` (keep ``StepRecord``s on ``env.agent.steps``), ``scenario_hash``,
    ``variant`` (recorded only), ``episode_key`` (info key of the episode summary).
    """

    metadata = {"render_modes": []}
    render_mode = None

    def __init__(
        self,
        cfg: WorldConfig,
        *,
        split: str = "train",
        seed: int | None = 0,
        record_steps: bool = False,
        scenario_hash: str | None = None,
        variant: str = "full",
        episode_key: str = "episode",
        render_mode: str | None = None,
        worlds: Sequence[WorldConfig] = (),
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (no rendering), got {render_mode!r}")
        if cfg.robots != 1:
            raise ValueError(
                f"OrchestrationEnv controls one robot, but the config has {cfg.robots} "
                "(set fleet.robots: 1 for single-robot training)")
        if split not in SPLITS:
            raise ValueError(f"split must be one of {sorted(SPLITS)}, got {split!r}")
        self.cfg = cfg
        #: Worlds to draw each episode's from (``training.randomize``), else ``cfg`` always.
        # (a randomize grid is built when drawn: its first world checked now, the rest then)
        lazy = isinstance(worlds, WorldGrid)
        self.worlds = worlds if lazy else tuple(worlds)
        if any(w.feature_names() != cfg.feature_names()
               for w in (self.worlds[:1] if lazy else self.worlds)):
            raise ValueError("every world of `worlds` must have the observation of `cfg`")
        self.split = split
        self.split_id = SPLITS[split]
        self.variant = variant
        self.scenario_hash = scenario_hash
        self.record_steps = record_steps
        self.episode_key = episode_key
        self._first_seed = seed  # for the first reset without a seed; None after any reset
        self.feature_names: list[str] = cfg.feature_names()
        self.time_observed = time_is_observed(cfg)
        self.history_slice: tuple[int, int, int] | None = cfg.history_slice()
        self.allowed_actions = tuple(cfg.allowed_actions)
        self.observation_space = gym.spaces.Box(
            0.0, 1.0, shape=(len(self.feature_names),), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(N_ACTIONS)
        self.episode_seed: np.random.SeedSequence | None = None
        self.driver: WorldDriver | None = None
        self.agent: RobotAgent | None = None
        self._waiting: ExternalDecider | None = None  # the robot's pending decision
        self._feasible: list[bool] = list(_ACT_ONLY)
        self._mask = np.array(_ACT_ONLY, dtype=bool)
        self._done = True
        self.spec = gym.envs.registration.EnvSpec(
            SPEC_ID, entry_point=OrchestrationEnv, kwargs=dict(
                cfg=cfg, split=split, seed=seed, record_steps=record_steps,
                scenario_hash=scenario_hash, variant=variant, episode_key=episode_key,
                worlds=self.worlds))

    # -- gymnasium API ---------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is None:
            seed = self._first_seed
        self._first_seed = None  # from now on np_random goes on, unless a seed is given
        super().reset(seed=seed)
        ss = options.get("episode_seed") if options else None
        if ss is None:
            ss = np.random.SeedSequence(
                [self.split_id, int(self.np_random.integers(0, 2**63))])
        elif not isinstance(ss, np.random.SeedSequence):
            ss = np.random.SeedSequence(ss)
        self.episode_seed = ss
        cfg = self.cfg
        if self.worlds:  # drawn after the episode's seed: without worlds, nothing changes
            cfg = self.worlds[int(self.np_random.integers(len(self.worlds)))]
        drv = self.driver = WorldDriver(cfg, ss, record_steps=self.record_steps)
        self.agent = drv.agents[0]
        if not drv.advance():  # pragma: no cover - the loop decides before its first step
            raise RuntimeError("the episode ended before its first decision")
        waiting = self._waiting = drv.pending[0]
        ctx = waiting.ctx
        self._done = False
        feas = self._feasible = ctx.feasible
        mask = self._mask = np.array(feas, dtype=bool)
        return ctx.obs(), {"action_mask": mask}

    def step(self, action):
        if self._done:
            raise RuntimeError("step() called on a finished episode (or before reset())")
        a = _action_index(action)
        drv = self.driver
        agent = self.agent
        drv.answer(self._waiting, a)
        pending = drv.advance()
        li = agent.last_info
        tokens = li["tokens"]
        if pending:
            waiting = self._waiting = pending[0]
            ctx = waiting.ctx
            feas = self._feasible = ctx.feasible
            mask = self._mask = np.array(feas, dtype=bool)
            info = {"action_mask": mask, "dt": li["dt"], "tokens": tokens,
                    "llm_time_s": li["llm_time_s"], "cost": tokens / COST_UNIT_TOKENS,
                    "think": li["think"], "failed": li["failed"]}
            return ctx.obs(), li["reward"], False, False, info
        # The episode ended with this step.
        self._done = True
        self._waiting = None
        drv.records()
        rec = agent.rec
        self._feasible = list(_ACT_ONLY)
        mask = self._mask = np.array(_ACT_ONLY, dtype=bool)
        info = {"action_mask": mask, "dt": li["dt"], "tokens": tokens,
                "llm_time_s": li["llm_time_s"], "cost": tokens / COST_UNIT_TOKENS,
                "think": li["think"], "failed": li["failed"],
                "is_success": bool(rec.success),
                self.episode_key: episode_stats(self)}
        terminated, truncated = episode_end(rec, self.time_observed)
        return agent.observation(), li["reward"], terminated, truncated, info

    def action_masks(self) -> np.ndarray:
        """Feasibility of the pending decision (sb3-contrib ``MaskablePPO`` convention)."""
        return self._mask

    def close(self) -> None:
        self.driver = None
        self.agent = None
        self._waiting = None
        self._done = True

    # -- helpers -----------------------------------------------------------------------------

    @property
    def world(self) -> World | None:
        return self.driver.world if self.driver is not None else None

    @property
    def context(self) -> Any:
        """The pending decision's ``sim.agent.DecisionContext`` (its stage, its features),
        None once the episode ended: what a rule playing through the adapter reads."""
        return self._waiting.ctx if self._waiting is not None else None

    @property
    def feasible(self) -> list[bool]:
        """The pending decision's feasibility as a list of 7 bools."""
        return self._feasible

    def __repr__(self) -> str:
        return (f"OrchestrationEnv(task={self.cfg.task_kind!r}, variant={self.variant!r}, "
                f"split={self.split!r}, obs_dim={len(self.feature_names)})")

    __str__ = __repr__


def episode_stats(env: OrchestrationEnv) -> dict[str, float]:
    """Summary of the env's current (or last) episode, as in ``info["episode"]``.

    ``return``/``r``, ``length``/``l`` (decision steps; ``r``, ``l`` are the keys SB3's logger
    reads), ``success``, ``terminated``, ``truncated``, ``tokens``, ``cost`` (kilo-tokens),
    ``time_s`` (wall-clock s), ``llm_time_s`` (queue wait included), ``llm_wait_s``, ``ri``
    (THINKs carried out), ``downgraded`` (infeasible THINKs executed as ACT).
    """
    if env.agent is None:
        raise RuntimeError("no episode: call reset() first")
    rec = env.agent.rec
    ret = float(rec.return_)
    length = int(rec.steps)
    tokens = float(rec.tokens)
    time_s = float(rec.time_s) if env._done else float(env.agent.env.now)
    return {
        "return": ret, "length": length, "r": ret, "l": length,
        "success": float(rec.success), "terminated": float(rec.terminated),
        "truncated": float(rec.truncated), "tokens": tokens, "cost": tokens / COST_UNIT_TOKENS,
        "time_s": time_s, "llm_time_s": float(rec.llm_time_s),
        "llm_wait_s": float(rec.llm_wait_s), "ri": float(rec.ri),
        "downgraded": float(rec.downgraded),
    }


def make_env(
    scenario: Any,
    variant: str = "full",
    split: str = "train",
    seed: int | None = 0,
    include_latency: bool | None = None,
    **kw: Any,
) -> OrchestrationEnv:
    """The adapter for ``scenario`` (a ``Scenario``, a path to a YAML file, or a ``WorldConfig``).

    ``variant`` selects an ablation ("full", "no_budget", "no_history", "planner_only",
    "verifier_only", "fixed_level") or an observation option ("privileged": the true latency
    inflation too; "blind": no latency and load features); ``include_latency`` overrides the scenario's
    ``observation.include_latency``; other keywords go to ``OrchestrationEnv``.
    """
    _check_make_env(scenario, variant, include_latency)
    if isinstance(scenario, WorldConfig):
        if include_latency is not None:
            raise ValueError("include_latency applies to a Scenario, not to a WorldConfig")
        return OrchestrationEnv(scenario, split=split, seed=seed, variant=variant, **kw)
    if isinstance(scenario, (str, Path)):
        scenario = load_scenario(scenario)
    cfg = world_config(scenario, variant=variant, include_latency=include_latency)
    kw.setdefault("scenario_hash", scenario.world_hash())
    return OrchestrationEnv(cfg, split=split, seed=seed, variant=variant, **kw)


def _action_index(action: Any) -> int:
    """An action as an index: an integer (Python, numpy, a one-element integer array) in
    ``[0, N_ACTIONS)``; ``1.5`` was truncated to 1 and ``True`` taken as 1 (issue 30 item 10)."""
    if isinstance(action, (bool, np.bool_)):
        raise ValueError(f"action must be an integer in [0, {N_ACTIONS}), got {action!r}")
    try:
        a = operator.index(action)
    except TypeError:
        arr = np.asarray(action)
        if arr.size != 1 or not np.issubdtype(arr.dtype, np.integer):
            raise ValueError(f"action must be an integer in [0, {N_ACTIONS}), got {action!r}") from None
        a = int(arr.reshape(()))
    if not 0 <= a < N_ACTIONS:
        raise ValueError(f"action must be in [0, {N_ACTIONS}), got {action!r}")
    return a


def _check_make_env(scenario: Any, variant: Any, include_latency: Any) -> None:
    """``make_env``'s arguments, each named: ``variant="no_budjet"`` built the full model and
    ``include_latency="yes"`` was taken as true (issue 30 item 10)."""
    if not isinstance(scenario, (Scenario, WorldConfig, str, Path)):
        raise TypeError("make_env: scenario must be a Scenario, a WorldConfig or the path of "
                        f"a scenario file, got {type(scenario).__name__}")
    if variant not in VARIANTS:
        raise ValueError(f"make_env: variant {variant!r}: expected one of {', '.join(VARIANTS)}")
    if include_latency is not None and not isinstance(include_latency, bool):
        raise TypeError(f"make_env: include_latency must be True, False or None, got "
                        f"{include_latency!r}")
