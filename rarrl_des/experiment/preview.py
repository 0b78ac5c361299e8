"""What a run will do, before it does it: trainings (cached or not), episodes, workers, time.

``preview(plan)`` is what ``rarrl-des run`` and ``validate`` print and ``api.run_scenario``
logs before anything runs: which learned policies will be trained and which are cached, how
many episodes (tuning the baselines on validation seeds included: their grids and each stage
rule's table search, at most ``search_budget`` tables), on how many workers, and roughly how
long. The time is an estimate from two measured rates (training:
``rl.spec.TRAIN_STEPS_PER_CPU_S``; episodes, validation or test: ``EPISODE_CPU_S``), on an
otherwise idle CPU: a loaded machine takes longer. ``check_fits`` refuses a run whose
records cannot fit in memory or on disk, with one line that says how big it would be.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
from dataclasses import dataclass, field, replace
from pathlib import Path

from ..errors import UserError
from ..rl.cache import train_seeds_of
from ..rl.spec import (
    TRAIN_STEPS_PER_CPU_S,
    cached_checkpoint,
    rarrl_partner,
    rollout_steps,
    selected_weights,
    spec_for,
)
from ..scenario import Scenario, nominal_scenario
from ..scenario.policy_schema import LearnedCfg
from ..sim.background import MAX_WAITING
from .plan import RunPlan, count_jobs, search_tables

__all__ = ["EPISODE_CPU_S", "Preview", "Training", "check_fits", "format_bytes",
           "format_duration", "learned_records", "preview", "retrain_notes", "training_lines",
           "trainings"]

#: CPU seconds per robot-episode, validation (tuning) or test, measured on the project's
#: 2-core Intel Xeon @ 2.00GHz with ``time.process_time``: the shipped scenarios' test
#: episodes take 0.7-6 ms; tuning (every grid candidate and the stage rule's search on 1
#: validation seed x 10 episodes, inline) 0.46-1.7 ms per episode on the nine shipped
#: scenarios (load average 1.1, 2026-12-18). The upper end, rounded: the plan says "roughly".
EPISODE_CPU_S = 2.5e-3
#: Bytes per episode row: on disk in ``episodes.parquet`` (compressed; measured about 60-120)
#: and in memory while the summary reads them back (about 40 numeric columns).
ROW_DISK_BYTES, ROW_MEMORY_BYTES = 150, 400


@dataclass(frozen=True)
class Training:
    """One learned policy of a run: where its checkpoint is and whether it must be trained."""

    label: str
    kind: str
    variant: str
    steps: int  # as asked (the scenario's train_steps)
    seed: int
    checkpoint: Path
    status: str  # "given" (the scenario names it), "cached", or "to train"
    robots: int = 1
    note: str = ""

    @property
    def steps_run(self) -> int:
        """What training runs: whole rollouts (``rl.spec.rollout_steps``)."""
        return rollout_steps(self.steps)

    @property
    def seconds(self) -> float:
        """Rough CPU seconds of training it (0 when it is not trained)."""
        if self.status != "to train":
            return 0.0
        return self.steps_run / TRAIN_STEPS_PER_CPU_S

    def describe(self) -> str:
        extra = [x for x in (self.kind, self.variant) if x not in (self.label, "full")]
        what = self.label + (f" ({', '.join(extra)})" if extra else "")
        if self.status == "given":
            return f"{what}: checkpoint {self.checkpoint} (given)"
        if self.status == "cached":
            return f"{what}: cached ({self.checkpoint.parent.name})"
        rounded = ("" if self.steps_run == self.steps
                   else f" (asked {self.steps:,}: whole rollouts)")
        return (f"{what}: to train, {self.steps_run:,} steps{rounded}, seed {self.seed}, "
                f"~{format_duration(self.seconds)}" + (f"; {self.note}" if self.note else ""))


def trainings(scn: Scenario, nominal: Scenario | None = None) -> list[Training]:
    """The learned policies of ``scn`` and what ``rl.cache.ensure_trained`` will do for each:
    a constrained PPO without a ``cost_limit`` needs the RARRL policy of its variant trained
    first (listed before it when the scenario has no such entry)."""
    nominal = nominal if nominal is not None else nominal_scenario(scn)
    robots = nominal.fleet.robots
    out: list[Training] = []
    seen: dict[Path, int] = {}  # training folder -> its index in out (entries that differ
    # only in ``select`` share one training: one folder)

    def add(t: Training) -> None:
        i = seen.get(t.checkpoint.parent)
        if i is None:
            seen[t.checkpoint.parent] = len(out)
            out.append(t)
        elif t.status == "to train" and out[i].status == "cached":  # (no policy_best.pt yet)
            out[i] = t

    learned = sorted((p for p in scn.policies if p.is_learned), key=lambda p: p.kind != "ppo")
    for p in learned:
        if p.checkpoint:
            for seed, file in zip(train_seeds_of(p), p.checkpoint_files, strict=True):
                out.append(Training(p.label, p.kind, p.variant, p.train_steps, seed,
                                    scn.resolve_path(file), "given", robots))
            continue
        for seed in train_seeds_of(p):
            spec = replace(spec_for(p, scn), seed=seed)
            if (p.kind == "constrained_ppo" and spec.cost_limit is None
                    and spec.cost_limit_relative is None):  # C_max is RARRL's own cost
                partner = rarrl_partner(spec)
                path = cached_checkpoint(scn, partner, nominal=nominal)
                add(Training(f"ppo for {p.label}'s cost limit", "ppo", p.variant,
                             spec.steps, spec.seed, path, _status(path), robots))
            path = selected_weights(cached_checkpoint(scn, spec, nominal=nominal), p.select)
            add(Training(p.label, p.kind, p.variant, spec.steps, spec.seed, path,
                         _status(path), robots, _note(p)))
    return out


def _note(p: LearnedCfg) -> str:
    """What the plan adds to a training's line: early stopping (the steps are a cap), a warm
    start (the stage rule is tuned first, once per world and cached)."""
    notes = []
    if p.early_stop_patience is not None:
        notes.append(f"at most: stops after {p.early_stop_patience} validations without a "
                     "better validation return")
    if p.init == "stage_rule":
        notes.append("starts as the stage rule (cloned)")
    return "; ".join(notes)


def training_lines(scns: list[Scenario], workers: int = 1) -> list[str]:
    """What training several scenarios need (``reproduce``, a study): each distinct learned
    policy once, cached or to train, and the rough total on ``workers`` processes."""
    found: dict[Path, Training] = {}
    for scn in scns:
        for t in trainings(scn):
            found.setdefault(t.checkpoint if t.status == "given" else t.checkpoint.parent, t)
    todo = [t for t in found.values() if t.status == "to train"]
    if not found:
        return ["no learned policies to train"]
    seconds = sum(t.seconds for t in todo) / max(1, min(workers, len(todo) or 1))
    return [f"{len(found)} learned policies: {len(found) - len(todo)} cached, {len(todo)} to "
            f"train ({sum(t.steps_run for t in todo):,} steps, ~{format_duration(seconds)} on "
            f"{workers} worker{'s' if workers != 1 else ''}, an idle CPU)"]


def _status(path: Path) -> str:
    return "cached" if path.is_file() else "to train"


@dataclass(frozen=True)
class Preview:
    """A run's plan in numbers (``preview``); ``lines()`` says it in words."""

    policies: list[str]
    conditions: list[str]
    tuned: list[str]
    seeds: int
    episodes: int
    robots: int
    tuning_episodes: int
    test_episodes: int
    workers: int
    trainings: list[Training]
    eval_overrides: tuple[str, ...] = ()
    workers_note: str | None = None
    searches: dict[str, int] = field(default_factory=dict)  # stage rule label -> most tables
    validation_episodes: int = 0  # per candidate or table: validation seeds x episodes
    background_note: str | None = None  # llm.background: what the estimate leaves out

    @property
    def search_episodes(self) -> int:
        """Most validation episodes the stage rules' table searches run."""
        return sum(self.searches.values()) * self.validation_episodes

    @property
    def rows(self) -> int:
        """Episode rows the run writes (one per robot and test episode)."""
        return self.test_episodes * self.robots

    @property
    def training_s(self) -> float:
        return sum(t.seconds for t in self.trainings)

    def _episodes_s(self, n: int) -> float:
        return n * self.robots * EPISODE_CPU_S / max(1, self.workers)

    @property
    def tuning_s(self) -> float:
        """Rough seconds of tuning: the grids' episodes and the searches' most."""
        return self._episodes_s(self.tuning_episodes + self.search_episodes)

    @property
    def episodes_s(self) -> float:
        """Rough seconds of every episode: tuning and test."""
        return self.tuning_s + self._episodes_s(self.test_episodes)

    def lines(self) -> list[str]:
        """The plan, a few lines a person reads before the work starts."""
        out = []
        todo = [t for t in self.trainings if t.status == "to train"]
        for t in self.trainings:
            out.append(f"learned policy {t.describe()}")
        if self.eval_overrides:
            out.append("evaluated with --eval-set " + " ".join(self.eval_overrides) + " (learned "
                       "policies trained and baselines tuned on the scenario without it)")
        if self.tuning_episodes:
            out.append(f"tuning {', '.join(self.tuned)}: {self.tuning_episodes:,} validation "
                       f"episodes, ~{format_duration(self._episodes_s(self.tuning_episodes))}")
        for label, tables in self.searches.items():
            out.append(f"tuning {label}: up to {tables:,} tables x {self.validation_episodes:,} "
                       "validation episodes, ~"
                       + format_duration(self._episodes_s(tables * self.validation_episodes)))
        out.append(f"evaluating {len(self.policies)} policies x {len(self.conditions)} "
                   f"condition{'s' if len(self.conditions) != 1 else ''} x {self.seeds} seeds x "
                   f"{self.episodes} episodes = {self.test_episodes:,} test episodes"
                   + (f" of {self.robots} robots" if self.robots > 1 else "")
                   + f", {self.workers} worker{'s' if self.workers != 1 else ''}")
        if self.workers_note:
            out.append(self.workers_note)
        if self.background_note:
            out.append(self.background_note)
        total = self.training_s + self.episodes_s
        parts = ([f"training {len(todo)} polic{'y' if len(todo) == 1 else 'ies'} "
                  f"~{format_duration(self.training_s)}"] if todo else [])
        if self.tuning_s:
            parts.append(f"tuning ~{format_duration(self.tuning_s)}")
        parts.append(f"test episodes ~{format_duration(self.episodes_s - self.tuning_s)}")
        out.append(f"estimated time: ~{format_duration(total)} ({', '.join(parts)}; on an idle "
                   "CPU, longer on a loaded machine)")
        return out


