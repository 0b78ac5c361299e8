"""Checkpoints: ``policy.pt`` (state_dict only) plus a ``policy.json`` sidecar.

The sidecar (``CheckpointMeta``) records what the weights need to be used correctly: the
observation layout, the action layout, the network, the scenario hash, how it was trained and
the package versions. Both files are written atomically (temporary file + ``os.replace``); the
sidecar carries the SHA-256 of the weights so a truncated, swapped or half-written pair is
caught. Weights are read with ``torch.load(..., weights_only=True)``: a pickle that carries code
is refused, never run. Every problem on loading is a ``CheckpointError`` with a one-line message
that names the file and what does not fit.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import pickle
import platform
import re
from datetime import datetime, timezone
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from rarrl_des._io import atomic_write_bytes
from rarrl_des.errors import CheckpointError
from rarrl_des.rl.networks import HistorySpec, NetworkConfig, OrchestrationPolicy
from rarrl_des.sim.actions import ACTION_NAMES, N_ACTIONS, TABLE

#: Version of the checkpoint layout; bump when the sidecar or state_dict layout changes.
FORMAT_VERSION = 1
WEIGHTS_NAME, SIDECAR_NAME = "policy.pt", "policy.json"


def package_versions() -> dict[str, str]:
    """Versions of python, torch, numpy and rarrl_des (as recorded in a sidecar)."""
    try:
        ours = version("rarrl-des")
    except PackageNotFoundError:
        ours = "unknown"
    return {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "rarrl_des": ours,
    }


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


class HistoryMeta(BaseModel):
    """Where the history slice lies in the observation (see ``networks.HistorySpec``)."""

    model_config = ConfigDict(extra="forbid")
    offset: int = Field(ge=0)
    k: int = Field(ge=1)
    pair_dim: int = Field(ge=1)


class NetworkMeta(BaseModel):
    """The network shape beyond the observation: hidden sizes and history encoder."""

    model_config = ConfigDict(extra="forbid")
    encoder: str = "pool"
    actor_hidden: list[int]
    critic_hidden: list[int]
    gru_hidden: int = 64


class SelectionMeta(BaseModel):
    """Which update's weights a ``policy_best.pt`` holds: the one of the best validation
    return of its training (ties: the earlier), and that validation's means."""

    model_config = ConfigDict(extra="forbid")
    rule: str = "best_validation"
    update: int = Field(ge=1)
    global_step: int = Field(ge=0)
    val_return: float
    val_tsr: float
    val_tokens: float
    of_updates: int = Field(ge=1)
    """The updates the training ran (the last one's weights are ``policy.pt``)."""


class CheckpointMeta(BaseModel):
    """The ``policy.json`` sidecar."""

    model_config = ConfigDict(extra="forbid")
    format_version: int = FORMAT_VERSION
    obs_dim: int = Field(ge=1)
    obs_features: list[str] = Field(default_factory=list)
    history: HistoryMeta | None = None
    action_n: int = N_ACTIONS
    action_names: list[str] = Field(default_factory=lambda: list(ACTION_NAMES))
    network: NetworkMeta
    policy_kind: str = "ppo"
    """"ppo", "constrained_ppo", or an ablation name."""
    scenario_hash: str | None = None
    training_steps: int = Field(default=0, ge=0)
    seed: int | None = None
    versions: dict[str, str] = Field(default_factory=package_versions)
    created_at: str = Field(default_factory=_now)
    ppo_config: dict[str, Any] | None = None
    """The ``PPOConfig`` used for training (``PPOConfig.to_dict()``), for the record."""
    weights_sha256: str | None = None
    """Filled in by ``save_checkpoint``."""
    selection: SelectionMeta | None = None
    """``policy_best.json`` only: which update's weights these are (None: the last's)."""
    stopped_early_at_update: int | None = None
    """The update at which ``early_stop_patience`` ended the training (None: it ran to the end)."""

    @model_validator(mode="after")
    def _consistent(self) -> CheckpointMeta:
        if self.obs_features and len(self.obs_features) != self.obs_dim:
            raise ValueError(
                f"obs_features has {len(self.obs_features)} names for obs_dim {self.obs_dim}"
            )
        if len(self.action_names) != self.action_n:
            raise ValueError(
                f"action_names has {len(self.action_names)} names for action_n {self.action_n}"
            )
        return self

    @classmethod
    def for_policy(cls, policy: OrchestrationPolicy, **fields: Any) -> CheckpointMeta:
        """A sidecar whose observation and network spec are taken from ``policy``."""
        c = policy.config
        history = None if c.history is None else HistoryMeta(**vars(c.history))
        network = NetworkMeta(
            encoder=c.encoder,
            actor_hidden=list(c.actor_hidden),
            critic_hidden=list(c.critic_hidden),
            gru_hidden=c.gru_hidden,
        )
        return cls(obs_dim=c.obs_dim, history=history, network=network, **fields)

    def network_config(self) -> NetworkConfig:
        h = self.history
        return NetworkConfig(
            obs_dim=self.obs_dim,
            history=None if h is None else HistorySpec(h.offset, h.k, h.pair_dim),
            encoder=self.network.encoder,
            actor_hidden=tuple(self.network.actor_hidden),
            critic_hidden=tuple(self.network.critic_hidden),
            gru_hidden=self.network.gru_hidden,
        )


