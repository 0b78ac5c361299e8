"""Pausing a world at its robots' decisions: the one seam between a ``World`` and an agent
outside it (the gymnasium adapter, batched evaluation, the fleet trainer, studies).

A driven robot's decider is an ``ExternalDecider``: ``decide`` returns a fresh
``simpy.Event`` and the robot's process waits on it. ``WorldDriver.advance`` calls
``Environment.step()`` until a step has produced such a request, and stops right after that
step; ``answer`` gives the action with ``Event.succeed(action)``, which schedules the robot's
wake-up at the current instant after every event already due then; stepping goes on at the
next ``advance``. Only public SimPy API is used (``step``, ``Event.succeed``,
``Event.processed``).

What the robot then does is exactly what it does with an inline decider (the answer is an
action index either way), but *when* differs by the events due at the same instant. With one
robot there are none (a decision instant is the robot's own), so a driven episode equals
``World.run`` with a decider that gives the same answers; the one exception is a budget shock
due at exactly a decision instant (a fixed shock time equal to a sum of exact durations),
which runs before the driven robot decides and after the inline one. In a fleet, robots that
decide at the same instant go on in request order after the events already due then (another
robot's slot release or grant), where inline deciders go on at once; with a FIFO endpoint
this rarely shows, by priority it does. Both modes are deterministic.

A world paused at a request runs nothing until it is answered, so how many worlds are
answered together, and in which batches, changes nothing in any of them: ``run_episodes``
with ``batch=1`` and with ``batch=64`` give the same records (one mechanism, tested).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import simpy
from simpy.core import EmptySchedule

from .agent import DecisionContext, RobotAgent
from .config import WorldConfig
from .records import EpisodeRecord
from .world import World

__all__ = ["ExternalDecider", "WorldDriver", "DecideBatch", "run_episodes"]

#: ``decide_batch(obs [B, obs_dim] float32, masks [B, 7] bool) -> B action indices``.
DecideBatch = Callable[[np.ndarray, np.ndarray], Sequence[int]]
#: ``on_error(i, exc)``: hears that episode ``i`` raised ``exc`` (``run_episodes``).
OnError = Callable[[int, Exception], None] | None


class ExternalDecider:
    """A driven robot's decider: each decision waits until ``WorldDriver.answer``.

    While the robot waits, ``ctx`` is the context of its decision (``ctx.obs()``,
    ``ctx.feasible``) and it is in its driver's ``pending`` list.
    """

    __slots__ = ("robot", "ctx", "event", "env", "_pending")
    name = "external"

    def __init__(self, robot: int, pending: list[ExternalDecider]) -> None:
        self.robot = robot
        self.ctx: DecisionContext | None = None
        self.event: simpy.Event | None = None
        self.env: simpy.Environment | None = None  # set by the driver once the world exists
        self._pending = pending

    def reset(self, episode: Any = None) -> None:
        pass

    def decide(self, ctx: DecisionContext) -> simpy.Event:
        self.ctx = ctx
        ev = self.event = simpy.Event(self.env)
        self._pending.append(self)
        return ev


class WorldDriver:
    """One world whose robots all decide externally, advanced from request to request.

    ``advance()`` returns the robots waiting for an answer (their ``ExternalDecider``s, in
    request order), or ``[]`` once the episode has ended (what ``World.run`` runs: until
    ``world.done`` is processed); answer each with ``answer(waiting, action)`` before
    advancing again. ``records()`` gives the finished episode's records.
    """

    __slots__ = ("world", "env", "agents", "deciders", "pending")

    def __init__(self, cfg: WorldConfig, seed: Any, record_steps: bool = False,
                 record_requests: bool = False) -> None:
        self.pending: list[ExternalDecider] = []
        self.deciders = [ExternalDecider(i, self.pending) for i in range(cfg.robots)]
        self.world = World(cfg, seed, self.deciders, record_steps=record_steps,
                           record_requests=record_requests)
        self.env = self.world.env
        self.agents: list[RobotAgent] = self.world.agents
        for d in self.deciders:
            d.env = self.env

    def advance(self) -> list[ExternalDecider]:
        """Step until some robot waits for a decision, or the episode has ended (``[]``).

        Returns at once while a request is still unanswered.
        """
        pending = self.pending
        step, done = self.env.step, self.world.done
        try:
            while not pending and not done.processed:
                step()
        except EmptySchedule:  # pragma: no cover - a robot always has a next event
            raise RuntimeError("simulation ran out of events before the episode ended") from None
        return pending

    def answer(self, waiting: ExternalDecider, action: int) -> None:
        """Give ``waiting``'s robot its action (``Event.succeed``; it goes on when stepped)."""
        self.pending.remove(waiting)
        ev, waiting.event = waiting.event, None
        ev.succeed(action)

    @property
    def ended(self) -> bool:
        """Whether the episode has ended (every robot finished)."""
        return self.world.done.processed

    def records(self) -> list[EpisodeRecord]:
        """The records of the ended episode, fleet-level figures filled in."""
        return self.world.finish_records()


