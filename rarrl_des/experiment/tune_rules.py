"""Tuning the rules of stage tables on validation seeds: the stage rule and the switched rule.

A rule without written tables is tuned by mean validation return on its tuning worlds
(``tune_on``: the tuning world, the ``training.randomize`` grid or every condition; with more
than one world, the validation episodes of each seed are split among them in order, world k
playing episodes ``[k V / n, (k + 1) V / n)``), every table on the same episodes (common
random numbers, so a search is deterministic):

- a stage rule: greedy coordinate search (``search: coordinate``) or every table
  (``search: exhaustive``) over its ``actions``;
- a switched rule: first its best single table T as a stage rule's search finds it (a
  switched rule with two equal tables is that stage rule, whatever its threshold); then, for
  each threshold, one coordinate climb over both tables from (T, T); the best (threshold,
  tables) wins, the first threshold among equals. So it is never below the single table on
  validation. Written tables: only the threshold is tuned.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from ..errors import UserError
from ..policies.stage_rule import (
    SearchResult,
    Table,
    coordinate_search,
    exhaustive_search,
    table_from_params,
    table_params,
)
from ..policies.switched_rule import switched_params, tables_of
from ..sim.actions import ACTION_NAMES
from ..sim.tasks import TASKS
from .plan import (
    MAX_JOB_EPISODES,
    RULE_KINDS,
    Job,
    PolicyPlan,
    RunPlan,
    search_tables,
    split_episodes,
)

__all__ = ["tune_rules"]

Score = Callable[[list[dict[str, Any]]], list[float]]


def _blocks(plan: RunPlan, worlds: Sequence[str], where: str) -> list[tuple[str, int, int]]:
    """``(world, first, count)`` job chunks of the validation episodes split among ``worlds``."""
    v, n = plan.scenario.evaluation.validation_episodes, len(worlds)
    if v < n:
        raise UserError(f"{where}: evaluation.validation_episodes ({v}) is fewer than the "
                        f"{n} worlds it is tuned on; give at least {n}")
    out = []
    for k, w in enumerate(worlds):
        lo, hi = k * v // n, (k + 1) * v // n
        out += [(w, lo + f, c) for f, c in
                split_episodes(hi - lo, max(1, plan.workers), MAX_JOB_EPISODES)]
    return out


def _scorer(plan: RunPlan, pp: PolicyPlan, blocks: list[tuple[str, int, int]], cb: Any,
            run_jobs: Callable[..., None]) -> Score:
    """Mean validation return of each parameter set, on ``blocks`` of every validation seed."""
    ev = plan.scenario.evaluation

    def score(params: list[dict[str, Any]]) -> list[float]:
        jobs = [Job(w, pp.label, tuple(p.items()), "validation", ev.base_seed + s, n, first)
                for p in params for s in range(ev.validation_seeds) for w, first, n in blocks]
        sums, counts = [0.0] * len(params), [0] * len(params)
        per = len(jobs) // len(params)

        def add(j: int, rows: list[dict]) -> None:
            sums[j // per] += sum(r["return_"] for r in rows)
            counts[j // per] += len(rows)

        run_jobs(plan, jobs, cb, add)
        return [total / n for total, n in zip(sums, counts, strict=True)]

    return score


def _search(pp: PolicyPlan, n_stages: int, score: Callable[[list[Table]], list[float]]
            ) -> SearchResult:
    candidates = [ACTION_NAMES.index(a) for a in pp.cfg.actions]
    if pp.cfg.search == "exhaustive":
        return exhaustive_search(n_stages, candidates, score)
    return coordinate_search(n_stages, candidates, score, max_sweeps=pp.cfg.max_sweeps)


def _switched(pp: PolicyPlan, stages: Sequence[str], score: Score) -> dict[str, Any]:
    """The tuned threshold and tables of a switched rule (the module's procedure)."""
    cfg, s = pp.cfg, len(stages)
    thresholds = [float(t) for t in (cfg.threshold if isinstance(cfg.threshold, list)
                                     else [cfg.threshold])]
    if cfg.table is not None:
        _, low, high = tables_of(stages, pp.grid[0])
        params = [switched_params(stages, low, high, t) for t in thresholds]
        values = score(params)
        return params[max(range(len(params)), key=lambda i: (values[i], -i))]
    single = _search(pp, s, lambda ts: score(
        [switched_params(stages, t, t, thresholds[0]) for t in ts])).table
    candidates = [ACTION_NAMES.index(a) for a in cfg.actions]
    best: tuple[float, dict[str, Any]] | None = None
    for t in thresholds:
        found = coordinate_search(2 * s, candidates, lambda ts, t=t: score(
            [switched_params(stages, x[:s], x[s:], t) for x in ts]),
            max_sweeps=cfg.max_sweeps, start=single + single)
        if best is None or found.score > best[0]:
            best = (found.score, switched_params(stages, found.table[:s], found.table[s:], t))
    assert best is not None  # (the schema: at least one threshold)
    return best[1]


def tune_rules(plan: RunPlan, progress: Any, run_jobs: Callable[..., None]
               ) -> dict[str, dict[str, Any]]:
    """The parameters of every stage rule and switched rule of ``plan`` (written tables as
    written; the rest tuned as the module says). ``run_jobs``: ``experiment.run.run_jobs``."""
    ev = plan.scenario.evaluation
    stages = TASKS[plan.world(plan.tuning_condition).task_kind].STAGES
    chosen: dict[str, dict[str, Any]] = {}
    budgets = search_tables(plan)
    for i, pp in enumerate(plan.policies):
        if pp.cfg.kind not in RULE_KINDS:
            continue
        where = f"{plan.scenario.source or '<scenario>'}: policies[{i}]"
        try:
            start = table_from_params(stages, pp.grid[0]) if pp.cfg.kind == "stage_rule" \
                else tables_of(stages, pp.grid[0])
        except ValueError as e:
            raise UserError(f"{where}.table: {e}") from None
        if pp.cfg.kind == "stage_rule" and pp.cfg.table is not None:
            chosen[pp.label] = table_params(stages, start)
            continue
        most = budgets[pp.label]
        cb = (progress(f"tuning {pp.label} on validation seeds (at most {most} tables)",
                       most * ev.validation_seeds * ev.validation_episodes) if progress else None)
        score = _scorer(plan, pp, _blocks(plan, plan.rule_worlds(pp), where), cb, run_jobs)
        counted = _Counted(score)
        if pp.cfg.kind == "stage_rule":
            found = _search(pp, len(stages),
                            lambda ts, c=counted: c([table_params(stages, t) for t in ts]))
            chosen[pp.label] = table_params(stages, found.table)
        else:
            chosen[pp.label] = _switched(pp, stages, counted)
        if cb is not None:  # the search stopped before its budget: the bar ends full
            cb(max(0, most - counted.n) * ev.validation_seeds * ev.validation_episodes)
    return chosen


class _Counted:
    """``score`` with the number of parameter sets it scored."""

    def __init__(self, score: Score) -> None:
        self.score, self.n = score, 0

    def __call__(self, params: list[dict[str, Any]]) -> list[float]:
        self.n += len(params)
        return self.score(params)
