"""What every study shares: its options and run size, its scenarios, training up front, running
a scenario, and writing the study's ``report.md``.

A study (``rarrl_des.studies.<name>``) has ``plan(opts) -> [Scenario]`` (the scenarios whose
learned policies it needs, so that ``reproduce`` trains them all up front, in parallel) and
``run(opts) -> Path`` (the study; returns its ``report.md``). It writes into ``opts.out``: one
run directory per scenario (``runs/<name>/``), its tables (``<table>.csv`` and ``.md``, with
the legend), its figures (PNG), ``report.md`` (the command, every seed, tables, figures) and
``seeds.json``. Baselines are tuned on validation seeds and learned policies trained on train
seeds (by ``run_scenario``); every reported number is from test seeds.
"""

from __future__ import annotations

import json
import shlex
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from dataclasses import replace as dc_replace
from pathlib import Path
from typing import Any

from .._io import atomic_write_text
from .._pool import imap_unordered
from ..api import Results, run_scenario
from ..experiment.run import ProgressFactory
from ..report.markdown import study_markdown
from ..rl.cache import ensure_trained, make_learned_decider
from ..rl.spec import cached_checkpoint, spec_for
from ..scenario import LEARNED_KINDS, Scenario, parse_override, scenario_from_dict, set_path

#: The repository checkout the package lives in: the studies read its ``scenarios/``.
REPO = Path(__file__).resolve().parents[2]
SCENARIOS = REPO / "scenarios"

#: The paper's names of our policy kinds (table rows).
PAPER_NAMES: dict[str, str] = {
    "never": "No Reasoning", "always": "Full Reasoning", "fixed": "Fixed", "heuristic": "Heuristic",
    "ppo": "RARRL", "constrained_ppo": "Constrained PPO",
}
#: Label suffix of a learned policy evaluated by sampling its actions (``deterministic:
#: false``) instead of taking the mode of its action distribution (the default, "greedy").
SAMPLED = "_sampled"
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


def command_line(script: str, opts: StudyOpts, scenarios: Sequence[Path] = (),
                 extra_args: Sequence[str] = ()) -> str:
    """The shell command that reproduces a study (what its report shows)."""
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
    if opts.workers > 1:
        parts += ["--workers", str(opts.workers)]
    for o in opts.overrides:
        parts += ["--set", o]
    parts += list(extra_args)
    return " ".join(shlex.quote(p) for p in parts)


def elapsed(t0: float) -> float:
    return time.perf_counter() - t0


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
    """``--set`` items for the run's size: seeds, episodes and training steps."""
    out = [f"{k}={v}" for k, v in evaluation_size(opts).items()]
    steps = train_steps(opts)
    for i in (i for i, p in enumerate(scn.policies) if p.is_learned):
        if steps is not None:
            out.append(f"policies[{i}].train_steps={steps}")
        if opts.train_seed:
            out.append(f"policies[{i}].train_seed={opts.train_seed}")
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


def set_policies(scn: Scenario, policies: Sequence[dict[str, Any]], reference: str | None = None) -> Scenario:
    """Replace the policy list (and the reference of the paired tests)."""
    def fn(d: dict) -> None:
        d["policies"] = [dict(p) for p in policies]
        d["evaluation"]["reference"] = reference

    return modify(scn, fn)


def prepare(scn: Scenario, opts: StudyOpts, *, name: str | None = None,
            evaluation: dict[str, Any] | None = None) -> Scenario:
    """Final form of a study's scenario: the study's own evaluation settings, then the
    user's ``--set`` items, then the run size (seeds, episodes, training steps)."""
    if name is not None or evaluation:
        def fn(d: dict) -> None:
            if name is not None:
                d["name"] = name
            for k, v in (evaluation or {}).items():
                d["evaluation"][k] = v

        scn = modify(scn, fn)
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
    """The trainings the scenarios need, as groups that must run in order.

    Each learned policy without a checkpoint becomes a one-policy scenario; a constrained PPO
    without a ``cost_limit`` joins the group of the RARRL policy (same world, variant, seed and
    steps) whose cost sets its C_max. Equal trainings (same cache key) are kept once. Groups are
    independent of each other and may train in parallel.
    """
    groups: dict[str, list[Scenario]] = {}
    seen: set[str] = set()
    for scn in scns:
        for p in scn.policies:
            if not p.is_learned or p.checkpoint:
                continue
            spec = spec_for(p, scn)
            path = str(cached_checkpoint(scn, spec))
            if path in seen:
                continue
            seen.add(path)
            partner = dc_replace(spec, kind="ppo", cost_limit=None)
            key = str(cached_checkpoint(scn, partner)) if p.cost_limit is None else path
            one = set_policies(scn, [p.model_dump(mode="json")], reference=None)
            groups.setdefault(key, []).append(one)
    for g in groups.values():  # RARRL before the constrained PPO that takes its cost
        g.sort(key=lambda s: s.policies[0].kind != "ppo")
    return list(groups.values())


