"""A learner warm-started from the tuned stage rule (``init: stage_rule``).

The rule is the scenario's first ``stage_rule`` entry: its written table, or the table its
greedy coordinate search finds on the scenario's validation episodes by mean return (the
search and the score a run tunes it with, so the same table; cached per world and settings).
The rule then plays ``CLONE_EPISODES`` train-split episodes through the adapter, and the
network is fitted to what it did: the actor by cross-entropy to the rule's action smoothed by
``CLONE_SMOOTHING`` over the feasible actions (so PPO still explores: the clone takes the
rule's action with probability about 0.9), the critic to the discounted returns the rule
earned (so the first advantages are not those of a random critic). PPO goes on from there.

A policy that starts at the rule reaches "at least the rule" partly by construction; where the
method itself is judged, a ``fresh`` row stands beside it (docs/results-learning.md).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from .._io import atomic_write_text
from ..policies.stage_rule import StageRuleDecider, coordinate_search, table_params
from ..scenario import Scenario, world_config
from ..sim.actions import ACT, ACTION_NAMES
from ..sim.rng import episode_seed_key
from ..sim.tasks import TASKS
from ..sim.world import World
from .networks import OrchestrationPolicy
from .spec import cache_root

#: Train-split episodes the rule plays for the clone, and the share of each target spread
#: uniformly over the feasible actions (label smoothing).
CLONE_EPISODES = 400
CLONE_SMOOTHING = 0.1
#: The clone's optimiser: Adam at this rate, this many passes over the samples, minibatches.
CLONE_LR = 1e-3
CLONE_EPOCHS = 40
CLONE_MINIBATCH = 256


def rule_table(nominal: Scenario, source: str) -> dict[str, str]:
    """``{stage: action name}`` of the rule ``source`` (``spec.rule_source``) names: written,
    or tuned on ``nominal``'s validation episodes (cached under the cache folder)."""
    src = json.loads(source)
    stages = TASKS[nominal.task.kind].STAGES
    if src["table"] is not None:
        return {s: src["table"].get(s, ACTION_NAMES[ACT]) for s in stages}
    path = cache_root() / "stage_rules" / f"{nominal.world_hash()}-{_digest(source)}.json"
    if path.exists():
        return json.loads(path.read_text())
    base, n_seeds, n_episodes = src["validation"]
    cfg = world_config(nominal)
    seeds = [episode_seed_key("validation", base + s, e)
             for s in range(n_seeds) for e in range(n_episodes)]

    def score(tables: list[tuple[int, ...]]) -> list[float]:
        out = []
        for t in tables:
            rule = StageRuleDecider.from_params(table_params(stages, t))
            recs = [r for k in seeds for r in World(cfg, k, [rule]).run()]
            out.append(float(np.mean([r.return_ for r in recs])))
        return out

    candidates = [ACTION_NAMES.index(a) for a in src["actions"]]
    found = coordinate_search(len(stages), candidates, score, max_sweeps=src["max_sweeps"])
    table = table_params(stages, found.table)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(table))
    return table


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def rule_samples(make_env: Callable[[int], Any], table: dict[str, str], gamma: float,
                 per_second: bool, episodes: int = CLONE_EPISODES
                 ) -> dict[str, np.ndarray]:
    """The rule's decisions on ``episodes`` train-split episodes of ``make_env(0)``:
    observations, masks, actions (ACT where the rule's action is infeasible) and the
    discounted return from each decision on."""
    env = make_env(0)
    actions = {s: ACTION_NAMES.index(a) for s, a in table.items()}
    obs, masks, acts, returns = [], [], [], []
    try:
        for _ in range(episodes):
            o, info = env.reset()
            rewards, discounts, done = [], [], False
            while not done:
                mask = info["action_mask"]
                a = actions.get(env.context.stage_name, ACT)
                a = a if mask[a] else ACT
                obs.append(o)
                masks.append(mask.copy())
                acts.append(a)
                o, r, term, trunc, info = env.step(a)
                rewards.append(r)
                discounts.append(gamma ** info["dt"] if per_second else gamma)
                done = term or trunc
            g, out = 0.0, []
            for r, d in zip(reversed(rewards), reversed(discounts), strict=True):
                g = r + d * g
                out.append(g)
            returns.extend(reversed(out))
    finally:
        env.close()
    return {"obs": np.asarray(obs, np.float32), "masks": np.asarray(masks, bool),
            "actions": np.asarray(acts, np.int64), "returns": np.asarray(returns, np.float32)}


def clone_rule(policy: OrchestrationPolicy, samples: dict[str, np.ndarray], seed: int
               ) -> dict[str, float]:
    """Fit ``policy``'s actor to the rule's smoothed actions and its critic to the rule's
    returns (in place); the fit's statistics: mean probability of the rule's action,
    agreement of the deterministic decision with it, the critic's mean squared error."""
    obs = torch.as_tensor(samples["obs"])
    masks = torch.as_tensor(samples["masks"])
    acts = torch.as_tensor(samples["actions"])
    rets = torch.as_tensor(samples["returns"])
    feasible = masks.float()
    target = (CLONE_SMOOTHING * feasible / feasible.sum(1, keepdim=True)
              + (1 - CLONE_SMOOTHING) * torch.nn.functional.one_hot(acts, masks.shape[1]))
    opt = torch.optim.Adam(policy.parameters(), lr=CLONE_LR)
    gen = torch.Generator().manual_seed(seed)
    n = len(acts)
    policy.train()
    for _ in range(CLONE_EPOCHS):
        perm = torch.randperm(n, generator=gen)
        for start in range(0, n, CLONE_MINIBATCH):
            i = perm[start:start + CLONE_MINIBATCH]
            joint, value = policy(obs[i], masks[i])
            ce = -(target[i] * joint.masked_fill(~masks[i], 0.0)).sum(1).mean()
            loss = ce + 0.5 * ((value - rets[i]) ** 2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
    policy.weights_changed()
    policy.eval()
    with torch.no_grad():
        joint, value = policy(obs, masks)
        p_rule = joint.gather(1, acts[:, None]).squeeze(1).exp()
        agree = policy.factored_mode(joint) == acts
    return {"clone_p_rule": float(p_rule.mean()), "clone_agreement": float(agree.float().mean()),
            "clone_value_mse": float(((value - rets) ** 2).mean()), "clone_samples": float(n)}
