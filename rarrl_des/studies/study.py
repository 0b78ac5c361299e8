"""What every study shares: its options and run size, scenario edits, training up front,
running a scenario into ``runs/<name>``, and the study's ``report.md`` and ``seeds.json``.

A study (``rarrl_des.studies.<name>``) has ``plan(opts)`` (the scenarios whose learned policies
it needs: ``reproduce`` trains them all up front, in parallel) and ``run(opts)`` (writes its run
directories, tables, figures and report into ``opts.out``; returns the report). Baselines are
tuned on validation seeds, learned policies trained on train seeds; every number is from test
seeds.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from dataclasses import replace as dc_replace
from pathlib import Path
from typing import Any

from .._io import atomic_write_text
from .._pool import imap_unordered
from ..api import Results, run_scenario
from ..experiment.run import ProgressFactory
from ..report.labels import SAMPLED
from ..report.markdown import study_markdown
from ..rl.cache import ensure_trained, make_learned_decider, train_seeds_of
from ..rl.spec import cached_checkpoint, rarrl_partner, spec_for
from ..scenario import (
    LEARNED_KINDS,
    Scenario,
    load_scenario,
    parse_override,
    scenario_from_dict,
    set_path,
)
from .study_seeds import seeds_record, seeds_text

#: The repository checkout the package lives in: the studies read its ``scenarios/``.
REPO = Path(__file__).resolve().parents[2]
SCENARIOS = REPO / "scenarios"

#: Seed of torch's generator for sampled learned policies (set before each run; with one
#: worker process the sampled decisions are then reproducible).
SAMPLING_SEED = 20240601
#: What ``--quick`` changes: fewer seeds, episodes and training steps, same code paths.
QUICK = dict(seeds=2, episodes=20, validation_seeds=1, validation_episodes=20, train_steps=2048)


@dataclass
class StudyOpts:
    """How one study is run (a script's arguments; ``reproduce`` builds one per study)."""

    out: Path
    scenarios: list[Path] = field(default_factory=list)  # empty: the study's defaults
    quick: bool = False
    seeds: int | None = None  # test seeds (None: the scenario's, or QUICK's)
    episodes: int | None = None  # test episodes per seed
    train_steps: int | None = None  # training steps of every learned policy
    train_seed: int = 0
    train_seeds: int | None = None  # training seeds per learned entry (None: the scenario's)
    workers: int = 1
    overrides: list[str] = field(default_factory=list)  # --set, applied to every scenario
    progress: ProgressFactory | None = None
    log: Callable[[str], None] | None = None
    extra: dict[str, Any] = field(default_factory=dict)  # study-specific options

    def say(self, msg: str) -> None:
        (self.log or _stderr)(msg)


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def rel(p: Path | str) -> Path:
    """``p`` relative to the repository when it is inside it (as commands are shown)."""
    p = Path(p)
    try:
        return p.resolve().relative_to(REPO)
    except ValueError:
        return p


def _shown(v: Any) -> str:
    if isinstance(v, os.PathLike):
        return str(rel(v))
    return f"{v:g}" if isinstance(v, float) else str(v)


def command_line(script: str, opts: StudyOpts, scenarios: Sequence[Path] = (),
                 flags: dict[str, str] | None = None) -> str:
    """The shell command that reproduces a study (what its report shows). ``flags``: the
    study's own options, flag -> key of ``opts.extra`` (None or False: left out; True: the
    flag alone; a list: the flag and every item)."""
    parts = ["python", f"analysis/{script}"] + [str(rel(s)) for s in scenarios]
    parts += ["--out", str(rel(opts.out))]
    if opts.quick:
        parts.append("--quick")
    for flag, v in (("--seeds", opts.seeds), ("--episodes", opts.episodes),
                    ("--train-steps", opts.train_steps)):
        if v is not None:
            parts += [flag, str(v)]
    if opts.train_seed:
        parts += ["--train-seed", str(opts.train_seed)]
    if opts.train_seeds is not None:
        parts += ["--train-seeds", str(opts.train_seeds)]
    if opts.workers > 1:
        parts += ["--workers", str(opts.workers)]
    for o in opts.overrides:
        parts += ["--set", o]
    for flag, key in (flags or {}).items():
        v = opts.extra.get(key)
        if v is not None and v is not False:
            items = v if isinstance(v, (list, tuple)) else [] if v is True else [v]
            parts += [flag] + [_shown(x) for x in items]
    return " ".join(shlex.quote(p) for p in parts)


# --------------------------------------------------------------------------------------------
# Scenarios and their size


def scenario_paths(opts: StudyOpts, defaults: Sequence[Path]) -> list[Path]:
    return [Path(p) for p in (opts.scenarios or defaults)]


def evaluation_size(opts: StudyOpts) -> dict[str, int]:
    """The ``evaluation.*`` values of the run size that the options set (``--quick``,
    ``--seeds``, ``--episodes``), in this order; the scenario's own values for the rest."""
    out: dict[str, int] = {}
    seeds = opts.seeds if opts.seeds is not None else (QUICK["seeds"] if opts.quick else None)
    episodes = opts.episodes if opts.episodes is not None else (QUICK["episodes"] if opts.quick else None)
    if seeds is not None:
        out["evaluation.seeds"] = seeds
    if episodes is not None:
        out["evaluation.episodes"] = episodes
    if opts.quick:
        out["evaluation.validation_seeds"] = QUICK["validation_seeds"]
        out["evaluation.validation_episodes"] = QUICK["validation_episodes"]
    return out


def train_steps(opts: StudyOpts) -> int | None:
    """Training steps of every learned policy (None: the scenario's)."""
    if opts.train_steps is not None:
        return opts.train_steps
    return QUICK["train_steps"] if opts.quick else None


def sizing_overrides(scn: Scenario, opts: StudyOpts) -> list[str]:
    """``--set`` items for the run's size: seeds, episodes, training steps and training seeds
    (``--train-seeds``: every learned entry that does not name its own checkpoint)."""
    out = [f"{k}={v}" for k, v in evaluation_size(opts).items()]
    steps = train_steps(opts)
    for i in (i for i, p in enumerate(scn.policies) if p.is_learned):
        if steps is not None:
            out.append(f"policies[{i}].train_steps={steps}")
        if opts.train_seed:
            out.append(f"policies[{i}].train_seed={opts.train_seed}")
        if opts.train_seeds is not None and not scn.policies[i].checkpoint:
            out.append(f"policies[{i}].train_seeds={opts.train_seeds}")
    return out


def modify(scn: Scenario, fn: Callable[[dict], None]) -> Scenario:
    """A copy of ``scn`` changed by ``fn(data)`` on its dict form, validated again (the
    source file is kept, so relative paths still resolve against it)."""
    data = scn.model_dump(mode="json")
    fn(data)
    return scenario_from_dict(data, source=scn.source)


def apply_overrides(scn: Scenario, overrides: Sequence[str]) -> Scenario:
    """``--set`` items applied to an already loaded (possibly modified) scenario."""
    if not overrides:
        return scn

    def fn(d: dict) -> None:
        for item in overrides:
            key, value = parse_override(item)
            set_path(d, key, value, where=f"{scn.source or '<scenario>'}: --set")

    return modify(scn, fn)


def ensure_policies(scn: Scenario, wanted: Sequence[dict[str, Any]]) -> Scenario:
    """Append each policy of ``wanted`` whose label (``name``, else kind) is not in ``scn``."""
    have = {p.label for p in scn.policies}
    missing = [dict(w) for w in wanted if (w.get("name") or w["kind"]) not in have]
    if not missing:
        return scn
    return modify(scn, lambda d: d["policies"].extend(missing))


def with_sampled(scn: Scenario) -> Scenario:
    """Add, after each learned policy, the same policy evaluated by sampling
    (``<label>_sampled``, ``deterministic: false``; same checkpoint, no extra training).

    Greedy evaluation takes the most probable of the 7 joint actions: a policy that spreads its
    thinking over several THINK actions, or thinks with probability below one half, never
    thinks greedily, although it was trained as the stochastic policy. Both are reported."""
    def fn(d: dict) -> None:
        out = []
        labels = {p.get("name") or p["kind"] for p in d["policies"]}
        for p in d["policies"]:
            out.append(p)
            label = p.get("name") or p["kind"]
            if (p["kind"] in LEARNED_KINDS and p.get("deterministic", True)
                    and not label.endswith(SAMPLED) and label + SAMPLED not in labels):
                out.append({**p, "name": label + SAMPLED, "deterministic": False})
        d["policies"] = out

    return modify(scn, fn)


def with_learned(path: Path | str, wanted: Sequence[dict[str, Any]]) -> Scenario:
    """The scenario file at ``path`` with the policies of ``wanted`` it lacks
    (``ensure_policies``), each learned one also evaluated by sampling (``with_sampled``)."""
    return with_sampled(ensure_policies(load_scenario(path), wanted))


def set_policies(scn: Scenario, policies: Sequence[dict[str, Any]], reference: str | None = None) -> Scenario:
    """Replace the policy list (and the reference of the paired tests)."""
    def fn(d: dict) -> None:
        d["policies"] = [dict(p) for p in policies]
        d["evaluation"]["reference"] = reference

    return modify(scn, fn)


def prepare(scn: Scenario, opts: StudyOpts, *, evaluation: dict[str, Any] | None = None) -> Scenario:
    """Final form of a study's scenario: the study's own ``evaluation`` settings, then the
    user's ``--set`` items, then the run size (seeds, episodes, training steps)."""
    if evaluation:
        scn = modify(scn, lambda d: d["evaluation"].update(evaluation))
    scn = apply_overrides(scn, opts.overrides)
    return apply_overrides(scn, sizing_overrides(scn, opts))


# --------------------------------------------------------------------------------------------
# Training up front (shared cache, parallel)


def _train_group(scns: list[Scenario]) -> list[str]:
    """Train (or find cached) every learned policy of these scenarios, in order."""
    paths: list[str] = []
    for scn in scns:
        paths += [str(p) for p in ensure_trained(scn).values()]
    return paths


def training_groups(scns: Iterable[Scenario]) -> list[list[Scenario]]:
    """The trainings the scenarios need, as groups that run in order (groups may run in
    parallel): one one-policy scenario per learned policy without a checkpoint and training
    seed, equal trainings
    (same cache key) once; a constrained PPO without a ``cost_limit`` joins the group of the
    RARRL policy (same world, variant, seed and steps) whose cost sets its C_max."""
    groups: dict[str, list[Scenario]] = {}
    seen: set[str] = set()
    for scn in scns:
        for p in scn.policies:
            if not p.is_learned or p.checkpoint:
                continue
            for seed in train_seeds_of(p):  # one training per training seed
                spec = dc_replace(spec_for(p, scn), seed=seed)
                path = str(cached_checkpoint(scn, spec))
                if path in seen:
                    continue
                seen.add(path)
                partner = rarrl_partner(spec)
                key = str(cached_checkpoint(scn, partner)) if p.cost_limit is None else path
                entry = {**p.model_dump(mode="json"), "train_seed": seed, "train_seeds": 1}
                groups.setdefault(key, []).append(set_policies(scn, [entry], reference=None))
    for g in groups.values():  # RARRL before the constrained PPO that takes its cost
        g.sort(key=lambda s: s.policies[0].kind != "ppo")
    return list(groups.values())


def pretrain(scns: Iterable[Scenario], workers: int = 1, log: Callable[[str], None] | None = None,
             progress: ProgressFactory | None = None, backend: str = "process",
             address: str | None = None) -> None:
    """Train every learned policy the scenarios need (``training_groups``), ``workers`` groups
    at a time on ``backend`` ("process", or "ray" at ``address``), into the cache
    (``$RARRL_DES_CACHE``, which Ray workers must see too); each training is deterministic, so
    the checkpoints depend on neither. ``progress`` advances once per group."""
    todo = training_groups(scns)
    if not todo:
        return
    t0 = time.perf_counter()
    advance = progress("training learned policies", len(todo)) if progress else None
    for _i, _paths in imap_unordered(_train_group, [(g,) for g in todo], workers,
                                     backend=backend, address=address):
        if advance:
            advance(1)
    (log or _stderr)(f"  trained/checked {sum(len(g) for g in todo)} learned policies in "
                     f"{time.perf_counter() - t0:.0f} s")


# --------------------------------------------------------------------------------------------
# Running


def run(scn: Scenario, opts: StudyOpts) -> Results:
    """``run_scenario`` into the study's ``runs/<name>`` (replaced if it exists). With a sampled
    learned policy, torch's generator is seeded first (``SAMPLING_SEED`` plus the base seed)
    and the run uses one process (jobs in a fixed order): its decisions are reproducible."""
    workers = opts.workers
    if any(p.is_learned and not p.deterministic for p in scn.policies):
        # torch only here: a run without sampled policies never loads it (seconds)
        import torch

        # Train and load every learned policy first: building a network draws from torch's
        # generator (and training reseeds it), and a policy already loaded in this process
        # (by an earlier run) would not, so the sampled decisions would depend on history.
        ensure_trained(scn)
        for p in scn.policies:
            if p.is_learned:
                make_learned_decider(p, scn)
        torch.manual_seed(SAMPLING_SEED + scn.evaluation.base_seed)
        workers = 1
    out = opts.out / run_rel(scn)
    opts.say(f"  running {scn.name} -> {rel(out)}")
    return run_scenario(scn, out, workers=workers, progress=opts.progress, overwrite=True)


def run_each(scns: Iterable[Scenario], opts: StudyOpts) -> Iterator[tuple[Scenario, Results]]:
    """``run`` each scenario in turn, with its results."""
    for scn in scns:
        yield scn, run(scn, opts)


def run_rel(scn: Scenario) -> str:
    """A scenario's run directory, relative to the study's folder."""
    return f"runs/{scn.name}"


# --------------------------------------------------------------------------------------------
# The study's report


def code_version() -> dict[str, Any]:
    """The code the numbers come from: the package's folder, and its git commit and the number
    of changed tracked files when it is a git checkout (read-only git commands)."""
    info: dict[str, Any] = {"path": str(REPO)}
    try:
        info["commit"] = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True,
                                        text=True, timeout=10, check=True).stdout.strip()
        st = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
                            capture_output=True, text=True, timeout=10, check=True).stdout
        info["modified_tracked_files"] = len([ln for ln in st.splitlines() if ln.strip()])
    except (OSError, subprocess.SubprocessError):
        pass
    return info


def write_json(path: Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, default=str) + "\n")


def write_study_report(out_dir: Path, title: str, question: str, command: str,
                       sections: Sequence[str], figures: Sequence[tuple[str, str]],
                       runs: Sequence[Scenario], notes: Sequence[str] = (),
                       t0: float | None = None) -> Path:
    """``report.md`` of a study (``report.markdown.study_markdown``; ``t0``: when the study
    started) and ``seeds.json``, every seed of every run (``runs``: the scenarios it ran)."""
    out = out_dir / "report.md"
    elapsed_s = None if t0 is None else time.perf_counter() - t0
    atomic_write_text(out, study_markdown(title, question, command, sections, figures,
                                          [(run_rel(s), seeds_text(s, SAMPLING_SEED)) for s in runs], notes, elapsed_s))
    write_json(out_dir / "seeds.json", {run_rel(s): seeds_record(s) for s in runs})
    return out
