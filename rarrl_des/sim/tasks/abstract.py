"""The paper's abstract tasks: task decomposition and structured navigation (procedural).

Both count reasoning cost in abstract units (see ``sim.tokens.UnitCostModel``); both are
generated from the episode's layout stream, so every policy faces the same instance.
"""

from __future__ import annotations

from collections import deque

from ..reasoning import Guidance
from ..rng import BlockStream
from ..robot import MOVE, SUBACTION
from .base import Task, layout_flags, scaled


class DecompositionTask(Task):
    """A goal of K sub-goals; at each the executor must pick the right sub-action among M.

    Sub-goals are routine or ambiguous (observable); the unguided executor's error rate is far
    higher on ambiguous ones. A wrong choice is a failed sub-action; a fraction
    ``p_irreversible`` of wrong choices cannot be undone (the task fails), the rest are retried.
    A right choice may still fail to execute (retry). The planner lowers wrong choices, the
    verifier execution failures.
    """

    kind = "decomposition"
    STAGES = ("routine", "ambiguous")
    FEATURES = ("stage_routine", "stage_ambiguous", "progress")

    def __init__(self, layout: BlockStream, difficulty: float, *,
                 subgoals: tuple[int, int] = (5, 8), choices: int = 4, p_ambiguous: float = 0.4,
                 p_wrong_routine: float = 0.1, p_wrong_ambiguous: float = 0.55,
                 p_exec: float = 0.12, p_irreversible: float = 0.3,
                 u_routine: float = 0.2, u_ambiguous: float = 0.9) -> None:
        super().__init__()
        self.ambiguous = layout_flags(layout, subgoals, p_ambiguous)
        self.choices = choices
        self.index = 0
        self.p_wrong = (scaled(p_wrong_routine, difficulty), scaled(p_wrong_ambiguous, difficulty))
        self.p_exec = scaled(p_exec, difficulty)
        self.p_irreversible = p_irreversible
        self.u_stage = (u_routine, u_ambiguous)
        self.stage = int(self.ambiguous[0])

    def step(self, guidance: Guidance, u: float, rng: BlockStream) -> tuple[int, int, bool]:
        a_plan = guidance.planner_alpha(u)
        if rng.random() < (1.0 - a_plan) * self.p_wrong[self.stage]:
            if rng.random() < self.p_irreversible:
                self.done = True  # a wrong step that cannot be undone
            return SUBACTION, 1 + rng.integers(self.choices - 1), True
        if rng.random() < (1.0 - guidance.verifier_alpha(u)) * self.p_exec:
            return SUBACTION, 0, True
        self.index += 1
        self.progress = self.index / len(self.ambiguous)
        if self.index == len(self.ambiguous):
            self.done = True
            self.success = True
        else:
            self.stage = int(self.ambiguous[self.index])
        return SUBACTION, 0, False


_MOVES = ((0, 1), (1, 0), (0, -1), (-1, 0))


class StructuredNavigationTask(Task):
    """Reach a goal on a procedurally generated grid with obstacles.

    The unguided executor is greedy (the free neighbour closest to the goal in Manhattan
    distance, ties broken at random) and so gets stuck in dead ends. A plan replaces a
    move that is not on a shortest path by one that is, with probability alpha. Moves may slip
    (a failed move, no progress); the verifier catches slips.
    """

    kind = "structured_navigation"
    STAGES = ("open", "constrained")
    FEATURES = ("stage_open", "stage_constrained", "blocked_neighbours", "distance_left", "revisit")

    def __init__(self, layout: BlockStream, difficulty: float, *,
                 size: int = 9, obstacle_density: float = 0.28, p_slip: float = 0.08,
                 u_open: float = 0.2, u_constrained: float = 0.9) -> None:
        super().__init__()
        self.size = size
        self.p_slip = scaled(p_slip, difficulty)
        self.u_stage = (u_open, u_constrained)
        # Obstacle density also grows with difficulty (more clutter); regenerate until solvable.
        density = min(0.4, obstacle_density * (0.75 + 0.25 * difficulty))
        while True:
            blocked = [[layout.random() < density for _ in range(size)] for _ in range(size)]
            self.start = (0, 0)
            self.goal = (size - 1, size - 1)
            blocked[0][0] = blocked[size - 1][size - 1] = False
            self.blocked = blocked
            self.dist = self._bfs_from_goal()
            if self.dist[0][0] >= 0:
                break
        self.pos = self.start
        self.d0 = self.dist[0][0]
        self.visits: dict[tuple[int, int], int] = {self.start: 1}
        self._update_stage()

    def _free(self, x: int, y: int) -> bool:
        return 0 <= x < self.size and 0 <= y < self.size and not self.blocked[x][y]

    def _bfs_from_goal(self) -> list[list[int]]:
        dist = [[-1] * self.size for _ in range(self.size)]
        gx, gy = self.goal
        dist[gx][gy] = 0
        q = deque([self.goal])
        while q:
            x, y = q.popleft()
            for dx, dy in _MOVES:
                nx, ny = x + dx, y + dy
                if self._free(nx, ny) and dist[nx][ny] < 0:
                    dist[nx][ny] = dist[x][y] + 1
                    q.append((nx, ny))
        return dist

    def _neighbours(self) -> list[tuple[int, int]]:
        x, y = self.pos
        return [(x + dx, y + dy) for dx, dy in _MOVES if self._free(x + dx, y + dy)]

    def _update_stage(self) -> None:
        free = len(self._neighbours())
        self._blocked_frac = (4 - free) / 4
        # Constrained: a corridor or dead end, or a cell visited before (the robot is looping).
        self.stage = 1 if free <= 2 or self.visits.get(self.pos, 0) > 1 else 0

    def features(self) -> list[float]:
        f = self.stage_one_hot()
        x, y = self.pos
        f.append(self._blocked_frac)
        f.append(min(1.0, self.dist[x][y] / max(1, self.d0)))
        f.append(1.0 if self.visits.get(self.pos, 0) > 1 else 0.0)
        return f

    def step(self, guidance: Guidance, u: float, rng: BlockStream) -> tuple[int, int, bool]:
        nbrs = self._neighbours()
        gx, gy = self.goal
        best = min(abs(gx - x) + abs(gy - y) for x, y in nbrs)
        greedy = [p for p in nbrs if abs(gx - p[0]) + abs(gy - p[1]) == best]
        move = greedy[rng.integers(len(greedy))]
        here = self.dist[self.pos[0]][self.pos[1]]
        if self.dist[move[0]][move[1]] != here - 1:
            optimal = [p for p in nbrs if self.dist[p[0]][p[1]] == here - 1]
            if rng.random() < guidance.planner_alpha(u):
                move = optimal[rng.integers(len(optimal))]
        direction = (move[0] - self.pos[0], move[1] - self.pos[1])
        arg = _MOVES.index(direction)
        if rng.random() < (1.0 - guidance.verifier_alpha(u)) * self.p_slip:
            return MOVE, arg, True
        self.pos = move
        self.visits[move] = self.visits.get(move, 0) + 1
        left = self.dist[move[0]][move[1]]
        self.progress = max(0.0, 1.0 - left / max(1, self.d0))  # in [0, 1] even when off course
        if left == 0:
            self.done = True
            self.success = True
        self._update_stage()
        return MOVE, arg, False