def checkpoint_paths(path: str | os.PathLike) -> tuple[Path, Path]:
    """``(weights, sidecar)``: ``x.pt``/``x.json`` as given, else ``DIR/policy.pt|json``."""
    p = Path(path)
    if p.suffix == ".pt":
        return p, p.with_suffix(".json")
    if p.suffix == ".json":
        return p.with_suffix(".pt"), p
    return p / WEIGHTS_NAME, p / SIDECAR_NAME


def save_checkpoint(
    path: str | os.PathLike, policy: OrchestrationPolicy, meta: CheckpointMeta
) -> tuple[Path, Path]:
    """Write ``policy.pt`` and ``policy.json`` atomically; return their paths."""
    if policy.table != TABLE:  # the sidecar has no table: it would load as the world's
        raise ValueError(f"a checkpoint holds a policy of the world's action table ({TABLE.n_roles}"
                         f" x {TABLE.n_levels}), not {policy.table.n_roles} x "
                         f"{policy.table.n_levels}")
    if meta.network_config() != policy.config:
        raise ValueError(
            f"checkpoint meta describes {meta.network_config()}, the policy is {policy.config}"
        )
    pt, sidecar = checkpoint_paths(path)
    pt.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().clone() for k, v in policy.state_dict().items()}
    buf = io.BytesIO()
    torch.save(state, buf)
    data = buf.getvalue()
    meta = meta.model_copy(update={"weights_sha256": hashlib.sha256(data).hexdigest()})
    atomic_write_bytes(pt, data)
    atomic_write_bytes(sidecar, (meta.model_dump_json(indent=2) + "\n").encode())
    return pt, sidecar


def _one_line(exc: BaseException, limit: int = 240) -> str:
    text = " ".join(line.strip() for line in str(exc).splitlines() if line.strip())
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _fmt(h: HistorySpec | None) -> str:
    return "none" if h is None else f"(offset={h.offset}, k={h.k}, pair_dim={h.pair_dim})"


