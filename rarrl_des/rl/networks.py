"""Actor-critic network with a factored, conditional, masked 7-action head.

The actor outputs three groups of logits: think-vs-act (2), role set (3) and level (2). The
joint log-probability over the 7 actions of ``sim.actions`` is

    log p(ACT)             = log p(act)
    log p(THINK(r, level)) = log p(think) + log p(r) + log p(level)

Infeasible actions get ``-inf`` on the joint, which is renormalised with ``logsumexp``, so the
masked distribution sums to 1 and a masked action has probability exactly 0.

The observation may contain a contiguous history slice of ``k`` action-outcome pairs
(``HistorySpec``); each of the actor and the critic encodes it with its own encoder (mean pool,
GRU over the pairs in stored order, or flat pass-through) and concatenates the result with the
rest of the observation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from rarrl_des.rl import kernels
from rarrl_des.rl.greedy import NumpyActor
from rarrl_des.sim.actions import N_THINK, TABLE, ActionTable

EncoderKind = Literal["pool", "gru", "flat"]
ENCODERS: tuple[str, ...] = ("pool", "gru", "flat")


@dataclass(frozen=True)
class HistorySpec:
    """Where the history lies in the observation: ``k`` pairs of ``pair_dim`` floats from ``offset``."""

    offset: int
    k: int
    pair_dim: int

    @property
    def size(self) -> int:
        return self.k * self.pair_dim

    @classmethod
    def coerce(cls, spec: Any) -> HistorySpec | None:
        """Accept a HistorySpec, any object with offset/k/pair_dim, a mapping, a 3-tuple or None."""
        if spec is None or isinstance(spec, HistorySpec):
            return spec
        if isinstance(spec, dict):
            return cls(int(spec["offset"]), int(spec["k"]), int(spec["pair_dim"]))
        if isinstance(spec, (tuple, list)):
            offset, k, pair_dim = spec
            return cls(int(offset), int(k), int(pair_dim))
        return cls(int(spec.offset), int(spec.k), int(spec.pair_dim))


@dataclass(frozen=True)
class NetworkConfig:
    """Everything needed to rebuild an ``OrchestrationPolicy`` (stored in checkpoints)."""

    obs_dim: int
    history: HistorySpec | None = None
    encoder: str = "pool"
    actor_hidden: tuple[int, ...] = (256, 256, 256)
    critic_hidden: tuple[int, ...] = (256, 256, 256)
    gru_hidden: int = 64

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["actor_hidden"] = list(self.actor_hidden)
        d["critic_hidden"] = list(self.critic_hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> NetworkConfig:
        return cls(
            obs_dim=int(d["obs_dim"]),
            history=HistorySpec.coerce(d.get("history")),
            encoder=str(d.get("encoder", "pool")),
            actor_hidden=tuple(int(h) for h in d.get("actor_hidden", (256, 256, 256))),
            critic_hidden=tuple(int(h) for h in d.get("critic_hidden", (256, 256, 256))),
            gru_hidden=int(d.get("gru_hidden", 64)),
        )


def layer_init(layer: nn.Linear, gain: float) -> nn.Linear:
    """Orthogonal weights with ``gain``, zero bias (the standard PPO initialisation)."""
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


def mlp(in_dim: int, hidden: Sequence[int]) -> nn.Sequential:
    """Hidden layers with ReLU, orthogonal init with gain sqrt(2).

    ReLU works in place on the Linear output (autograd keeps what it needs: the layer input
    for the Linear, the ReLU output for the ReLU), saving one allocation per layer.
    """
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [layer_init(nn.Linear(in_dim, h), math.sqrt(2)), nn.ReLU(inplace=True)]
        in_dim = h
    return nn.Sequential(*layers)


class HistoryEncoder(nn.Module):
    """Splits the observation into (history, rest) and returns ``cat(encode(history), rest)``."""

    def __init__(self, obs_dim: int, history: HistorySpec | None, kind: str, gru_hidden: int):
        super().__init__()
        if kind not in ENCODERS:
            raise ValueError(f"history encoder must be one of {ENCODERS}, got {kind!r}")
        self.history, self.kind = history, kind
        self.gru: nn.GRU | None = None
        if history is None:
            self.out_dim = obs_dim
            return
        if history.k < 1 or history.pair_dim < 1 or history.offset < 0:
            raise ValueError(f"invalid history spec {history}")
        if history.offset + history.size > obs_dim:
            raise ValueError(f"history {history} does not fit in an observation of {obs_dim}")
        self._lo, self._hi = history.offset, history.offset + history.size
        rest = obs_dim - history.size
        if kind == "pool":
            self.out_dim = history.pair_dim + rest
        elif kind == "flat":
            self.out_dim = history.size + rest
        else:
            self.gru = nn.GRU(history.pair_dim, gru_hidden, batch_first=True)
            for name, p in self.gru.named_parameters():
                if "weight" in name:
                    nn.init.orthogonal_(p)
                else:
                    nn.init.zeros_(p)
            self.out_dim = gru_hidden + rest

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        h = self.history
        if h is None or self.kind == "flat":
            return obs
        pairs = obs[:, self._lo : self._hi].reshape(-1, h.k, h.pair_dim)
        if self.kind == "pool":
            enc = pairs.mean(dim=1)
        else:
            enc = self.gru(pairs)[1][0]
        return torch.cat((enc, obs[:, : self._lo], obs[:, self._hi :]), dim=1)


#: ``think_prior`` names: the initial P(think) of the factored head. "even": 1/2 (its zero-bias
#: start); "uniform": 6/7, so that the initial joint is uniform over the 7 actions, as a flat
#: 7-way categorical (SB3's) starts.
THINK_PRIORS = {"even": 0.5, "uniform": 6.0 / 7.0}


def set_think_prior(policy: OrchestrationPolicy, p_think: float) -> None:
    """Set the think-vs-act head's biases so that a fresh policy thinks with probability
    ``p_think`` (its head weights are near 0: gain 0.01); 1/2 leaves the zero biases as they are."""
    if p_think == 0.5:
        return
    with torch.no_grad():
        policy.policy_head.bias[0] = 0.0
        policy.policy_head.bias[1] = math.log(p_think / (1.0 - p_think))
    policy.weights_changed()


class OrchestrationPolicy(nn.Module):
    """Separate actor and critic MLPs; factored masked 7-action head; scalar value.

    ``table``: the action layout the head is built for (``sim.actions.TABLE``, the world's;
    another shape only in tests of the fast paths' generality: checkpoints refuse it).
    """

    def __init__(
        self,
        obs_dim: int,
        history: HistorySpec | Any | None = None,
        encoder: str = "pool",
        actor_hidden: Sequence[int] = (256, 256, 256),
        critic_hidden: Sequence[int] = (256, 256, 256),
        gru_hidden: int = 64,
        table: ActionTable = TABLE,
    ):
        super().__init__()
        self.table = table
        #: Bumped whenever the parameters may have changed (``weights_changed``): the numpy
        #: copy of ``fast_actor`` is rebuilt when it no longer matches.
        self.weights_revision = 0
        self.config = NetworkConfig(
            obs_dim=int(obs_dim),
            history=HistorySpec.coerce(history),
            encoder=encoder,
            actor_hidden=tuple(int(h) for h in actor_hidden),
            critic_hidden=tuple(int(h) for h in critic_hidden),
            gru_hidden=int(gru_hidden),
        )
        c = self.config
        self.actor_encoder = HistoryEncoder(c.obs_dim, c.history, c.encoder, c.gru_hidden)
        self.critic_encoder = HistoryEncoder(c.obs_dim, c.history, c.encoder, c.gru_hidden)
        self.actor = mlp(self.actor_encoder.out_dim, c.actor_hidden)
        self.critic = mlp(self.critic_encoder.out_dim, c.critic_hidden)
        a_out = c.actor_hidden[-1] if c.actor_hidden else self.actor_encoder.out_dim
        v_out = c.critic_hidden[-1] if c.critic_hidden else self.critic_encoder.out_dim
        # One linear layer holds the three heads: [think(2) | roles(3) | level(2)].
        self.policy_head = layer_init(nn.Linear(a_out, table.head_size), 0.01)
        self.value_head = layer_init(nn.Linear(v_out, 1), 1.0)

    @classmethod
    def from_config(cls, config: NetworkConfig) -> OrchestrationPolicy:
        return cls(
            config.obs_dim,
            config.history,
            config.encoder,
            config.actor_hidden,
            config.critic_hidden,
            config.gru_hidden,
        )

    # -- distribution -------------------------------------------------------------------------

    def factored_logits(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Unnormalised (think-vs-act [B,2], roles [B,3], level [B,2]) logits."""
        out = self.policy_head(self.actor(self.actor_encoder(obs)))
        roles_end = N_THINK + self.table.n_roles
        return out[:, :N_THINK], out[:, N_THINK:roles_end], out[:, roles_end:]

    def joint_logits(self, obs: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """Normalised masked log-probabilities over the 7 actions, shape [B, 7]."""
        think, roles, level = self.factored_logits(obs)
        lt = torch.log_softmax(think, dim=-1)
        lr = torch.log_softmax(roles, dim=-1)
        ll = torch.log_softmax(level, dim=-1)
        think_joint = lt[:, 1:2, None] + lr[:, :, None] + ll[:, None, :]  # [B, roles, levels]
        joint = torch.cat((lt[:, :1], think_joint.reshape(-1, self.table.n_actions - 1)), dim=1)
        if mask is not None:  # renormalise over the feasible actions (ACT always is one)
            joint = torch.log_softmax(joint.masked_fill(~mask, -math.inf), dim=-1)
        return joint

    def forward(
        self, obs: torch.Tensor, mask: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(joint_logits [B, 7], value [B])``."""
        return self.joint_logits(obs, mask), self.value(obs)

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """State value, shape [B]."""
        return self.value_head(self.critic(self.critic_encoder(obs))).squeeze(-1)

    @staticmethod
    def entropy_of(joint: torch.Tensor) -> torch.Tensor:
        """Entropy of a normalised (possibly masked) joint: masked actions contribute 0."""
        finite = torch.isfinite(joint)
        return -(joint.exp() * joint.masked_fill(~finite, 0.0)).sum(-1)

    def act(
        self,
        obs: torch.Tensor,
        mask: torch.Tensor | None = None,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Sample (or take the mode of) the masked joint: ``(action [B], logp [B], value [B])``."""
        joint = self.joint_logits(obs, mask)
        if deterministic:
            action = self.factored_mode(joint, self.table)
        else:
            action = self.sample(joint, generator)
        logp = joint.gather(1, action[:, None]).squeeze(-1)
        return action, logp, self.value(obs)

    @staticmethod
    def factored_mode(joint: torch.Tensor, table: ActionTable = TABLE) -> torch.Tensor:
        """The deterministic decision [B] from the masked joint [B, 7], in the factored order:
        think iff the feasible THINKs' probability exceeds ACT's (a tie acts), then the role
        of largest feasible probability (levels summed), then its feasible level of larger
        probability (the first on ties). Not the joint argmax: a policy may put most of its
        mass on thinking spread over several THINKs and still have ACT as the single most
        likely action."""
        n = joint.shape[0]
        thinks = joint[:, 1:].reshape(n, table.n_roles, table.n_levels)
        by_role = torch.logsumexp(thinks, dim=2)
        think = torch.logsumexp(by_role, dim=1) > joint[:, 0]
        role = by_role.argmax(dim=1)
        level = thinks[torch.arange(n), role].argmax(dim=1)
        index = torch.tensor(table.index)[role, level]
        return torch.where(think, index, torch.zeros_like(role))

    @staticmethod
    def sample(joint: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Gumbel-max sampling from log-probabilities [B, 7]; a masked (-inf) action never wins.

        ``u`` in [0, 1) keeps ``-log(u) > 0``, so the Gumbel noise ``-log(-log(u))`` is finite or
        -inf (u == 0) and ``joint + noise`` is never NaN. Faster than ``torch.multinomial``
        for small batches, which validates its input on every call.
        """
        u = torch.rand(joint.shape, generator=generator, dtype=joint.dtype)
        return (joint - torch.log(-torch.log(u))).argmax(dim=-1)

    def evaluate_actions(
        self, obs: torch.Tensor, mask: torch.Tensor | None, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(logp [B], entropy [B], value [B])`` of given actions under the masked joint."""
        joint = self.joint_logits(obs, mask)
        logp = joint.gather(1, actions.long()[:, None]).squeeze(-1)
        return logp, self.entropy_of(joint), self.value(obs)

    @torch.inference_mode()
    def predict(
        self, obs: np.ndarray, mask: np.ndarray | None = None, deterministic: bool = True
    ) -> int:
        """One action for one observation (numpy in, int out), e.g. inside a Decider."""
        o = torch.as_tensor(np.asarray(obs, dtype=np.float32)).reshape(1, -1)
        m = None if mask is None else torch.as_tensor(np.asarray(mask, dtype=bool)).reshape(1, -1)
        joint = self.joint_logits(o, m)
        if deterministic:
            return int(self.factored_mode(joint, self.table).item())
        return int(self.sample(joint).item())

    def fast_actor(self) -> NumpyActor | None:
        """A numpy copy of the actor for deterministic decisions (None for a GRU encoder).

        In eval mode it is made once and reused until ``weights_revision`` changes (entering
        eval mode, ``load_state_dict`` and ``weights_changed`` bump it). In training mode,
        where every optimiser step changes the weights, each call makes a fresh copy.
        """
        if self.actor_encoder.kind == "gru" and self.actor_encoder.history is not None:
            return None
        cached = self.__dict__.get("_fast_actor")
        if cached is None or self.training or cached.revision != self.weights_revision:
            cached = self.__dict__["_fast_actor"] = NumpyActor(self, kernels=kernel_choices())
        return cached

    def weights_changed(self) -> None:
        """Say that the parameters were changed in place (outside ``load_state_dict`` and a
        trainer's training mode): ``fast_actor`` then makes a new copy."""
        self.weights_revision += 1

    def train(self, mode: bool = True) -> OrchestrationPolicy:
        """``nn.Module.train`` (``eval()`` is ``train(False)``); the weights may have changed."""
        self.weights_changed()
        return super().train(mode)

    def load_state_dict(self, state_dict: Any, strict: bool = True, assign: bool = False) -> Any:
        """``nn.Module.load_state_dict``; the weights changed."""
        out = super().load_state_dict(state_dict, strict=strict, assign=assign)
        self.weights_changed()
        return out

    @torch.inference_mode()
    def action_probs(self, obs: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Probabilities over the 7 actions for a batch (or one) of numpy observations."""
        o = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        o = o.reshape(-1, self.config.obs_dim)
        m = (
            None
            if mask is None
            else torch.as_tensor(np.asarray(mask, dtype=bool)).reshape(-1, self.table.n_actions)
        )
        p = self.joint_logits(o, m).exp().numpy()
        return p[0] if np.ndim(obs) == 1 else p


def kernel_choices() -> dict[str, str]:
    """The kernels of this machine (``rl.kernels.chosen``; calibrated on a policy of the default
    shape at the first call of a machine, cached)."""
    return kernels.chosen(OrchestrationPolicy)
