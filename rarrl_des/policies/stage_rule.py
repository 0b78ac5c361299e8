"""The stage rule: one action per task stage, and the greedy coordinate search that tunes it.

A stage rule reads only the task's stage: ``table[stage]`` is ACT or one THINK(roles, level).
It is the simple rule a learned orchestrator has to beat to be worth training (issue 12).
Its table is either written in the scenario or tuned on validation seeds by
``coordinate_search``: a deterministic greedy search over one stage at a time
(docs/model.md, section 13).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from ..sim.actions import ACT, ACTION_NAMES
from ..sim.agent import DecisionContext

Table = tuple[int, ...]

__all__ = ["EXHAUSTIVE_BATCH", "MAX_EXHAUSTIVE_TABLES", "SearchResult", "StageRuleDecider",
           "Table", "coordinate_search", "exhaustive_search", "exhaustive_size", "search_budget",
           "table_from_params", "table_params"]

#: Most tables an exhaustive search scores (``search: exhaustive``): 7^4 = 2,401 for delivery's
#: four stages fit, 7^5 = 16,807 too; more is refused before anything runs.
MAX_EXHAUSTIVE_TABLES = 20_000
#: Tables an exhaustive search hands ``score`` at a time (side by side in the pool).
EXHAUSTIVE_BATCH = 343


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
    evaluations: int  # distinct tables scored, the starts included
    sweeps: int  # sweeps run, over all starts (a climb's last sweep changed nothing, unless capped)


def search_budget(n_stages: int, n_candidates: int, max_sweeps: int) -> int:
    """Most tables ``coordinate_search`` scores from its default starts: the uniform tables,
    then, from each of the two starts, per sweep every other candidate at every stage."""
    return n_candidates + 2 * max_sweeps * n_stages * (n_candidates - 1)


class _Scores:
    """``score`` memoised: each table is scored once, new tables in one call."""

    def __init__(self, score: Callable[[list[Table]], list[float]]) -> None:
        self.score, self.memo = score, {}

    def __call__(self, tables: list[Table]) -> list[float]:
        new = [t for t in dict.fromkeys(tables) if t not in self.memo]
        if new:
            self.memo.update(zip(new, self.score(new), strict=True))
        return [self.memo[t] for t in tables]

    def first_best(self, tables: list[Table]) -> tuple[Table, float]:
        """The best of ``tables`` and its score (the first among equals)."""
        values = self(tables)
        i = max(range(len(tables)), key=lambda j: (values[j], -j))
        return tables[i], values[i]


def _climb(scores: _Scores, table: Table, candidates: Sequence[int], max_sweeps: int
           ) -> tuple[Table, float, int]:
    """Coordinate ascent from ``table``: ``(table, score, sweeps)``."""
    best = scores([table])[0]
    for sweep in range(max_sweeps):
        changed = False
        for s in range(len(table)):
            option, value = scores.first_best([table[:s] + (a,) + table[s + 1:]
                                               for a in candidates])
            if value > best:
                table, best, changed = option, value, True
        if not changed:
            return table, best, sweep + 1
    return table, best, max_sweeps


def coordinate_search(
    n_stages: int,
    candidates: Sequence[int],
    score: Callable[[list[Table]], list[float]],
    *,
    max_sweeps: int = 3,
    start: Table | None = None,
) -> SearchResult:
    """Greedy coordinate search for the table of highest ``score``.

    A climb from a table: each sweep visits the stages in order; at each stage every
    candidate action is scored with the other stages held fixed (one call of ``score`` with
    the tables not scored before, so a caller can run them side by side), and the stage takes
    the best one if it scores strictly higher than the current table (among equal best
    scores the first in ``candidates``). A climb stops after a sweep that changed nothing, or
    after ``max_sweeps`` sweeps.

    From ``start`` if given; else two climbs, one from the first candidate's uniform table
    (ACT everywhere) and one from the best uniform table (the same candidate at every stage,
    the first among equals), and the better result wins (the first climb's among equals).
    Two basins, "think nowhere" and "think wherever it pays most", because one climb stops
    where no single-stage change helps. Scores are memoised: at most
    ``search_budget(n_stages, len(candidates), max_sweeps)`` tables are scored.
    Deterministic for a deterministic ``score`` (common random numbers make it so).
    """
    scores = _Scores(score)
    if start is not None:
        if len(start) != n_stages:
            raise ValueError(f"start table has {len(start)} stages, expected {n_stages}")
        starts = [tuple(start)]
    else:
        uniform = [(a,) * n_stages for a in candidates]
        starts = list(dict.fromkeys([uniform[0], scores.first_best(uniform)[0]]))
    results, sweeps = [], 0
    for t in starts:
        table, value, n = _climb(scores, t, candidates, max_sweeps)
        results.append((table, value))
        sweeps += n
    table, value = max(results, key=lambda r: r[1])  # the first among equals
    return SearchResult(table, value, len(scores.memo), sweeps)


def exhaustive_search(n_stages: int, candidates: Sequence[int],
                      score: Callable[[list[Table]], list[float]], *,
                      batch: int = EXHAUSTIVE_BATCH) -> SearchResult:
    """The table of highest ``score`` among all ``len(candidates) ** n_stages`` tables.

    Tables go to ``score`` ``batch`` at a time in lexicographic order of ``candidates``
    (ACT everywhere first, when ACT is the first candidate); among equal scores the first
    wins. Exact for the scores given: no table is pruned. Refuses (``ValueError`` naming the
    size) more than ``MAX_EXHAUSTIVE_TABLES``.
    """
    n = len(candidates) ** n_stages
    if n > MAX_EXHAUSTIVE_TABLES:
        raise ValueError(f"exhaustive over {len(candidates)}^{n_stages} = {n:,} tables, more "
                         f"than {MAX_EXHAUSTIVE_TABLES:,}; give fewer actions or use "
                         "search: coordinate")
    best: tuple[Table, float] | None = None
    tables = itertools.product(candidates, repeat=n_stages)
    while chunk := list(itertools.islice(tables, batch)):
        for t, v in zip(chunk, score(chunk), strict=True):
            if best is None or v > best[1]:
                best = (t, v)
    assert best is not None  # (at least one candidate: the schema's check)
    return SearchResult(best[0], best[1], n, 0)


def exhaustive_size(n_stages: int, n_candidates: int) -> int:
    """Tables an exhaustive search scores."""
    return n_candidates ** n_stages