def preview(plan: RunPlan) -> Preview:
    """What ``plan`` will do (nothing is run or read beyond the cache's file names)."""
    tuning, test = count_jobs(plan)
    nominal = plan.scenario_of(plan.tuning_condition)
    return Preview(
        policies=[pp.label for pp in plan.policies], conditions=list(plan.conditions),
        tuned=[pp.label for pp in plan.policies if len(pp.grid) > 1], seeds=plan.seeds,
        episodes=plan.episodes, robots=nominal.fleet.robots, tuning_episodes=tuning,
        test_episodes=test, workers=plan.workers,
        trainings=trainings(plan.scenario, nominal), eval_overrides=plan.eval_overrides,
        workers_note=plan.workers_note, searches=search_tables(plan),
        validation_episodes=plan.scenario.evaluation.validation_seeds
        * plan.scenario.evaluation.validation_episodes,
        background_note=_background_note(nominal))


def _background_note(scn: Scenario) -> str | None:
    """A plan line for ``llm.background``: its requests are simulated too, and not estimated."""
    bg = scn.llm.background
    if bg is None:
        return None
    what = (f"{bg.rate_per_s:g} requests/s" if bg.rate_per_s is not None
            else f"the arrivals of {bg.trace}")
    return (f"background load: {what} from other tenants are simulated too (at most "
            f"{MAX_WAITING:,} waiting at a time); the estimate below leaves them out, and a "
            "busy endpoint makes episodes longer")


