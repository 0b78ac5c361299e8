"""Tasks: every kind ends, grids are solvable and reproducible, instances are shared by every
policy (common random numbers), and each failure mode obeys P_think = (1 - alpha) P_exec."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
from conftest import RandomDecider, ScriptedDecider

from rarrl_des.scenario import scenario_from_dict, world_config
from rarrl_des.sim.actions import FULL_REASONING
from rarrl_des.sim.reasoning import Guidance
from rarrl_des.sim.rng import BlockStream, EpisodeStreams, episode_seed_sequence
from rarrl_des.sim.tasks import TASKS
from rarrl_des.sim.tasks.delivery import DELIVERING, INSPECTING, PICKING, SEARCH
from rarrl_des.sim.world import World

KINDS = sorted(TASKS)


def cfg_for(kind: str, horizon: int = 50, **task):
    d = {"task": {"kind": kind, "horizon": horizon, **task}, "policies": [{"kind": "never"}],
         "budget": {"tokens": 10**8}}
    return world_config(scenario_from_dict(d))


def run(cfg, decider, seed):
    world = World(cfg, episode_seed_sequence("test", 0, seed), [decider])
    [rec] = world.run()
    return world, rec


# --- every kind ends --------------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
def test_every_episode_ends_within_the_horizon(kind):
    cfg = cfg_for(kind, horizon=30)
    for seed in range(40):
        world, rec = run(cfg, RandomDecider(seed), seed)
        assert 1 <= rec.steps <= 30
        assert rec.terminated != rec.truncated
        assert rec.terminated == world.agents[0].task.done
        assert rec.truncated == (rec.steps == 30 and not world.agents[0].task.done)
        assert not rec.success or rec.terminated
        assert 0.0 <= rec.progress <= 1.0
        assert rec.progress == 1.0 or not rec.success


@pytest.mark.parametrize("kind", ["delivery", "navigation", "inspection", "decomposition"])
def test_state_machines_reach_their_end_without_a_horizon(kind):
    """No livelock: with a horizon far away, every episode of a random decider ends."""
    cfg = cfg_for(kind, horizon=2000)
    for seed in range(40):
        _, rec = run(cfg, RandomDecider(seed), seed)
        assert rec.terminated and rec.steps < 2000


def test_greedy_executor_gets_stuck_and_plans_free_it():
    """Structured navigation: unguided, the greedy executor loops in dead ends; plans help."""
    cfg = cfg_for("structured_navigation", horizon=400)
    ended = {"never": 0, "always": 0}
    n = 60
    for seed in range(n):
        ended["never"] += run(cfg, ScriptedDecider(), seed)[1].terminated
        ended["always"] += run(cfg, ScriptedDecider(default=FULL_REASONING), seed)[1].terminated
    assert ended["never"] < 0.85 * n  # measured 64/100 with horizon 1000
    assert ended["always"] >= 0.95 * n  # measured 99/100


# --- structured navigation grids --------------------------------------------------------


def bfs_distances(blocked, source):
    """Shortest 4-neighbour path length from ``source`` to every free cell (-1: unreachable)."""
    n = len(blocked)
    dist = [[-1] * n for _ in range(n)]
    dist[source[0]][source[1]] = 0
    q = deque([source])
    while q:
        x, y = q.popleft()
        for dx, dy in ((0, 1), (1, 0), (0, -1), (-1, 0)):
            nx, ny = x + dx, y + dy
            if 0 <= nx < n and 0 <= ny < n and not blocked[nx][ny] and dist[nx][ny] < 0:
                dist[nx][ny] = dist[x][y] + 1
                q.append((nx, ny))
    return dist


@pytest.mark.parametrize("size,density,difficulty", [(9, 0.28, 1.0), (9, 0.28, 1.75),
                                                     (5, 0.6, 1.75), (15, 0.4, 1.2)])
def test_grids_are_solvable_and_bfs_distances_are_right(size, density, difficulty):
    cls = TASKS["structured_navigation"]
    for seed in range(30):
        t = cls(EpisodeStreams.from_seed(seed).layout, difficulty, size=size,
                obstacle_density=density)
        goal = (size - 1, size - 1)
        assert t.start == (0, 0) and t.goal == goal
        assert not t.blocked[0][0] and not t.blocked[goal[0]][goal[1]]
        dist = bfs_distances(t.blocked, goal)
        assert dist[0][0] == t.d0 >= 2 * (size - 1)  # solvable; at least the Manhattan length
        for x in range(size):
            for y in range(size):
                assert t.dist[x][y] == (dist[x][y] if not t.blocked[x][y] else -1)


def test_grids_are_deterministic_from_the_layout_stream():
    cls = TASKS["structured_navigation"]
    grids = [cls(EpisodeStreams.from_seed(s).layout, 1.0).blocked for s in range(20)]
    again = [cls(EpisodeStreams.from_seed(s).layout, 1.0).blocked for s in range(20)]
    assert grids == again
    assert len({str(g) for g in grids}) == 20  # different seeds, different grids
    # Only the layout stream matters: other streams' use does not move the grid.
    s = EpisodeStreams.from_seed(3)
    for _ in range(100):
        s.outcomes.random(), s.durations.normal()
    assert cls(s.layout, 1.0).blocked == grids[3]


# --- common random numbers --------------------------------------------------------------


def fingerprint(task) -> tuple:
    kind = task.kind
    if kind == "delivery":
        return (task.true_region, task.p_nav, task.p_fp, task.p_fn, task.p_manip)
    if kind == "navigation":
        return (tuple(task.complex), task.p_wrong, task.p_nav)
    if kind == "inspection":
        return (tuple(task.defective), task.p_fp, task.p_fn)
    if kind == "decomposition":
        return (tuple(task.ambiguous), task.p_wrong, task.p_exec)
    return (str(task.blocked), task.p_slip)


@pytest.mark.parametrize("kind", KINDS)
def test_same_seed_same_instance_and_difficulty_for_every_policy(kind):
    cfg = cfg_for(kind)
    seen = []
    for seed in range(25):
        worlds = [run(cfg, dec, seed)[0] for dec in
                  (ScriptedDecider(), ScriptedDecider(default=FULL_REASONING), RandomDecider(seed))]
        prints = {fingerprint(w.agents[0].task) for w in worlds}
        diffs = {w.agents[0].difficulty for w in worlds}
        budgets = {w.agents[0].rec.budget_total for w in worlds}
        assert len(prints) == len(diffs) == len(budgets) == 1
        seen.append((prints.pop(), diffs.pop()))
    assert len(set(seen)) == 25  # and episodes differ from one another


def test_delivery_true_region_is_uniform_and_policy_independent():
    cfg = cfg_for("delivery", regions=4)
    counts = np.zeros(4)
    for seed in range(400):
        regions = {run(cfg, dec, seed)[0].agents[0].task.true_region
                   for dec in (ScriptedDecider(), ScriptedDecider(default=FULL_REASONING))}
        assert len(regions) == 1
        counts[regions.pop()] += 1
    # chi-square with 3 dof: 16.27 is its 0.999 quantile
    chi2 = ((counts - 100) ** 2 / 100).sum()
    assert chi2 < 16.27, counts


# --- P_fail_think = (1 - alpha) P_fail_exec, per failure mode ---------------------------

N = 20_000


def rate(trials: int, event) -> float:
    return sum(event() for _ in range(trials)) / trials


def check_rate(p_hat: float, p: float, n: int = N) -> None:
    se = np.sqrt(p * (1 - p) / n)
    assert abs(p_hat - p) < 4 * se + 1e-12, (p_hat, p, se)


def guidance(plan: float = 0.0, verify: float = 0.0) -> Guidance:
    g = Guidance()
    if plan:
        g.set_plan(plan, 10**9)
    g.verify_strength = verify
    return g


@pytest.mark.parametrize("strength", [0.0, 0.54, 0.9])
def test_delivery_failure_modes_scale_by_one_minus_alpha(strength):
    u, diff = 0.8, 1.2
    alpha = strength * u
    rng = BlockStream(np.random.default_rng(1))
    t = TASKS["delivery"](BlockStream(np.random.default_rng(0)), diff, regions=3, p_nav=0.2,
                          p_fp=0.3, p_fn=0.25, p_manip=0.4, p_break=0.0)
    true = t.true_region
    other = (true + 1) % 3

    def in_stage(stage, at, g):
        t.stage, t.at, t.candidates, t.done, t.holding_real = stage, at, [0, 1, 2], False, True
        return t.step(g, u, rng)

    # planner: navigation failure and a wrong region during search (3 candidates)
    gp = guidance(plan=strength)
    check_rate(rate(N, lambda: in_stage(SEARCH, -1, gp)[2]), (1 - alpha) * 0.2 * diff)
    check_rate(rate(N, lambda: in_stage(SEARCH, -1, gp)[1] != true), (1 - alpha) * 2 / 3)
    check_rate(rate(N, lambda: in_stage(DELIVERING, true, gp)[2]), (1 - alpha) * 0.2 * diff)
    # verifier: false negative at the true region, false positive elsewhere, failed grasp
    gv = guidance(verify=strength)

    def fn():
        in_stage(INSPECTING, true, gv)
        return t.stage == SEARCH

    def fp():
        in_stage(INSPECTING, other, gv)
        return t.stage == PICKING

    check_rate(rate(N, fn), (1 - alpha) * 0.25 * diff)
    check_rate(rate(N, fp), (1 - alpha) * 0.3 * diff)
    check_rate(rate(N, lambda: in_stage(PICKING, true, gv)[2]), (1 - alpha) * 0.4 * diff)
    # a role does not help with the other role's failure modes
    check_rate(rate(N, lambda: in_stage(PICKING, true, gp)[2]), 0.4 * diff)


@pytest.mark.parametrize("strength", [0.0, 0.9])
def test_abstract_failure_modes_scale_by_one_minus_alpha(strength):
    u = 0.9
    alpha = strength * u
    rng = BlockStream(np.random.default_rng(2))
    dec = TASKS["decomposition"](BlockStream(np.random.default_rng(0)), 1.0,
                                 p_wrong_ambiguous=0.5, p_exec=0.2, p_irreversible=0.0)

    def dec_step(g):
        dec.index, dec.stage, dec.done = 0, 1, False  # an ambiguous sub-goal
        return dec.step(g, u, rng)

    # planner: wrong sub-action; verifier: execution failure of the right one
    check_rate(rate(N, lambda: dec_step(guidance(plan=strength))[1] != 0), (1 - alpha) * 0.5)
    p_exec_fail = (1 - 0.5) * (1 - alpha) * 0.2  # right choice, then the execution fails
    check_rate(rate(N, lambda: (lambda r: r[2] and r[1] == 0)(dec_step(guidance(verify=strength)))),
               p_exec_fail)
    # structured navigation: slips (verifier)
    nav = TASKS["structured_navigation"](BlockStream(np.random.default_rng(0)), 1.0, p_slip=0.3)
    start = nav.pos

    def nav_step():
        nav.pos, nav.done = start, False
        return nav.step(guidance(verify=strength), u, rng)[2]

    check_rate(rate(N, nav_step), (1 - alpha) * 0.3)
