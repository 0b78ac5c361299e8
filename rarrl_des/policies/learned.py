"""Learned orchestration policies (PPO / constrained PPO) behind the Decider interface."""

from __future__ import annotations

from typing import Any

import numpy as np
import simpy

from ..sim.world import DecisionContext


class LearnedDecider:
    """Asks a trained ``OrchestrationPolicy`` for the action of each decision (masked).

    Deterministic decisions go through the policy's numpy copy (``policy.fast_actor()``,
    same answers as ``policy.predict``, several times cheaper at batch size 1); sampled
    ones, and policies without a numpy copy, through ``policy.predict``.
    """

    def __init__(self, policy: Any, name: str, deterministic: bool = True) -> None:
        self.policy = policy
        self.name = name
        self.deterministic = deterministic
        self._mask = np.ones(7, dtype=bool)
        fast = getattr(policy, "fast_actor", None)
        self._fast = fast() if deterministic and fast is not None else None

    def reset(self, episode: Any = None) -> None:
        pass

    def decide(self, ctx: DecisionContext) -> int:
        if self._fast is not None:
            return self._fast.decide(ctx.obs(), ctx.feasible)
        self._mask[:] = ctx.feasible
        return self.policy.predict(ctx.obs(), self._mask, deterministic=self.deterministic)


# --- batched evaluation: many episodes side by side, one forward per round ------------------


class _PendingDecider:
    """A robot's decider in ``run_batched``: parks each decision until the batch answers it.

    ``decide`` returns an event that is never scheduled; ``answer`` processes it on the spot
    (``resume_now``), so the robot goes on exactly where an inline decider would have let it
    go on, before any other event of its world: the world's events run in the same order,
    with the same ids, as with ``LearnedDecider``.
    """

    __slots__ = ("env", "pending", "ctx", "event")
    name = "batched"

    def __init__(self, env: simpy.Environment, pending: list) -> None:
        self.env = env
        self.pending = pending  # the world's queue of deciders waiting for an answer
        self.ctx: DecisionContext | None = None
        self.event: simpy.Event | None = None

    def reset(self, episode: Any = None) -> None:
        pass

    def decide(self, ctx: DecisionContext) -> simpy.Event:
        self.ctx = ctx
        self.event = ev = simpy.Event(self.env)
        self.pending.append(self)
        return ev

    def answer(self, action: int) -> None:
        ev, self.event = self.event, None
        resume_now(ev, action)


def resume_now(event: simpy.Event, value: Any) -> None:
    """Trigger and process ``event`` at once, outside the event queue.

    What ``Environment.step`` does to an event it pops (run its callbacks, mark it
    processed), done for an event that was never scheduled: its waiting process resumes
    immediately, as if the value had been returned instead of an event.
    """
    event._ok = True
    event._value = value
    callbacks, event.callbacks = event.callbacks, None
    for callback in callbacks:
        callback(event)


def run_batched(
    cfg: Any,
    seeds: list[Any],
    policy: Any,
    batch: int = 64,
    on_error: Any = None,
) -> list[list[Any]]:
    """Run the episodes of ``seeds`` with ``policy`` deciding deterministically (argmax), up
    to ``batch`` worlds side by side; returns each episode's records, in order.

    Every live world is paused at a decision of one of its robots. A round answers all those
    decisions with one forward (``NumpyActor.decide_batch``), and each world, right after its
    answer (while its objects are still in the cache), runs on to its next decision; a world
    that finishes instead gives its place to the next episode. A world is paused only while
    its request waits, and nothing else of it runs meanwhile, so the records are exactly
    those of ``World(cfg, seed, [LearnedDecider(policy, ...)] * robots).run()``.

    ``on_error(i, exc)``: called when episode ``i`` raises (it may raise something else);
    the exception is re-raised after it.
    """
    from ..sim.world import World

    fast = policy.fast_actor()
    if fast is None:
        raise ValueError("run_batched needs a policy with a numpy actor (not a GRU encoder)")
    out: list[list[Any]] = [[] for _ in seeds]

    def advance(i: int, world: Any, pending: list[_PendingDecider]) -> _PendingDecider | None:
        """Run ``world`` to its next decision (returned) or to its end (records kept)."""
        step, done = world.env.step, world.done
        try:
            # What World.run's env.run(until=done) processes (until ``done`` has been
            # processed: its callbacks are gone), stopping at requests.
            while not pending and done.callbacks is not None:
                step()
            if len(pending) > 1:  # pragma: no cover - one event wakes one robot
                raise RuntimeError("two robots asked for a decision in one event")
        except Exception as exc:
            _fail(on_error, i, exc)
        if pending:
            return pending.pop()
        out[i] = world.finish_records()
        return None

    next_i = 0
    live: list[tuple] = []  # (episode index, world, its pending queue, the waiting decider)
    while live or next_i < len(seeds):
        while len(live) < batch and next_i < len(seeds):
            i = next_i
            next_i += 1
            try:
                pending: list[_PendingDecider] = []
                deciders = [_PendingDecider(None, pending) for _ in range(cfg.robots)]  # type: ignore[arg-type]
                world = World(cfg, seeds[i], deciders)
                for d in deciders:
                    d.env = world.env
            except Exception as exc:
                _fail(on_error, i, exc)
            d = advance(i, world, pending)
            if d is not None:
                live.append((i, world, pending, d))
        if not live:
            continue
        ctxs = [d.ctx for _, _, _, d in live]
        obs = np.stack([c.obs() for c in ctxs])
        masks = np.array([c.feasible for c in ctxs], dtype=bool)
        actions = fast.decide_batch(obs, masks)
        still = []
        for (i, world, pending, d), a in zip(live, actions, strict=True):
            try:
                d.answer(a)
            except Exception as exc:
                _fail(on_error, i, exc)
            d = advance(i, world, pending)
            if d is not None:
                still.append((i, world, pending, d))
        live = still
    return out


def _fail(on_error: Any, i: int, exc: Exception) -> None:
    if on_error is None:
        raise exc
    on_error(i, exc)
    raise exc
