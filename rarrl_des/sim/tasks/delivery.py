"""The paper's multi-step delivery task and its single-stage versions.

``delivery``: start -> navigate to one of R candidate regions -> inspect (the object may not
be there) -> pick -> deliver to the target zone. The executor, unguided, picks uniformly among
the regions it has not ruled out. A false positive is discovered only when delivery fails
unless the verifier caught it at inspection: with ``wrong_delivery="fail"`` (the default) the
wrong object has been delivered and the task has failed; with ``"retry"`` it is a wasted trip
and the search resumes. A failed grasp is retried, except that a fraction ``p_break`` of them
drop or damage the object for good (task failed). A false negative rules out the true region;
once every region is ruled out the robot searches them all again.
"""

from __future__ import annotations

import math

from ..reasoning import Guidance
from ..rng import BlockStream
from ..robot import DELIVER, INSPECT, NAVIGATE, PICK, WAIT
from .base import Task, layout_flags, scaled

SEARCH, INSPECTING, PICKING, DELIVERING = range(4)


class DeliveryTask(Task):
    kind = "delivery"
    STAGES = ("search", "inspect", "pick", "deliver")
    FEATURES = ("stage_search", "stage_inspect", "stage_pick", "stage_deliver", "candidates_left")

    def __init__(self, layout: BlockStream, difficulty: float, *, regions: int = 3,
                 p_nav: float = 0.15, p_fp: float = 0.2, p_fn: float = 0.25,
                 p_manip: float = 0.25, p_break: float = 0.35, wrong_delivery: str = "fail",
                 u_search_floor: float = 0.3, u_inspect: float = 1.0, u_pick: float = 0.8,
                 u_deliver: float = 0.3) -> None:
        super().__init__()
        self.regions = regions
        self.true_region = layout.integers(regions)
        self.candidates = list(range(regions))
        self.at = -1
        self.holding_real = False
        self.p_nav = scaled(p_nav, difficulty)
        self.p_fp = scaled(p_fp, difficulty)
        self.p_fn = scaled(p_fn, difficulty)
        self.p_manip = scaled(p_manip, difficulty)
        self.p_break = p_break
        if wrong_delivery not in ("fail", "retry"):
            raise ValueError(f"wrong_delivery must be 'fail' or 'retry', got {wrong_delivery!r}")
        self.wrong_delivery_fails = wrong_delivery == "fail"
        self.u_search_floor = u_search_floor
        self.u_stage = (0.0, u_inspect, u_pick, u_deliver)
        self._log_r = math.log(regions) if regions > 1 else 1.0

    def stage_uncertainty(self) -> float:
        if self.stage == SEARCH:
            n = len(self.candidates)
            entropy = math.log(n) / self._log_r if n > 1 else 0.0
            return max(self.u_search_floor, entropy)
        return self.u_stage[self.stage]

    def features(self) -> list[float]:
        f = self.stage_one_hot()
        f.append(len(self.candidates) / self.regions)
        return f

    def _rule_out(self, region: int) -> None:
        if region in self.candidates:
            self.candidates.remove(region)
        if not self.candidates:
            self.candidates = list(range(self.regions))

    def step(self, guidance: Guidance, u: float, rng: BlockStream) -> tuple[int, int, bool]:
        st = self.stage
        if st == SEARCH:
            return self._search(guidance, u, rng)
        if st == INSPECTING:
            return self._inspect(guidance, u, rng)
        if st == PICKING:
            return self._pick(guidance, u, rng)
        return self._deliver(guidance, u, rng)

    def _search(self, guidance: Guidance, u: float, rng: BlockStream) -> tuple[int, int, bool]:
        """Navigate to a candidate region (the planner steers towards the true one)."""
        a_plan = guidance.planner_alpha(u)
        cand = self.candidates
        n = len(cand)
        if self.true_region in cand and n > 1:
            p_wrong = (1.0 - a_plan) * (1.0 - 1.0 / n)
            if rng.random() < p_wrong:
                wrong = [r for r in cand if r != self.true_region]
                target = wrong[rng.integers(len(wrong))]
            else:
                target = self.true_region
        else:
            target = cand[rng.integers(n)]
        if rng.random() < (1.0 - a_plan) * self.p_nav:
            return NAVIGATE, target, True
        self.at = target
        self.stage = INSPECTING
        return NAVIGATE, target, False

    def _inspect(self, guidance: Guidance, u: float, rng: BlockStream) -> tuple[int, int, bool]:
        """Look for the object here: false negatives and false positives (the verifier's)."""
        a_ver = guidance.verifier_alpha(u)
        if self.at == self.true_region:
            if rng.random() < (1.0 - a_ver) * self.p_fn:
                self._rule_out(self.at)  # missed it: invisible to the robot
                self.stage = SEARCH
            else:
                self.holding_real = True
                self.stage = PICKING
        elif rng.random() < (1.0 - a_ver) * self.p_fp:
            self.holding_real = False  # a false positive: the wrong object
            self.stage = PICKING
        else:
            self._rule_out(self.at)
            self.stage = SEARCH
        self.progress = 0.25 if self.stage == SEARCH else 0.5
        return INSPECT, self.at, False

    def _pick(self, guidance: Guidance, u: float, rng: BlockStream) -> tuple[int, int, bool]:
        """Grasp the object: a failed grasp is retried, unless it broke the object."""
        a_ver = guidance.verifier_alpha(u)
        if rng.random() < (1.0 - a_ver) * self.p_manip:
            if rng.random() < self.p_break:
                self.done = True  # dropped or damaged for good
            return PICK, self.at, True
        self.stage = DELIVERING
        self.progress = 0.75
        return PICK, self.at, False

    def _deliver(self, guidance: Guidance, u: float, rng: BlockStream) -> tuple[int, int, bool]:
        """Carry it to the target zone; a wrong object comes to light here."""
        a_plan = guidance.planner_alpha(u)
        if rng.random() < (1.0 - a_plan) * self.p_nav:
            return DELIVER, 0, True
        if self.holding_real:
            self.done = True
            self.success = True
            self.progress = 1.0
            return DELIVER, 0, False
        if self.wrong_delivery_fails:
            self.done = True
            return DELIVER, 0, True
        self._rule_out(self.at)
        self.stage = SEARCH
        self.progress = 0.25
        return DELIVER, 0, True


