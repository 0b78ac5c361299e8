"""A saved Stable-Baselines3 model as a learned policy: the ``sb3`` policy kind.

``load_sb3(path, feature_names)`` loads an sb3-contrib ``MaskablePPO`` or an SB3 ``PPO`` model
(``model.zip``; the algorithm is read from the file's policy class) and checks that it fits:
its observation space must be the adapter's ``Box(0, 1, (n_features,))`` and its action space
``Discrete(7)``, else a one-line ``CheckpointError`` naming the space. The model then plays
behind ``policies.learned.LearnedDecider`` like our own networks, on the observation
``rl.env.OrchestrationEnv`` gives it (``DecisionContext.obs()``, the same vector) and with the
pending decision's action mask applied: greedy, ``model.predict(obs, action_masks=mask,
deterministic=True)``'s action; sampled, the masked action distribution of
``model.policy.get_distribution``, drawn with the episode's own ``policy`` stream (never
torch's generator), so a sampled run is reproducible per episode and shares common random
numbers with every policy. A plain ``PPO`` model knows no mask: its probabilities of
infeasible actions are set to 0 (and the rest renormalised) before either choice.

stable-baselines3 and sb3-contrib are the ``sb3`` extra (``pip install 'rarrl-des[sb3]'``):
imported only here, when such a model is loaded; without them, a one-line error (exit 2).
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..errors import CheckpointError
from ..sim.actions import N_ACTIONS

__all__ = ["EXTRA_HINT", "Sb3Policy", "load_sb3", "sb3_algorithm"]

EXTRA_HINT = "pip install 'rarrl-des[sb3]'"


def sb3_algorithm(path: Path) -> Any:
    """The algorithm class that loads ``path``: ``MaskablePPO`` for a maskable policy, else
    SB3's ``PPO``. A missing extra, or a file that is not a saved SB3 model, is a one-line
    ``CheckpointError`` (which a run prefixes with the scenario file and the entry)."""
    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
        module = str(data["policy_class"].get("__module__", ""))
    except (OSError, KeyError, ValueError, AttributeError, zipfile.BadZipFile) as e:
        raise CheckpointError(f"checkpoint {path}: not a saved Stable-Baselines3 model "
                              f"({type(e).__name__})") from None
    if not module.startswith(("sb3_contrib.common.maskable", "stable_baselines3.common.policies")):
        raise CheckpointError(f"checkpoint {path}: kind sb3 plays MaskablePPO and PPO models; "
                              f"this one's policy comes from {module or 'an unknown module'}")
    try:
        if module.startswith("sb3_contrib"):
            from sb3_contrib import MaskablePPO as algo  # (the optional sb3 extra)
        else:
            from stable_baselines3 import PPO as algo  # (the optional sb3 extra)
    except ImportError as e:
        raise CheckpointError(f"checkpoint {path}: playing a Stable-Baselines3 model (kind: sb3) needs "
                        f"the sb3 extra ({e.name or 'stable_baselines3'} is not installed): "
                        f"{EXTRA_HINT}") from None
    return algo


def _space_problem(model: Any, n_features: int) -> str | None:
    obs, act = model.observation_space, model.action_space
    shape = tuple(getattr(obs, "shape", None) or ())
    if type(obs).__name__ != "Box" or shape != (n_features,):
        return (f"its observation space is {obs}, the scenario's observation is "
                f"Box(0.0, 1.0, ({n_features},), float32) (the scenario's observation block "
                "and the entry's variant)")
    if type(act).__name__ != "Discrete" or int(act.n) != N_ACTIONS:
        return f"its action space is {act}, the scenario's is Discrete({N_ACTIONS})"
    return None


class Sb3Policy:
    """A loaded SB3 model with the interface ``LearnedDecider`` asks of a policy."""

    def __init__(self, model: Any) -> None:
        self.model = model
        self.maskable = type(model).__name__ == "MaskablePPO"

    def fast_actor(self) -> None:
        """No numpy copy: decisions are asked one at a time (serial evaluation)."""
        return None

    def _distribution(self, obs: np.ndarray, mask: np.ndarray) -> Any:
        policy = self.model.policy
        policy.set_training_mode(False)
        t, _ = policy.obs_to_tensor(np.asarray(obs, dtype=np.float32))
        with torch.no_grad():
            if self.maskable:
                return policy.get_distribution(t, action_masks=np.asarray(mask, dtype=bool))
            return policy.get_distribution(t)

    def action_probs(self, obs: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """The masked action distribution (float64, infeasible actions 0)."""
        dist = self._distribution(obs, mask)
        p = dist.distribution.probs.detach().double().numpy().reshape(-1)
        p = np.where(np.asarray(mask, dtype=bool), p, 0.0)
        total = p.sum()
        return p / total if total > 0 else np.eye(N_ACTIONS)[0]

    def predict(self, obs: np.ndarray, mask: np.ndarray, deterministic: bool = True) -> int:
        """The greedy action (``deterministic``), as ``model.predict`` with the mask gives it;
        sampling goes through ``action_probs`` (the episode's stream), not here."""
        if not deterministic:
            raise ValueError("Sb3Policy.predict samples nothing: draw from action_probs")
        if self.maskable:
            dist = self._distribution(obs, mask)
            return int(dist.get_actions(deterministic=True).reshape(-1)[0])
        return int(np.argmax(self.action_probs(obs, mask)))


def load_sb3(path: Path, feature_names: Sequence[str]) -> Sb3Policy:
    """Load a saved SB3 model (on the CPU) that fits an observation of ``feature_names``."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path}: not found")
    algo = sb3_algorithm(path)
    try:
        model = algo.load(path, device="cpu")
    except (OSError, KeyError, ValueError, RuntimeError, TypeError, zipfile.BadZipFile) as e:
        raise CheckpointError(f"checkpoint {path}: cannot load it as {algo.__name__} "
                              f"({type(e).__name__})") from None
    problem = _space_problem(model, len(feature_names))
    if problem:
        raise CheckpointError(f"checkpoint {path}: the model does not fit the scenario: {problem}")
    return Sb3Policy(model)