def retrain_notes(changed: list[Training], unchanged: list[Training],
                  option: str = "--set") -> list[str]:
    """Why a learned policy trains: ``option`` changed the world or the settings it is trained
    with (its checkpoint differs from the one of the scenario as it is, training seed by
    training seed). One note per policy, whatever its number of training seeds."""
    before = {(t.label, t.seed): t for t in unchanged}
    out, noted = [], set()
    for t in changed:
        old = before.get((t.label, t.seed))
        if (t.status != "to train" or old is None or old.checkpoint == t.checkpoint
                or t.label in noted):
            continue
        noted.add(t.label)
        had = "cached" if old.status == "cached" else "not cached either"
        out.append(f"{t.label}: {option} changed the world or the settings it is trained with, "
                   f"so it is trained for them (the policy of the unchanged scenario is {had}; "
                   "to evaluate that one under the change, use --eval-set instead)")
    return out


def file_digest(path: Path) -> str | None:
    """The first 16 hex digits of a file's SHA-256 (None: unreadable)."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]
    except OSError:
        return None


def learned_records(plan: RunPlan) -> list[dict]:
    """How each learned policy of a run was trained, from its checkpoint's ``policy.json``
    (read as JSON: no torch): label, checkpoint path and id, steps, seed, when."""
    out = []
    for (label, train_seed), path in plan.checkpoints.items():
        pp = plan.policy(label)
        rec = {"policy": label, "kind": pp.cfg.kind, "variant": pp.variant, "train_seed": train_seed,
               "checkpoint": str(path), "id": path.parent.name,
               "select": getattr(pp.cfg, "select", "last")}
        try:
            meta = json.loads(path.with_suffix(".json").read_text())  # policy[_best].json
        except (OSError, ValueError):
            meta = {}
        rec.update(steps=meta.get("training_steps"), seed=meta.get("seed"),
                   sha256=(meta.get("weights_sha256") or "")[:16] or None,
                   created=meta.get("created_at"))
        if pp.cfg.kind == "sb3":  # a saved SB3 model (model.zip): the file's own digest
            rec["sha256"] = file_digest(path)
        if meta.get("selection"):  # policy_best.json: the step of the best validation return
            rec["selected_step"] = meta["selection"].get("global_step")
        out.append(rec)
    return out


def check_fits(pv: Preview, out_dir: Path | None) -> None:
    """Refuse a run whose episode records cannot fit: on disk (``episodes.parquet`` in
    ``out_dir``'s file system) and in memory (the summary reads them back)."""
    rows = pv.rows
    memory, available = rows * ROW_MEMORY_BYTES, _available_memory()
    size = (f"{pv.test_episodes:,} test episodes" + (f" x {pv.robots} robots" if pv.robots > 1
                                                      else ""))
    if available is not None and memory > available:
        raise UserError(f"{size}: the summary would need about {format_bytes(memory)} of memory "
                        f"({format_bytes(available)} available); run fewer seeds or episodes")
    if out_dir is not None:
        disk, free = rows * ROW_DISK_BYTES, _free_disk(out_dir)
        if free is not None and disk > free:
            raise UserError(f"{size}: episodes.parquet would take about {format_bytes(disk)} "
                            f"({format_bytes(free)} free under {out_dir.parent}); run fewer "
                            "seeds or episodes")


def _available_memory() -> int | None:
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        return None


def _free_disk(out_dir: Path) -> int | None:
    p = Path(out_dir).resolve()
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        return shutil.disk_usage(p).free
    except OSError:
        return None


def format_duration(s: float) -> str:
    """``45 s``, ``3 min``, ``2.5 h``: a rough duration."""
    if not math.isfinite(s):
        return "forever"
    if s < 90:
        return f"{max(1, round(s))} s"
    if s < 5400:
        return f"{round(s / 60)} min"
    if s < 172_800:
        return f"{s / 3600:.1f} h"
    return f"{s / 86400:,.0f} days"


def format_bytes(n: float) -> str:
    """``512 MB``, ``15 GB``: a size in powers of 1000."""
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:,.0f} {unit}" if n / scale >= 10 else f"{n / scale:.1f} {unit}"
    return f"{n:.0f} B"