def pretrain(scns: Iterable[Scenario], workers: int = 1, log: Callable[[str], None] | None = None,
             progress: ProgressFactory | None = None) -> None:
    """Train every learned policy the scenarios need (``training_groups``), ``workers`` groups
    at a time, into the cache (``$RARRL_DES_CACHE``); each training is deterministic, so the
    checkpoints do not depend on ``workers``. ``progress`` advances once per group."""
    todo = training_groups(scns)
    if not todo:
        return
    t0 = time.perf_counter()
    advance = progress("training learned policies", len(todo)) if progress else None
    for _i, _paths in imap_unordered(_train_group, [(g,) for g in todo], workers):
        if advance:
            advance(1)
    (log or _stderr)(f"  trained/checked {sum(len(g) for g in todo)} learned policies in "
                     f"{elapsed(t0):.0f} s")


# --------------------------------------------------------------------------------------------
# Running


def run(scn: Scenario, run_dir: Path, opts: StudyOpts, command: str = "") -> Results:
    """``run_scenario`` into ``run_dir`` (replaced if it exists).

    With a sampled learned policy, torch's generator is seeded first (``SAMPLING_SEED`` plus
    the scenario's base seed) and the run uses one process, so that its decisions are
    reproducible: the jobs then run in a fixed order in this process.
    """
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
    opts.say(f"  running {scn.name} -> {rel(run_dir)}")
    return run_scenario(scn, run_dir, workers=workers, progress=opts.progress,
                        overwrite=True, command=command)


# --------------------------------------------------------------------------------------------
# Names and the study's report


def base_label(label: str) -> str:
    """``ppo_sampled`` -> ``ppo``: the policy a sampled entry evaluates."""
    return label[: -len(SAMPLED)] if label.endswith(SAMPLED) else label


def paper_key(label: str) -> str:
    """The paper's row a policy compares with (``ppo`` and ``ppo_sampled``: ``RARRL``)."""
    return PAPER_NAMES.get(base_label(label), base_label(label))


def paper_name(label: str) -> str:
    """A row label in the paper's terms: ``Heuristic``, ``RARRL`` (greedy evaluation, the
    default), ``RARRL (sampled)``; other labels unchanged."""
    name = paper_key(label)
    return f"{name} (sampled)" if label.endswith(SAMPLED) else name


def seeds_text(scn: Scenario) -> str:
    """Every seed a run used, in words (test, validation, train)."""
    ev = scn.evaluation
    parts = [f"test seeds {ev.base_seed}..{ev.base_seed + ev.seeds - 1} x {ev.episodes} episodes "
             f"(split `test`)"]
    tunable = [p.label for p in scn.policies
               if (p.kind == "fixed" and isinstance(p.k, list) and len(p.k) > 1)
               or (p.kind == "heuristic" and isinstance(p.threshold, list) and len(p.threshold) > 1)]
    if tunable:
        parts.append(f"tuning of {', '.join(tunable)} on validation seeds {ev.base_seed}.."
                     f"{ev.base_seed + ev.validation_seeds - 1} x {ev.validation_episodes} episodes "
                     f"(split `validation`)")
    learned = [p for p in scn.policies if p.is_learned]
    trained = sorted({(p.train_seed, p.train_steps) for p in learned if not p.checkpoint})
    if trained:
        parts.append("training on split `train`: " + "; ".join(
            f"train_seed {s}, {n:,} steps" for s, n in trained))
    loaded = [p.label for p in learned if p.checkpoint]
    if loaded:
        parts.append(f"{', '.join(loaded)} loaded from checkpoint(s), not retrained")
    sampled = [p.label for p in learned if not p.deterministic]
    if sampled:
        parts.append(f"{', '.join(sampled)}: actions sampled, torch seed {SAMPLING_SEED + ev.base_seed}, "
                     "one process")
    return "; ".join(parts)


def seeds_record(scn: Scenario) -> dict[str, Any]:
    ev = scn.evaluation
    return {
        "test": {"split": "test", "seeds": list(range(ev.base_seed, ev.base_seed + ev.seeds)),
                 "episodes": ev.episodes},
        "validation": {"split": "validation",
                       "seeds": list(range(ev.base_seed, ev.base_seed + ev.validation_seeds)),
                       "episodes": ev.validation_episodes},
        "train": {p.label: {"train_seed": p.train_seed, "train_steps": p.train_steps,
                            "checkpoint": p.checkpoint}
                  for p in scn.policies if p.is_learned},
    }


def write_json(path: Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, default=str) + "\n")


def write_study_report(out_dir: Path, title: str, question: str, command: str,
                       sections: Sequence[str], figures: Sequence[tuple[str, str]],
                       runs: Sequence[tuple[str, Scenario]], notes: Sequence[str] = (),
                       elapsed_s: float | None = None) -> Path:
    """``report.md`` of a study (``report.markdown.study_markdown``) and ``seeds.json``, every
    seed of every run (``runs``: each run directory, relative to ``out_dir``, and its scenario)."""
    out = out_dir / "report.md"
    atomic_write_text(out, study_markdown(title, question, command, sections, figures,
                                          [(r, seeds_text(scn)) for r, scn in runs], notes, elapsed_s))
    write_json(out_dir / "seeds.json", {r: seeds_record(scn) for r, scn in runs})
    return out