def _pydantic_summary(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors()[:3]:
        loc = ".".join(str(x) for x in err["loc"]) or "(root)"
        parts.append(f"{loc}: {err['msg']}")
    more = len(exc.errors()) - 3
    return "; ".join(parts) + (f"; and {more} more" if more > 0 else "")


def read_checkpoint_meta(path: str | os.PathLike) -> CheckpointMeta:
    """The validated sidecar of a checkpoint (weights not read)."""
    _, sidecar = checkpoint_paths(path)
    if not sidecar.is_file():
        raise CheckpointError(f"checkpoint sidecar {sidecar}: file not found")
    try:
        raw = json.loads(sidecar.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CheckpointError(
            f"checkpoint sidecar {sidecar}: not valid JSON ({_one_line(e)})"
        ) from e
    if isinstance(raw, dict) and raw.get("format_version", FORMAT_VERSION) != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint sidecar {sidecar}: format_version {raw.get('format_version')!r}, "
            f"this rarrl-des reads version {FORMAT_VERSION}"
        )
    try:
        return CheckpointMeta.model_validate(raw)
    except ValidationError as e:
        raise CheckpointError(
            f"checkpoint sidecar {sidecar}: invalid ({_pydantic_summary(e)})"
        ) from e


def _check_fit(meta: CheckpointMeta, misfit: Any, obs_dim: int | None, scenario_hash: str | None,
               obs_features: list[str] | tuple[str, ...] | None, history: Any | None) -> None:
    """Raise ``misfit(reason)`` if the checkpoint was trained for another action set, other
    observations, another history layout or another scenario than the caller expects."""
    if meta.action_n != N_ACTIONS or list(meta.action_names) != list(ACTION_NAMES):
        raise misfit(
            f"trained for actions {meta.action_names}, this rarrl-des uses {list(ACTION_NAMES)}"
        )
    if obs_dim is not None and meta.obs_dim != obs_dim:
        raise misfit(
            f"trained on observations of {meta.obs_dim} features, this scenario gives {obs_dim}"
        )
    if obs_features is not None and meta.obs_features:
        expected = list(obs_features)
        if meta.obs_features != expected:
            diff = next((i for i, (a, b) in enumerate(zip(meta.obs_features, expected,
                                                          strict=False)) if a != b),
                        min(len(meta.obs_features), len(expected)))
            got = meta.obs_features[diff] if diff < len(meta.obs_features) else "<end>"
            want = expected[diff] if diff < len(expected) else "<end>"
            raise misfit(f"observation feature {diff} is {got!r}, this scenario has {want!r}")
    if history is not None:
        have_h, want_h = meta.network_config().history, HistorySpec.coerce(history)
        if have_h != want_h:
            raise misfit(f"history layout {_fmt(have_h)}, this scenario has {_fmt(want_h)}")
    if (scenario_hash is not None and meta.scenario_hash is not None
            and meta.scenario_hash != scenario_hash):
        raise misfit(f"trained on scenario hash {meta.scenario_hash}, this scenario is "
                     f"{scenario_hash}")


def _read_state(pt: Path, sidecar: Path, meta: CheckpointMeta, misfit: Any) -> dict:
    """The weights-only state_dict in ``pt``, checked against the sidecar's SHA-256; never
    unpickles anything but tensors."""
    try:
        data = pt.read_bytes()
    except OSError as e:
        raise misfit(f"cannot be read ({_one_line(e)})") from e
    if meta.weights_sha256 is not None and hashlib.sha256(data).hexdigest() != meta.weights_sha256:
        raise misfit(f"weights do not match the SHA-256 in {sidecar.name} (truncated or replaced)")
    try:
        state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        found = re.search(r"Unsupported global: GLOBAL (\S+)", str(e))
        reason = re.search(r"WeightsUnpickler error:\s*(.+?)\s*(?:\n\n|$)", str(e), re.S)
        if not found and reason:  # not a pickle of objects at all: a corrupt file
            raise misfit(f"not a readable weights-only state_dict (corrupt file: "
                         f"{' '.join(reason.group(1).split())})") from e
        what = f"it references {found.group(1)}" if found else _one_line(e)
        raise misfit(
            f"not a readable weights-only state_dict: refused to unpickle objects other than "
            f"tensors ({what}); nothing in it was run"
        ) from e
    except Exception as e:
        raise misfit(f"not a readable weights-only state_dict ({_one_line(e)})") from e
    if not isinstance(state, dict) or not all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()
    ):
        raise misfit("does not hold a state_dict (a mapping of names to tensors)")
    return state


def load_checkpoint(
    path: str | os.PathLike,
    expected_obs_dim: int | None = None,
    expected_scenario_hash: str | None = None,
    expected_obs_features: list[str] | tuple[str, ...] | None = None,
    expected_history: HistorySpec | Any | None = None,
) -> tuple[OrchestrationPolicy, CheckpointMeta]:
    """Rebuild the policy (eval mode, CPU) and check it fits what the caller expects."""
    pt, sidecar = checkpoint_paths(path)
    if not pt.is_file():
        raise CheckpointError(f"checkpoint {pt}: file not found")
    meta = read_checkpoint_meta(path)

    def misfit(what: str) -> CheckpointError:
        return CheckpointError(f"checkpoint {pt}: {what}")

    _check_fit(meta, misfit, expected_obs_dim, expected_scenario_hash, expected_obs_features,
               expected_history)
    state = _read_state(pt, sidecar, meta, misfit)
    try:
        policy = OrchestrationPolicy.from_config(meta.network_config())
        policy.load_state_dict(state, strict=True)
    except (RuntimeError, ValueError) as e:
        raise misfit(f"weights do not fit the network in {sidecar.name} ({_one_line(e)})") from e
    policy.eval()
    return policy, meta