def run_episodes(
    cfg: WorldConfig,
    seeds: Sequence[Any],
    decide_batch: DecideBatch,
    batch: int = 64,
    on_error: OnError = None,
    requests: list[list[dict[str, Any]]] | None = None,
) -> list[list[EpisodeRecord]]:
    """Play the episodes of ``seeds``, every decision answered by ``decide_batch``; each
    episode's records, in order.

    Up to ``batch`` worlds run side by side. A wave gathers every waiting robot of every live
    world (world order, then request order), answers them with one ``decide_batch`` call,
    and runs each world on, right after its answers, to its next requests; a world whose
    episode ends gives its place to the next episode. The records do not depend on
    ``batch``. ``on_error(i, exc)`` is called when episode ``i`` raises (it may raise
    something else); the exception is re-raised after it. ``requests``: a list that receives
    each episode's LLM call records (``World.request_rows``), in order.
    """
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    out: list[list[EpisodeRecord]] = [[] for _ in seeds]
    if requests is not None:
        requests[:] = [[] for _ in seeds]
    live: list[tuple[int, WorldDriver]] = []  # (episode index, its driver)
    next_i = 0
    while live or next_i < len(seeds):
        while len(live) < batch and next_i < len(seeds):
            i, next_i = next_i, next_i + 1
            with _Reported(on_error, i):
                drv = WorldDriver(cfg, seeds[i], record_requests=requests is not None)
            _run_on(i, drv, live, out, on_error, requests)
        if not live:
            continue
        waiting = [w for _, drv in live for w in drv.pending]
        obs = np.array([w.ctx.obs_values() for w in waiting], dtype=np.float32)  # type: ignore[union-attr]
        masks = np.array([w.ctx.feasible for w in waiting], dtype=bool)  # type: ignore[union-attr]
        actions = decide_batch(obs, masks)
        k = 0
        still: list[tuple[int, WorldDriver]] = []
        for i, drv in live:
            with _Reported(on_error, i):
                for w in list(drv.pending):  # (answer removes w from pending)
                    drv.answer(w, actions[k])
                    k += 1
            _run_on(i, drv, still, out, on_error, requests)
        live = still
    return out


def _run_on(i: int, drv: WorldDriver, live: list[tuple[int, WorldDriver]],
            out: list[list[EpisodeRecord]], on_error: OnError,
            requests: list[list[dict[str, Any]]] | None) -> None:
    """Run episode ``i`` on to its next requests: back into ``live`` while a robot waits,
    its records into ``out[i]`` (and its calls into ``requests[i]``) once it has ended."""
    with _Reported(on_error, i):
        waits = bool(drv.advance())
    if waits:
        live.append((i, drv))
    else:
        out[i] = drv.records()
        if requests is not None:
            requests[i] = drv.world.request_rows()


class _Reported:
    """``with _Reported(on_error, i)``: an exception of episode ``i`` goes to
    ``on_error(i, exc)`` first, then on up (a class, not ``@contextmanager``: it is entered
    twice per world and wave)."""

    __slots__ = ("on_error", "i")

    def __init__(self, on_error: OnError, i: int) -> None:
        self.on_error, self.i = on_error, i

    def __enter__(self) -> None:
        return None

    def __exit__(self, kind: Any, exc: BaseException | None, tb: Any) -> bool:
        if isinstance(exc, Exception) and self.on_error is not None:
            self.on_error(self.i, exc)
        return False
