"""Trained policies on demand: "train if missing", once, in parallel, and load each once per process.

A learned-policy entry of a scenario uses its own ``checkpoint``, or the cached checkpoint of
its ``TrainSpec`` (``rl.spec``) for each of its training seeds (``train_seed`` ..
``train_seed + train_seeds - 1``), trained on first use. ``ensure_trained`` takes a list of
``TrainJob`` (``training_jobs``) and trains the missing ones on ``_pool.imap_unordered`` (the
process pool, or Ray): every training is deterministic, so a checkpoint does not depend on
the backend or the number of workers. Constrained PPO without an explicit ``cost_limit`` gets
C_max = the episode cost that RARRL (the scenario's ``ppo`` entry of the same variant and
seed, trained first) reached in training.

A cached entry is checked before it is used (``entry_problem``: the weights against their
SHA-256, the observation they fit, ``train_log.csv``); a damaged one is trained again, with a
note naming its folder. Entries that differ only in ``select`` share one training (one
folder: ``policy.pt`` and ``policy_best.pt``); a folder trained before the best-validation
weights were kept has no ``policy_best.pt``, and a ``select: best_validation`` entry trains
it again (said in a note) rather than fail. An unwritable cache fails before anything is trained.

torch is imported only where a policy is trained, checked or loaded (``_train``,
``entry_problem``, ``learned_policy``):
the worker processes of a run without learned policies, and ``rarrl-des --help``, never load
it (about 3 s).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import pandas as pd

from .._io import check_writable
from .._pool import check_backend, imap_unordered
from ..errors import CheckpointError, UserError
from ..policies.factory import make_decider
from ..policies.learned import LearnedDecider
from ..scenario import Scenario, nominal_scenario, world_config
from .spec import (
    BEST_WEIGHTS_NAME,
    TrainSpec,
    cache_root,
    cached_checkpoint,
    check_randomize,
    rarrl_partner,
    selected_weights,
    spec_for,
)
from .step_files import StepFiles, report_step

__all__ = ["ProgressFactory", "TrainJob", "Training", "cache_root", "cached_checkpoint",
           "checkpoint_for", "ensure_trained", "final_cost", "learned_policy",
           "make_learned_decider", "train_all", "train_seeds_of", "training_jobs"]

#: Policies loaded in this process, by (checkpoint, variant).
_LOADED: dict[tuple[str, str], Any] = {}

#: ``progress(description, total)`` returns ``advance(n, ...)``, called as work gets done
#: (training also passes its diagnostics). The one definition: experiment and sweep use it.
ProgressFactory = Callable[[str, int], Callable[..., None]]


@dataclass(frozen=True)
class TrainJob:
    """One training: a learned-policy entry of ``scenario`` with one training seed.

    ``nominal``: the scenario's first condition, when the caller has resolved it already.
    """

    scenario: Scenario
    policy: Any  # a LearnedCfg of scenario.policies
    train_seed: int
    nominal: Scenario | None = None

    @property
    def spec(self) -> TrainSpec:
        return replace(spec_for(self.policy, self.scenario), seed=self.train_seed)

    def checkpoint(self) -> Path:
        """The checkpoint this job uses: the entry's own file, or the cached one of its spec
        (its ``policy_best.pt`` for ``select: best_validation``: the same training)."""
        files = self.policy.checkpoint_files
        if files:
            return self.scenario.resolve_path(files[self.train_seed - self.policy.train_seed])
        return selected_weights(cached_checkpoint(self.scenario, self.spec, nominal=self.nominal),
                                self.policy.select)


def train_seeds_of(pcfg: Any) -> list[int]:
    """The training seeds of a learned-policy entry (one per file when it names checkpoints)."""
    n = len(pcfg.checkpoint_files) or pcfg.train_seeds
    return [pcfg.train_seed + i for i in range(n)]


def training_jobs(scn: Scenario, *, nominal: Scenario | None = None) -> list[TrainJob]:
    """Every (learned entry, training seed) of ``scn``, in the order of its policies."""
    return [TrainJob(scn, p, s, nominal) for p in scn.policies if p.is_learned
            for s in train_seeds_of(p)]


def _nominal(scn: Scenario, nominal: Scenario | None) -> Scenario:
    return nominal if nominal is not None else nominal_scenario(scn)


def checkpoint_for(pcfg: Any, scn: Scenario, *, nominal: Scenario | None = None,
                   train_seed: int | None = None) -> Path:
    """The checkpoint a learned-policy entry uses (for ``train_seed``, default its first):
    its own, or the cached trained one. ``nominal``: ``scn``'s first condition, if resolved."""
    seed = pcfg.train_seed if train_seed is None else train_seed
    return TrainJob(scn, pcfg, seed, nominal).checkpoint()