class NavigationTask(Task):
    """Reach a goal along a route of junctions; complex junctions invite wrong branches.

    A navigation failure is a failed Navigate (no progress). A wrong branch is a failed
    Navigate too, and leads into a detour of ``detour_steps`` Navigate actions back to the
    junction. A transient blockage makes the next action a Wait.
    """

    kind = "navigation"
    STAGES = ("simple_junction", "complex_junction", "blocked", "detour")
    FEATURES = ("stage_simple", "stage_complex", "stage_blocked", "stage_detour", "progress")

    def __init__(self, layout: BlockStream, difficulty: float, *,
                 legs: tuple[int, int] = (6, 10), p_complex: float = 0.5, p_wrong: float = 0.5,
                 p_nav: float = 0.15, p_block: float = 0.05, detour_steps: int = 3,
                 u_simple: float = 0.2, u_complex: float = 0.9) -> None:
        super().__init__()
        self.complex = layout_flags(layout, legs, p_complex)
        self.leg = 0
        self.p_wrong = scaled(p_wrong, difficulty)
        self.p_nav = scaled(p_nav, difficulty)
        self.p_block = p_block
        self.detour_steps = detour_steps
        self.detour_left = 0
        self.u_stage = (u_simple, u_complex, 0.3, 0.3)  # blocked and on a detour: 0.3
        self._set_stage()

    def _set_stage(self) -> None:
        self.stage = 1 if self.complex[self.leg] else 0

    def step(self, guidance: Guidance, u: float, rng: BlockStream) -> tuple[int, int, bool]:
        if self.stage == 2:
            self._set_stage()
            return WAIT, self.leg, False
        a_plan = guidance.planner_alpha(u)
        if self.stage == 3:
            if rng.random() < (1.0 - a_plan) * self.p_nav:
                return NAVIGATE, self.leg, True
            self.detour_left -= 1
            if self.detour_left == 0:
                self._set_stage()
            return NAVIGATE, self.leg, False
        a_ver = guidance.verifier_alpha(u)
        if self.stage == 1 and rng.random() < (1.0 - a_plan) * (1.0 - a_ver) * self.p_wrong:
            if self.detour_steps > 0:
                self.detour_left = self.detour_steps
                self.stage = 3
            return NAVIGATE, self.leg, True
        if rng.random() < (1.0 - a_plan) * self.p_nav:
            return NAVIGATE, self.leg, True
        self.leg += 1
        self.progress = self.leg / len(self.complex)
        if self.leg == len(self.complex):
            self.done = True
            self.success = True
            return NAVIGATE, self.leg, False
        self._set_stage()
        if rng.random() < self.p_block:
            self.stage = 2
        return NAVIGATE, self.leg, False


class InspectionTask(Task):
    """Visit N items and give each a verdict (defective or not).

    Wrong verdicts (false positives, false negatives) are invisible to the robot; the task
    succeeds only if every verdict is right. Navigation failures are visible.
    """

    kind = "inspection"
    STAGES = ("navigate", "inspect")
    FEATURES = ("stage_navigate", "stage_inspect", "progress")

    def __init__(self, layout: BlockStream, difficulty: float, *,
                 items: tuple[int, int] = (3, 5), p_defective: float = 0.3,
                 p_fp: float = 0.12, p_fn: float = 0.2, p_nav: float = 0.15,
                 u_navigate: float = 0.3, u_inspect: float = 0.9) -> None:
        super().__init__()
        self.defective = layout_flags(layout, items, p_defective)
        self.item = 0
        self.all_correct = True
        self.p_fp = scaled(p_fp, difficulty)
        self.p_fn = scaled(p_fn, difficulty)
        self.p_nav = scaled(p_nav, difficulty)
        self.u_stage = (u_navigate, u_inspect)

    def step(self, guidance: Guidance, u: float, rng: BlockStream) -> tuple[int, int, bool]:
        if self.stage == 0:
            a_plan = guidance.planner_alpha(u)
            if rng.random() < (1.0 - a_plan) * self.p_nav:
                return NAVIGATE, self.item, True
            self.stage = 1
            return NAVIGATE, self.item, False
        a_ver = guidance.verifier_alpha(u)
        p_err = self.p_fn if self.defective[self.item] else self.p_fp
        if rng.random() < (1.0 - a_ver) * p_err:
            self.all_correct = False
        item = self.item
        self.item += 1
        self.progress = self.item / len(self.defective)
        if self.item == len(self.defective):
            self.done = True
            self.success = self.all_correct
        self.stage = 0
        return INSPECT, item, False
