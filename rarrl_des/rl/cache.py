"""Trained policies on demand: "train if missing", once, and load each policy once per process.

A learned-policy entry of a scenario uses its own ``checkpoint``, or the cached checkpoint of
its ``TrainSpec`` (``rl.spec``), trained on first use. Constrained PPO without an explicit
``cost_limit`` gets C_max = the episode cost that RARRL (the scenario's ``ppo`` entry of the
same variant, trained first) reached in training.

torch is imported only where a policy is trained or loaded (``_trainer``, ``learned_policy``):
the worker processes of a run without learned policies, and ``rarrl-des --help``, never load
it (about 3 s).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import pandas as pd

from ..errors import CheckpointError
from ..policies.factory import make_decider
from ..policies.learned import LearnedDecider
from ..scenario import Scenario, condition_scenarios, world_config
from .spec import TrainSpec, cache_root, cached_checkpoint, spec_for

__all__ = ["ProgressFactory", "cache_root", "cached_checkpoint", "checkpoint_for",
           "ensure_trained", "final_cost", "learned_policy", "make_learned_decider"]

#: Policies loaded in this process, by (checkpoint, variant).
_LOADED: dict[tuple[str, str], Any] = {}

#: ``progress(description, total)`` returns ``advance(n, ...)``, called as work gets done
#: (training also passes its diagnostics). The one definition: experiment and sweep use it.
ProgressFactory = Callable[[str, int], Callable[..., None]]


def _nominal(scn: Scenario, nominal: Scenario | None) -> Scenario:
    return nominal if nominal is not None else condition_scenarios(scn)[0][1]


def checkpoint_for(pcfg: Any, scn: Scenario, *, nominal: Scenario | None = None) -> Path:
    """The checkpoint a learned-policy entry uses: its own, or the cached trained one.

    ``nominal``: ``scn``'s first condition, when the caller has resolved it already.
    """
    if pcfg.checkpoint:
        return scn.resolve_path(pcfg.checkpoint)
    return cached_checkpoint(scn, spec_for(pcfg, scn), nominal=nominal)


def final_cost(checkpoint: Path) -> float:
    """Mean episode cost (kilo-tokens) over the last quarter of a training run's log."""
    log = pd.read_csv(Path(checkpoint).parent / "train_log.csv")
    tail = log.tail(max(1, len(log) // 4))
    c = float(tail["cost_mean"].mean())
    return c if math.isfinite(c) else 0.0


def ensure_trained(scn: Scenario, progress_factory: ProgressFactory | None = None, *,
                   nominal: Scenario | None = None) -> dict[str, Path]:
    """Train (once, cached) every learned policy of ``scn`` that has no checkpoint yet;
    returns each learned entry's checkpoint by label.

    Constrained PPO without an explicit ``cost_limit`` gets C_max = the episode cost RARRL
    (the scenario's ``ppo`` entry of the same variant, trained first) reached in training.
    """
    nominal = _nominal(scn, nominal)
    out: dict[str, Path] = {}
    learned = [p for p in scn.policies if p.is_learned]
    learned.sort(key=lambda p: p.kind != "ppo")  # RARRL first: it sets C_max
    rarrl_cost: dict[str, float] = {}
    for p in learned:
        path = checkpoint_for(p, scn, nominal=nominal)
        if p.checkpoint:
            if not path.exists():
                raise CheckpointError(f"{path}: checkpoint not found (policies[{p.label}].checkpoint)")
            out[p.label] = path
            continue
        spec = spec_for(p, scn)
        limit = spec.cost_limit
        if p.kind == "constrained_ppo" and limit is None:
            if p.variant not in rarrl_cost:
                ppo_spec = replace(spec, kind="ppo", cost_limit=None)
                ppo_path = cached_checkpoint(scn, ppo_spec, nominal=nominal)
                if not ppo_path.exists():
                    _train(scn, ppo_spec, ppo_path, progress_factory, None)
                rarrl_cost[p.variant] = final_cost(ppo_path)
            limit = rarrl_cost[p.variant]
        if not path.exists():
            _train(scn, spec, path, progress_factory, limit)
        if p.kind == "ppo":
            rarrl_cost.setdefault(p.variant, final_cost(path))
        out[p.label] = path
    return out


def _train(scn: Scenario, spec: TrainSpec, path: Path, progress_factory: ProgressFactory | None,
           limit: float | None) -> None:
    # torch: imported only when something is trained (see the module docstring)
    from .train import train_policy

    advance = None
    if progress_factory is not None:
        advance = progress_factory(f"training {spec.kind} ({spec.variant})", spec.steps)
    last = [0]

    def on_update(diag: dict[str, float]) -> None:
        if advance is not None:
            step = int(diag["global_step"])
            advance(step - last[0], diag)
            last[0] = step

    train_policy(scn, spec, path.parent, progress=on_update, cost_limit=limit)


def learned_policy(pcfg: Any, scn: Scenario, *, path: Path | None = None,
                   feature_names: Sequence[str] | None = None) -> Any:
    """The trained policy of a learned-policy entry, loaded once per process.

    ``path`` (``checkpoint_for``) and ``feature_names`` (the nominal world's observation of
    the entry's variant), when the caller has them already. A checkpoint that does not fit the
    observation is a ``CheckpointError``.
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
            nominal = condition_scenarios(scn)[0][1]
            feature_names = world_config(nominal, variant=pcfg.variant).feature_names()
        names = list(feature_names)
        _LOADED[key] = load_checkpoint(path, expected_obs_dim=len(names),
                                       expected_obs_features=names)[0]
    return _LOADED[key]


def make_learned_decider(pcfg: Any, scn: Scenario) -> LearnedDecider:
    """A decider for a ``ppo``/``constrained_ppo`` entry (its policy loaded once per process)."""
    return make_decider(pcfg, {}, policy=learned_policy(pcfg, scn))