def final_cost(checkpoint: Path) -> float:
    """Mean episode cost (kilo-tokens) over the last quarter of a training run's log."""
    log = pd.read_csv(Path(checkpoint).parent / "train_log.csv")
    tail = log.tail(max(1, len(log) // 4))
    c = float(tail["cost_mean"].mean())
    return c if math.isfinite(c) else 0.0


@dataclass
class Training:
    """A training to run: its spec, its ``policy.pt`` (the folder is written atomically) and,
    for a constrained PPO without a ``cost_limit``, the RARRL checkpoint whose cost is C_max."""

    scn: Scenario
    spec: TrainSpec
    path: Path
    limit_from: Path | None = None  # the RARRL checkpoint whose final cost is C_max


def entry_problem(path: Path, feature_names: Sequence[str]) -> str | None:
    """What is wrong with a cached training folder (None: it is complete and fits)."""
    # torch: imported only when a cached policy is checked (see the module docstring)
    from .checkpoint import load_checkpoint

    if not path.is_file():
        return f"{path.name} missing"
    try:
        log = pd.read_csv(path.parent / "train_log.csv")
    except (OSError, ValueError) as e:
        return f"train_log.csv unreadable ({type(e).__name__})"
    if "cost_mean" not in log.columns or log.empty:
        return "train_log.csv incomplete"
    try:
        load_checkpoint(path, expected_obs_features=list(feature_names))
    except CheckpointError as e:
        return str(e).replace(f"checkpoint {path}: ", "")
    return None


def check_cache() -> None:
    """Fail before anything is trained or simulated if the cache cannot be written."""
    root = cache_root()
    try:
        check_writable(root / "checkpoints", "training cache")
    except UserError as e:
        raise UserError(f"{e} (the training cache: $RARRL_DES_CACHE, default "
                        "~/.cache/rarrl-des)") from None


def _retrain_note(path: Path, problem: str) -> str:
    """Why a cached training folder is trained again."""
    if path.name == BEST_WEIGHTS_NAME and not path.exists() and path.with_name("policy.pt").exists():
        return (f"note: the cached policy {path.parent} has no {BEST_WEIGHTS_NAME} (trained "
                "before the best-validation weights were kept; select: best_validation needs "
                "them): training it again")
    return f"note: the cached policy {path.parent} is damaged ({problem}): training it again"


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _todo(jobs: Sequence[TrainJob], note: Callable[[str], None]
          ) -> tuple[list[Path], list[Training]]:
    """Each job's checkpoint, and the trainings missing or damaged (once per checkpoint, RARRL
    partners of constrained PPO included); a damaged cache entry is said through ``note``."""
    nominals: dict[int, Scenario] = {}
    paths, todo, seen = [], [], set()
    names: dict[tuple[int, str], list[str]] = {}
    checked: set[int] = set()

    queued: set[str] = set()  # folders to train (one training writes both weights files)

    def add(t: Training, job: TrainJob) -> None:
        if str(t.path) in seen or str(t.path.parent) in queued:
            return
        seen.add(str(t.path))
        if t.path.exists() or t.path.parent.exists():
            key = (id(job.scenario), job.policy.variant)
            if key not in names:
                names[key] = world_config(job.nominal, variant=job.policy.variant).feature_names()
            problem = entry_problem(t.path, names[key])
            if problem is None:
                return
            note(_retrain_note(t.path, problem))
        queued.add(str(t.path.parent))
        todo.append(t)

    for job in jobs:
        if job.nominal is None:
            job = replace(job, nominal=nominals.setdefault(
                id(job.scenario), _nominal(job.scenario, None)))
        path = job.checkpoint()
        paths.append(path)
        if job.policy.checkpoint:
            if not path.exists():
                raise CheckpointError(f"{path}: checkpoint not found "
                                      f"(policies[{job.policy.label}].checkpoint)")
            continue
        if id(job.scenario) not in checked:
            check_randomize(job.scenario)
            checked.add(id(job.scenario))
        spec, partner = job.spec, None
        if (spec.kind == "constrained_ppo" and spec.cost_limit is None
                and spec.cost_limit_relative is None):
            pspec = rarrl_partner(spec)
            partner = cached_checkpoint(job.scenario, pspec, nominal=job.nominal)
            add(Training(job.scenario, pspec, partner), job)
        add(Training(job.scenario, spec, path, partner), job)
    return paths, todo


def ensure_trained(jobs: Sequence[TrainJob] | Scenario,
                   progress_factory: ProgressFactory | None = None, *,
                   nominal: Scenario | None = None, workers: int = 1, backend: str = "process",
                   address: str | None = None, note: Callable[[str], None] | None = None
                   ) -> Any:
    """Train (once, cached) every job that has no checkpoint yet, ``workers`` at a time on
    ``backend`` (``_pool``: "process", "serial" or "ray" at ``address``); returns each job's
    checkpoint, in order.

    Given a scenario instead (``nominal``: its first condition, if resolved), trains all its
    ``training_jobs`` and returns each learned entry's checkpoint of its first training seed,
    by label. RARRL partners of constrained PPO train first (their cost is its C_max).
    A cached entry that is damaged (truncated or mismatched ``policy.pt``, missing
    ``train_log.csv``) is trained again, said through ``note`` (default: stderr) with its
    path; an unwritable cache fails before anything is trained.
    """
    if isinstance(jobs, Scenario):
        scn_jobs = training_jobs(jobs, nominal=nominal)
        paths = ensure_trained(scn_jobs, progress_factory, workers=workers, backend=backend,
                               address=address, note=note)
        out: dict[str, Path] = {}
        for job, path in zip(scn_jobs, paths, strict=True):
            out.setdefault(job.policy.label, path)
        return out
    check_backend(backend)  # before anything is checked or trained
    paths, todo = _todo(jobs, note or _stderr)
    if todo:
        check_cache()
    first = [t for t in todo if t.limit_from is None]
    train_all(first, progress_factory, workers, backend, address)
    train_all([t for t in todo if t.limit_from is not None], progress_factory, workers,
               backend, address)
    return paths


def train_all(todo: list[Training], progress_factory: ProgressFactory | None, workers: int,
               backend: str, address: str | None) -> None:
    """Run ``todo``: inline with per-update progress (one worker or one training, or the serial
    backend), else ``workers`` at a time on ``backend``, the progress advanced after each update
    of every training through their step files (``rl.step_files``; results do not depend on it)."""
    if not todo:
        return
    if (workers <= 1 or len(todo) == 1 or backend == "serial") and backend != "ray":
        for t in todo:
            _train(t, progress_factory)
        return
    if progress_factory is None:
        for _ in imap_unordered(_train, [(t, None) for t in todo], workers, backend=backend,
                                address=address):
            pass
        return
    advance = progress_factory(f"training {len(todo)} policies", sum(t.spec.steps for t in todo))
    with StepFiles([t.spec.steps for t in todo]) as files:

        def idle() -> None:
            new = files.poll()
            if new:
                advance(new)

        args = [(t, None, files.path(i)) for i, t in enumerate(todo)]
        for i, _ in imap_unordered(_train, args, workers, backend=backend, address=address,
                                   idle=idle):
            advance(files.poll() + files.finish(i))


def _train(t: Training, progress_factory: ProgressFactory | None,
           step_file: str | None = None) -> str:
    # torch: imported only when something is trained (see the module docstring)
    from .train import train_policy

    spec = t.spec
    limit = final_cost(t.limit_from) if t.limit_from is not None else None
    advance = None
    if progress_factory is not None:
        advance = progress_factory(f"training {spec.kind} ({spec.variant}, seed {spec.seed})",
                                   spec.steps)
    last = [0]

    def on_update(diag: dict[str, float]) -> None:
        step = int(diag["global_step"])
        if advance is not None:
            advance(step - last[0], diag)
            last[0] = step
        if step_file is not None:  # on the pool: the parent reads it for its progress
            report_step(step_file, step)

    train_policy(t.scn, spec, t.path.parent, progress=on_update, cost_limit=limit)
    return str(t.path)


def learned_policy(pcfg: Any, scn: Scenario, *, path: Path | None = None,
                   feature_names: Sequence[str] | None = None) -> Any:
    """The trained policy of a learned-policy entry, loaded once per process.

    ``path`` (``checkpoint_for``) and ``feature_names`` (the nominal world's observation of
    the entry's variant), when the caller has them already. A checkpoint that does not fit the
    observation is a ``CheckpointError``. A ``kind: sb3`` entry's file is a saved SB3 model
    (``rl.sb3_policy.load_sb3``).
    """
    if path is None:
        path = checkpoint_for(pcfg, scn)
    key = (str(path), pcfg.variant)
    if key not in _LOADED:
        # torch: imported only when a policy is loaded (see the module docstring)
        import torch

        from .checkpoint import load_checkpoint

        torch.set_num_threads(1)
        if feature_names is None:  # (any fleet size: the features are per robot)
            nominal = nominal_scenario(scn)
            feature_names = world_config(nominal, variant=pcfg.variant).feature_names()
        names = list(feature_names)
        if pcfg.kind == "sb3":  # a saved Stable-Baselines3 model (the sb3 extra)
            # sb3: imported only when such a model is loaded (the optional extra)
            from .sb3_policy import load_sb3

            _LOADED[key] = load_sb3(path, names)
            return _LOADED[key]
        _LOADED[key] = load_checkpoint(path, expected_obs_dim=len(names),
                                       expected_obs_features=names)[0]
    return _LOADED[key]


def make_learned_decider(pcfg: Any, scn: Scenario) -> LearnedDecider:
    """A decider for a ``ppo``/``constrained_ppo`` entry (its policy loaded once per process)."""
    return make_decider(pcfg, {}, policy=learned_policy(pcfg, scn))
