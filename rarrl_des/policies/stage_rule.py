"""The stage rule: one action per task stage, and the greedy coordinate search that tunes it.

A stage rule reads only the task's stage: ``table[stage]`` is ACT or one THINK(roles, level).
It is the simple rule a learned orchestrator has to beat to be worth training (issue 12).
Its table is either written in the scenario or tuned on validation seeds by
``coordinate_search``: a deterministic greedy search over one stage at a time
(docs/model.md, section 13).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from ..sim.actions import ACT, ACTION_NAMES
from ..sim.agent import DecisionContext

Table = tuple[int, ...]

__all__ = ["SearchResult", "StageRuleDecider", "Table", "coordinate_search", "search_budget",
           "table_from_params", "table_params"]


@dataclass
class StageRuleDecider:
    """Take ``actions[stage name]`` at every step (ACT in a stage the table does not name)."""

    actions: dict[str, int]
    name: str = "stage_rule"

    def reset(self, episode=None) -> None:
        pass

    def decide(self, ctx: DecisionContext) -> int:
        return self.actions.get(ctx.stage_name, ACT)

    @classmethod
    def from_params(cls, params: Mapping[str, str], name: str = "stage_rule") -> StageRuleDecider:
        """The decider of ``{stage: action name}`` (``table_params``)."""
        return cls({s: ACTION_NAMES.index(a) for s, a in params.items()}, name)


def table_params(stages: Sequence[str], table: Table) -> dict[str, str]:
    """``{stage: action name}``: a table as the parameters of a job and of the report."""
    return {s: ACTION_NAMES[a] for s, a in zip(stages, table, strict=True)}


def table_from_params(stages: Sequence[str], params: Mapping[str, str]) -> Table:
    """The table of ``{stage: action name}`` (a stage not named acts)."""
    unknown = set(params) - set(stages)
    if unknown:
        raise ValueError(f"stage_rule: unknown stages {sorted(unknown)}; the task's stages are "
                         f"{list(stages)}")
    return tuple(ACTION_NAMES.index(params[s]) if s in params else ACT for s in stages)


@dataclass(frozen=True)
class SearchResult:
    """What ``coordinate_search`` found: the table, its score, and what the search cost."""

    table: Table
    score: float
    evaluations: int  # distinct tables scored, the start included
    sweeps: int  # sweeps over the stages run (the last one changed nothing, unless capped)


def search_budget(n_stages: int, n_candidates: int, max_sweeps: int) -> int:
    """Most tables ``coordinate_search`` scores: the start, then per sweep every other
    candidate at every stage."""
    return 1 + max_sweeps * n_stages * (n_candidates - 1)


def coordinate_search(
    n_stages: int,
    candidates: Sequence[int],
    score: Callable[[list[Table]], list[float]],
    *,
    max_sweeps: int = 3,
    start: Table | None = None,
    on_sweep: Callable[[int], None] | None = None,
) -> SearchResult:
    """Greedy coordinate search for the table of highest ``score``.

    From ``start`` (default: ACT everywhere), each sweep visits the stages in order; at each
    stage every candidate action is scored with the other stages held fixed (one call of
    ``score`` with the tables not scored before, so a caller can run them side by side), and
    the stage takes the best one if it scores strictly higher than the current table; among
    equal best scores the first in ``candidates`` wins. The search stops after a sweep that
    changed nothing, or after ``max_sweeps`` sweeps. Scores are memoised: at most
    ``search_budget(n_stages, len(candidates), max_sweeps)`` tables are scored. Deterministic
    for a deterministic ``score`` (common random numbers make it so).
    """
    table: Table = tuple(start) if start is not None else (ACT,) * n_stages
    if len(table) != n_stages:
        raise ValueError(f"start table has {len(table)} stages, expected {n_stages}")
    memo: dict[Table, float] = {}

    def scored(tables: list[Table]) -> list[float]:
        new = [t for t in dict.fromkeys(tables) if t not in memo]
        if new:
            memo.update(zip(new, score(new), strict=True))
        return [memo[t] for t in tables]

    best = scored([table])[0]
    sweeps = 0
    for sweep in range(max_sweeps):
        sweeps = sweep + 1
        if on_sweep is not None:
            on_sweep(sweep)
        changed = False
        for s in range(n_stages):
            options = [table[:s] + (a,) + table[s + 1:] for a in candidates]
            values = scored(options)
            i = max(range(len(options)), key=lambda j: (values[j], -j))
            if values[i] > best:
                table, best, changed = options[i], values[i], True
        if not changed:
            break
    return SearchResult(table, best, len(memo), sweeps)
