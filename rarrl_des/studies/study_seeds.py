"""What a study's report says about its seeds: every seed of every run, in words
(``seeds_text``, the report's list of runs) and as data (``seeds_record``, ``seeds.json``)."""

from __future__ import annotations

from typing import Any

from ..scenario import Scenario


def seeds_text(scn: Scenario, sampling_seed: int) -> str:
    """Every seed a run used, in words (test, validation, train; ``sampling_seed``: the torch
    seed of sampled learned policies, before the base seed is added)."""
    ev = scn.evaluation
    parts = [f"test seeds {ev.base_seed}..{ev.base_seed + ev.seeds - 1} x {ev.episodes} episodes "
             f"(split `test`)"]
    tunable = [p.label for p in scn.policies
               if (p.kind == "fixed" and isinstance(p.k, list) and len(p.k) > 1)
               or (p.kind == "heuristic" and isinstance(p.threshold, list) and len(p.threshold) > 1)
               or (p.kind == "stage_rule" and p.table is None)
               or (p.kind == "switched_rule" and (p.table is None or (
                   isinstance(p.threshold, list) and len(p.threshold) > 1)))]
    if tunable:
        parts.append(f"tuning of {', '.join(tunable)} on validation seeds {ev.base_seed}.."
                     f"{ev.base_seed + ev.validation_seeds - 1} x {ev.validation_episodes} episodes "
                     f"(split `validation`)")
    learned = [p for p in scn.policies if p.is_learned]
    trained = sorted({(p.train_seed, p.train_seeds, p.train_steps) for p in learned
                      if not p.checkpoint})
    if trained:
        parts.append("training on split `train`: " + "; ".join(
            (f"train_seed {s}" if k == 1 else f"train_seeds {s}..{s + k - 1}") + f", {n:,} steps"
            for s, k, n in trained))
    loaded = [p.label + (f" ({len(p.checkpoint_files)} training seeds)" if len(p.checkpoint_files) > 1
                         else "") for p in learned if p.checkpoint]
    if loaded:
        parts.append(f"{', '.join(loaded)} loaded from checkpoint(s), not retrained")
    sampled = [p.label for p in learned if not p.deterministic]
    if sampled:
        parts.append(f"{', '.join(sampled)}: actions sampled, torch seed {sampling_seed + ev.base_seed}, "
                     "one process")
    return "; ".join(parts)


def seeds_record(scn: Scenario) -> dict[str, Any]:
    """The same as data (a study's ``seeds.json``)."""
    ev = scn.evaluation
    return {
        "test": {"split": "test", "seeds": list(range(ev.base_seed, ev.base_seed + ev.seeds)),
                 "episodes": ev.episodes},
        "validation": {"split": "validation",
                       "seeds": list(range(ev.base_seed, ev.base_seed + ev.validation_seeds)),
                       "episodes": ev.validation_episodes},
        "train": {p.label: {"train_seed": p.train_seed, "train_seeds": p.train_seeds,
                            "train_steps": p.train_steps, "checkpoint": p.checkpoint}
                  for p in scn.policies if p.is_learned},
    }
