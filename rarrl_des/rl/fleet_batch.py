"""A fleet rollout's data: transitions per robot, the flat batch, and per-robot GAE.

A robot's transition is collected in ``Transition`` (its decision, then, when its step
completes, the step's reward, cost, ``dt`` and end flags); a rollout's completed
transitions become one ``FleetBatch``, flat in decision order with the robot of each;
``fleet_gae`` runs GAE over each robot's own transitions. ``rl.fleet`` collects them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..sim.actions import N_ACTIONS
from .ppo import compute_gae
from .rollout import RolloutArrays

__all__ = ["FleetBatch", "Transition", "fleet_gae"]


def fleet_gae(robot: np.ndarray, rewards: np.ndarray, values: np.ndarray, terminated: np.ndarray,
              truncated: np.ndarray, final_values: np.ndarray, last_values: np.ndarray,
              gammas: np.ndarray | float, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """GAE over a flat batch of transitions of several robots, each robot on its own.

    ``robot[j]`` is the robot (trajectory) of transition ``j``; a robot's transitions appear in
    the batch in its chronological order, interleaved with other robots' in any way.
    ``last_values[g]`` = V(robot g's next observation at the rollout cut) (ignored when its last
    transition ended an episode). Everything else as in ``compute_gae``. Returns
    ``(advantages, returns)``, flat, in the batch order.
    """
    robot = np.asarray(robot)
    rewards = np.asarray(rewards)
    n = len(rewards)
    gam = np.broadcast_to(np.asarray(gammas, dtype=np.float64), (n,))
    adv = np.zeros(n, dtype=np.float64)
    ret = np.zeros(n, dtype=np.float64)
    for g in np.unique(robot):
        idx = np.flatnonzero(robot == g)
        a, r = compute_gae(
            rewards[idx, None], np.asarray(values)[idx, None],
            np.asarray(last_values, dtype=np.float64)[g : g + 1],
            np.asarray(terminated)[idx, None], np.asarray(truncated)[idx, None],
            np.asarray(final_values)[idx, None], gam[idx, None], lam,
        )  # fmt: skip
        adv[idx] = a[:, 0]
        ret[idx] = r[:, 0]
    return adv, ret


@dataclass(kw_only=True)
class FleetBatch(RolloutArrays):
    """One rollout's completed transitions, flat, in decision order (torch views in ``t``);
    ``last_values`` has one entry per robot (``num_envs * robots``)."""

    robot: np.ndarray  # global robot index: robots of the worlds before + robot (w * R + r)

    def gae(self, rewards: np.ndarray, gammas: np.ndarray | float,
            lam: float) -> tuple[np.ndarray, np.ndarray]:
        return fleet_gae(self.robot, rewards, self.values, self.terminated, self.truncated,
                         self.final_values, self.last_values, gammas, lam)

    @classmethod
    def of(cls, trs: list[Transition], last_values: np.ndarray, obs_dim: int) -> FleetBatch:
        """The batch of these completed transitions (in order), with torch views."""
        n = len(trs)
        f32 = np.float32
        b = cls(
            obs=np.stack([t.obs for t in trs]).astype(f32, copy=False) if n
            else np.zeros((0, obs_dim), f32),
            masks=np.stack([t.mask for t in trs]) if n else np.ones((0, N_ACTIONS), bool),
            actions=np.asarray([t.action for t in trs], dtype=np.int64),
            logp=np.asarray([t.logp for t in trs], dtype=f32),
            values=np.asarray([t.value for t in trs], dtype=f32),
            robot=np.asarray([t.robot for t in trs], dtype=np.int64),
            rewards=np.asarray([t.reward for t in trs], dtype=f32),
            costs=np.asarray([t.cost for t in trs], dtype=f32),
            dts=np.asarray([t.dt for t in trs], dtype=f32),
            terminated=np.asarray([t.terminated for t in trs], dtype=bool),
            truncated=np.asarray([t.truncated for t in trs], dtype=bool),
            final_values=np.asarray([t.final_value for t in trs], dtype=f32),
            last_values=last_values,
            advantages=np.zeros(n, dtype=f32),
            returns=np.zeros(n, dtype=f32),
        )
        b.t = {k: torch.from_numpy(getattr(b, k)) for k in
               ("obs", "masks", "actions", "logp", "values", "advantages", "returns")}
        return b


class Transition:
    """One robot's transition while it is being collected (completed when ``done``)."""

    __slots__ = ("obs", "mask", "action", "logp", "value", "robot", "reward", "cost", "dt",
                 "terminated", "truncated", "final_obs", "final_value", "done")

    def __init__(self, obs, mask, robot):
        self.obs = obs
        self.mask = mask
        self.robot = robot
        self.action = 0
        self.logp = 0.0
        self.value = 0.0
        self.reward = 0.0
        self.cost = 0.0
        self.dt = 1.0
        self.terminated = False
        self.truncated = False
        self.final_obs = None
        self.final_value = 0.0
        self.done = False  # completed (reward known)
