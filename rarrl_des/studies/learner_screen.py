"""Learner settings screened on validation episodes only (docs/results-learning.md, "The
learner, diagnosed"); its command line is ``analysis/learner_screen.py``.

For a scenario, plays No Reasoning, Full Reasoning and the scenario's tuned stage rule, then
trains each ``--entry`` (a learned policy entry in YAML flow style) for each ``--seeds`` and
plays its last and its best-validation weights, all on the same validation-split episodes
(seeds ``base_seed`` .. ``base_seed + 1``, ``--episodes`` each; the test split is never
read). One JSON line per row to stdout and to ``OUT/screen.jsonl``:

    python analysis/learner_screen.py scenarios/runtime_inspection.yaml --out runs/screen \\
      --entry "{kind: ppo, train_steps: auto, init: stage_rule}" --entry "{kind: ppo}" --seeds 0 1
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from .._io import atomic_write_text
from ..api import load_scenario
from ..policies.baselines import AlwaysDecider, NeverDecider
from ..policies.learned import run_batched
from ..policies.stage_rule import StageRuleDecider
from ..rl.spec import rule_source, spec_for
from ..rl.train import load_policy, train_policy
from ..rl.warm_start import rule_table
from ..scenario import nominal_scenario, world_config
from ..sim.rng import episode_seed_key
from ..sim.world import World


def _stats(recs: list[Any]) -> dict[str, float]:
    r = np.array([x.return_ for x in recs])
    return {"return": round(float(r.mean()), 4),
            "return_se": round(float(r.std() / np.sqrt(len(r))), 4),
            "tsr": round(float(np.mean([x.success for x in recs])), 4),
            "tokens": round(float(np.mean([x.tokens for x in recs])), 1)}


def baselines(scenario: Path, episodes: int) -> Iterator[dict[str, Any]]:
    """No Reasoning, Full Reasoning and the tuned stage rule on the validation episodes."""
    scn = load_scenario(scenario)
    nominal = nominal_scenario(scn)
    cfg, seeds = world_config(nominal), validation_seeds(scn, episodes)
    table = rule_table(nominal, rule_source(scn))
    for name, make in (("never", NeverDecider), ("always", AlwaysDecider),
                       ("stage_rule", lambda: StageRuleDecider.from_params(table))):
        recs = [r for k in seeds for r in World(cfg, k, [make() for _ in range(cfg.robots)]).run()]
        yield {"policy": name, "table": table if name == "stage_rule" else None, **_stats(recs)}


def validation_seeds(scn: Any, episodes: int) -> list[Any]:
    """The episodes every row plays: ``episodes`` of each of the first 2 validation seeds."""
    return [episode_seed_key("validation", scn.evaluation.base_seed + s, e)
            for s in range(2) for e in range(episodes)]


def learned(scenario: Path, entry: str, seed: int, episodes: int, out: Path) -> dict[str, Any]:
    """Train ``entry`` (YAML flow style) with ``seed`` into ``out``; its last and best-validation
    weights on the validation episodes, its steps and CPU seconds."""
    s = load_scenario(scenario, overrides=[f"policies=[{{kind: stage_rule}}, {entry}]",
                                           "evaluation.reference=stage_rule"])
    nominal = nominal_scenario(s)
    spec = spec_for(s.policies[1].model_copy(update={"train_seed": seed}), s)
    folder = out / f"{spec.key(nominal.world_hash())}-s{seed}"
    t0 = time.process_time()
    log = train_policy(s, spec, folder).log
    row: dict[str, Any] = {"policy": entry, "seed": seed, "steps": int(log.global_step.iloc[-1]),
                           "cpu_s": round(time.process_time() - t0, 1)}
    cfg, seeds = world_config(nominal), validation_seeds(s, episodes)
    for weights in ("policy.pt", "policy_best.pt"):
        policy = load_policy(folder / weights, s)[0]
        row[weights] = _stats([r for ep in run_batched(cfg, seeds, policy) for r in ep])
    return row


def screen(scenario: Path, entries: list[str], seeds: list[int], episodes: int,
           out: Path) -> list[dict[str, Any]]:
    """Every row (baselines, then each entry x seed), printed as it comes and written to
    ``out/screen.jsonl``."""
    rows: list[dict[str, Any]] = []
    for row in baselines(scenario, episodes):
        rows.append(row)
        print(json.dumps(row), flush=True)
    for entry in entries:
        for seed in seeds:
            rows.append(learned(scenario, entry, seed, episodes, out))
            print(json.dumps(rows[-1]), flush=True)
    atomic_write_text(out / "screen.jsonl", "".join(json.dumps(r) + "\n" for r in rows))
    return rows
