"""One episode's event log: the steps a world recorded (``record_steps=True``) with its records.

A run records the designated episodes of its timeline while it evaluates them (``Job.record``);
``trace_episode`` replays any one episode of a scenario for ``rarrl-des trace``. Recording
changes no result: the world runs the same events and draws the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ..errors import UserError
from ..policies.factory import make_decider, tunable_grid
from ..rl.cache import learned_policy
from ..scenario import Scenario, condition_scenarios, world_config
from ..sim.records import EpisodeRecord, StepRecord
from ..sim.rng import episode_seed_sequence
from ..sim.world import World

__all__ = ["EpisodeTrace", "recorded_steps", "trace_episode"]


@dataclass(frozen=True)
class EpisodeTrace:
    """One episode of one policy: where it ran, its records (one per robot), its steps."""

    policy: str
    condition: str
    split: str
    seed: int
    episode: int
    records: list[EpisodeRecord]
    steps: list[StepRecord]
    deadline_s: float | None = None  # the world's deadline (marked on the timeline)


def recorded_steps(world: World) -> list[StepRecord]:
    """The steps of every robot of a world built with ``record_steps=True``, robot by robot."""
    return [s for ag in world.agents for s in (ag.steps or [])]


def trace_episode(
    scn: Scenario,
    policy: str,
    seed: int = 0,
    episode: int = 0,
    condition: str | None = None,
    split: str = "test",
    params: dict[str, Any] | None = None,
) -> tuple[list[EpisodeRecord], list[StepRecord]]:
    """Re-run one episode with its full event log: ``(records, steps)``.

    Tunable policies use ``params`` if given, else their first candidate.
    """
    conds = dict(condition_scenarios(scn))
    cond_name = condition or next(iter(conds))
    if cond_name not in conds:
        raise UserError(f"unknown condition {cond_name!r}; the scenario has {list(conds)}")
    labels = [p.label for p in scn.policies]
    if policy not in labels:
        raise UserError(f"unknown policy {policy!r}; the scenario has {labels}")
    pcfg = next(p for p in scn.policies if p.label == policy)
    cfg = world_config(conds[cond_name], variant=getattr(pcfg, "variant", "full"))
    chosen = params if params is not None else tunable_grid(pcfg)[0]
    trained = learned_policy(pcfg, scn) if pcfg.is_learned else None
    deciders = [make_decider(pcfg, chosen, trained) for _ in range(cfg.robots)]
    world = World(cfg, episode_seed_sequence(split, seed, episode), deciders, record_steps=True)
    recs = world.run()
    return recs, recorded_steps(world)
