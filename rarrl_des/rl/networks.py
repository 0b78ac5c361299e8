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

from rarrl_des.sim.actions import N_ACTIONS, N_LEVELS, N_ROLES, N_THINK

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


class OrchestrationPolicy(nn.Module):
    """Separate actor and critic MLPs; factored masked 7-action head; scalar value."""

    def __init__(
        self,
        obs_dim: int,
        history: HistorySpec | Any | None = None,
        encoder: str = "pool",
        actor_hidden: Sequence[int] = (256, 256, 256),
        critic_hidden: Sequence[int] = (256, 256, 256),
        gru_hidden: int = 64,
    ):
        super().__init__()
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
        self.policy_head = layer_init(nn.Linear(a_out, N_THINK + N_ROLES + N_LEVELS), 0.01)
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
        return out[:, :N_THINK], out[:, N_THINK : N_THINK + N_ROLES], out[:, N_THINK + N_ROLES :]

    def joint_logits(self, obs: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """Normalised masked log-probabilities over the 7 actions, shape [B, 7]."""
        think, roles, level = self.factored_logits(obs)
        lt = torch.log_softmax(think, dim=-1)
        lr = torch.log_softmax(roles, dim=-1)
        ll = torch.log_softmax(level, dim=-1)
        think_joint = lt[:, 1:2, None] + lr[:, :, None] + ll[:, None, :]  # [B, roles, levels]
        joint = torch.cat((lt[:, :1], think_joint.reshape(-1, N_ROLES * N_LEVELS)), dim=1)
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
            action = joint.argmax(dim=-1)
        else:
            action = self.sample(joint, generator)
        logp = joint.gather(1, action[:, None]).squeeze(-1)
        return action, logp, self.value(obs)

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
            return int(joint.argmax(dim=-1).item())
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
            cached = self.__dict__["_fast_actor"] = NumpyActor(self)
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
            else torch.as_tensor(np.asarray(mask, dtype=bool)).reshape(-1, N_ACTIONS)
        )
        p = self.joint_logits(o, m).exp().numpy()
        return p[0] if np.ndim(obs) == 1 else p


def folded_layers(policy: OrchestrationPolicy, side: str) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The linear layers of the actor or the critic, head last, as float32 numpy arrays.

    Weights are (out, in) and read the raw observation: a ``pool`` history encoder is folded
    into the first layer (the mean over the k pairs is linear, so each pair's columns get
    ``W / k``). Raises ValueError for a GRU encoder (not linear).
    """
    enc = policy.actor_encoder if side == "actor" else policy.critic_encoder
    body = policy.actor if side == "actor" else policy.critic
    head = policy.policy_head if side == "actor" else policy.value_head
    linears = [m for m in body if isinstance(m, nn.Linear)] + [head]
    ws = [m.weight.detach().cpu().numpy().astype(np.float32) for m in linears]
    bs = [m.bias.detach().cpu().numpy().astype(np.float32) for m in linears]
    obs_dim, h = policy.config.obs_dim, enc.history
    if h is not None and enc.kind == "pool":
        first = ws[0]
        lo, hi, pd = h.offset, h.offset + h.size, h.pair_dim
        full = np.zeros((first.shape[0], obs_dim), dtype=np.float32)
        for j in range(h.k):
            full[:, lo + j * pd : lo + (j + 1) * pd] = first[:, :pd] / h.k
        full[:, :lo] = first[:, pd : pd + lo]
        full[:, hi:] = first[:, pd + lo :]
        ws[0] = full
    elif h is not None and enc.kind == "gru":
        raise ValueError("a GRU history encoder cannot be folded into a linear layer")
    elif ws[0].shape[1] != obs_dim:  # pragma: no cover - flat / no history: the obs itself
        raise ValueError(f"{side} input {ws[0].shape[1]} != observation {obs_dim}")
    return ws, bs


def _joint_map() -> np.ndarray:
    """[7, 7]: head outputs [t0, t1, r0, r1, r2, l0, l1] -> [t0, t1 + r_r + l_l (r, l)]."""
    m = np.zeros((N_THINK + N_ROLES + N_LEVELS, N_ACTIONS))
    m[0, 0] = 1.0
    for r in range(N_ROLES):
        for lv in range(N_LEVELS):
            a = 1 + N_LEVELS * r + lv
            m[1, a] = m[N_THINK + r, a] = m[N_THINK + N_ROLES + lv, a] = 1.0
    return m


_JOINT_MAP = _joint_map()


class NumpyActor:
    """The deterministic (argmax) decision of an ``OrchestrationPolicy``, in numpy.

    One decision in torch runs some 25 small operators at batch size 1, each paying torch's
    dispatch overhead; this runs 4 matrix-vector products. The history encoder is folded into
    the first layer (``pool``: the mean over the k pairs is linear, so each pair's columns get
    ``W / k``), and argmax of the masked joint needs neither the ``log_softmax`` of the think
    head (common to all 7 actions) nor the renormalisation over the feasible actions.

    The float32 arithmetic differs from torch's in the last bits, so where the best two
    feasible actions are closer than ``tolerance`` (in log-probability) the decision is left
    to the torch policy itself (``OrchestrationPolicy.predict``). The answers are therefore
    those of ``predict`` unless the two computations differ by more than ``tolerance / 2``,
    orders of magnitude above float32 rounding in a 3 x 256 network (the benchmarks check it
    on every decision of thousands of episodes).
    """

    def __init__(self, policy: OrchestrationPolicy, tolerance: float = 1e-3) -> None:
        ws, bs = folded_layers(policy, "actor")
        head_w, head_b = ws.pop(), bs.pop()
        # Row-major (out, in) for ``W @ x``; transposed copies for batches ``X @ W.T``.
        self.weights = [np.ascontiguousarray(w) for w in ws]
        self.biases = bs
        self.head_w, self.head_b = np.ascontiguousarray(head_w), head_b
        self.tolerance = float(tolerance)
        self.policy = policy
        self.fallbacks = 0  # decisions left to torch (near-ties)
        self.decisions = 0
        self.revision = policy.weights_revision  # the weights this copy was made from

    def head(self, obs: np.ndarray) -> np.ndarray:
        """The 7 head outputs [think(2) | roles(3) | level(2)] of one observation (float32)."""
        x = np.asarray(obs, dtype=np.float32)
        for w, b in zip(self.weights, self.biases, strict=True):
            x = w @ x
            x += b
            np.maximum(x, 0.0, out=x)
        return self.head_w @ x + self.head_b

    def decide_batch(self, obs: np.ndarray, masks: np.ndarray) -> list[int]:
        """``decide`` for a batch: obs [B, obs_dim] float32, masks [B, 7] bool.

        The matrix products run in torch (one thread, as set by the caller; numpy's BLAS
        may start threads of its own for a matrix this size), on the same folded weights.
        """
        n = len(obs)
        self.decisions += n
        tw = self.__dict__.get("_torch_weights")
        if tw is None:
            tw = self._torch_weights = (
                [torch.from_numpy(w) for w in self.weights], [torch.from_numpy(b) for b in self.biases],
                torch.from_numpy(self.head_w), torch.from_numpy(self.head_b))
        ws, bs, hw, hb = tw
        with torch.inference_mode():
            x = torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32))
            for w, b in zip(ws, bs, strict=True):
                x = torch.addmm(b, x, w.T).relu_()
            out = torch.addmm(hb, x, hw.T).numpy().astype(np.float64)
        # scores = [t0, t1 + r + l - lse(roles) - lse(levels)]: the joint up to a per-row
        # constant (the think head's log-sum-exp), as one linear map of the head outputs.
        lse = np.logaddexp(np.logaddexp(out[:, 2], out[:, 3]), out[:, 4])
        lse += np.logaddexp(out[:, 5], out[:, 6])
        scores = out @ _JOINT_MAP
        scores[:, 1:] -= lse[:, None]
        scores[~np.asarray(masks, dtype=bool)] = -math.inf
        rows = np.arange(n)
        arg = scores.argmax(axis=1)
        best = scores[rows, arg]
        scores[rows, arg] = -math.inf
        near = best - scores.max(axis=1) < self.tolerance
        actions = arg.tolist()
        for i in np.flatnonzero(near).tolist():
            self.fallbacks += 1
            actions[i] = self.policy.predict(obs[i], masks[i], deterministic=True)
        return actions

    def decide(self, obs: np.ndarray, feasible: Sequence[bool]) -> int:
        """argmax of the masked joint for one observation; ``feasible``: 7 bools."""
        self.decisions += 1
        t0, t1, r0, r1, r2, l0, l1 = self.head(obs).tolist()
        m = max(r0, r1, r2)
        lse_r = m + math.log(math.exp(r0 - m) + math.exp(r1 - m) + math.exp(r2 - m))
        m = max(l0, l1)
        lse_l = m + math.log(math.exp(l0 - m) + math.exp(l1 - m))
        base = t1 - lse_r - lse_l
        scores = (t0, base + r0 + l0, base + r0 + l1, base + r1 + l0, base + r1 + l1,
                  base + r2 + l0, base + r2 + l1)
        best = second = -math.inf
        arg = 0
        for a in range(N_ACTIONS):
            if feasible[a]:
                v = scores[a]
                if v > best:
                    best, second, arg = v, best, a
                elif v > second:
                    second = v
        if best - second < self.tolerance:
            self.fallbacks += 1
            return self.policy.predict(obs, np.asarray(feasible, dtype=bool), deterministic=True)
        return arg


def masked_log_joint(head: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """``OrchestrationPolicy.joint_logits`` from the 7 head outputs [B, 7], in float64 numpy.

    The joint before masking is ``head @ _JOINT_MAP`` less the log-sum-exps of the think head
    (common to all 7 actions, so left to the final normalisation) and of the role and level
    heads (common to the 6 THINKs); masking and the renormalisation over the feasible actions
    are one log-softmax of the row (ACT is always feasible: its maximum is finite).
    """
    head = np.asarray(head, dtype=np.float64)
    roles, level = head[:, N_THINK : N_THINK + N_ROLES], head[:, N_THINK + N_ROLES :]
    mr, ml = roles.max(axis=1, keepdims=True), level.max(axis=1, keepdims=True)
    sums = (np.exp(roles - mr).sum(axis=1, keepdims=True)
            * np.exp(level - ml).sum(axis=1, keepdims=True))
    joint = head @ _JOINT_MAP
    joint[:, 1:] -= mr + ml + np.log(sums)
    joint[~np.asarray(masks, dtype=bool)] = -math.inf
    m = joint.max(axis=1, keepdims=True)
    joint -= m + np.log(np.exp(joint - m).sum(axis=1, keepdims=True))
    return joint


#: ``RolloutSampler`` batches up to this many rows run their matrix products in numpy.
NUMPY_MAX_ROWS = 8


class RolloutSampler:
    """Masked sampling and values for the trainers' rollouts: ``OrchestrationPolicy.act`` and
    ``value`` for a batch of numpy observations, several times faster.

    A rollout step runs the actor and the critic on ``num_envs`` rows; in torch that is some
    45 small operators, each paying dispatch overhead that dwarfs its arithmetic. Here the
    history encoders are folded into the first layers (``folded_layers``), the actor's and the
    critic's first layers are one numpy matrix product, and the distribution over the 7
    actions and the Gumbel-max sample are a few numpy operations on [B, 7]. Made from the
    current parameters (rebuild it after an update); a GRU encoder falls back to the torch
    forward. Log-probabilities and values equal the torch ones up to float32 rounding.

    Sampling: ``argmax(log p + g)`` with Gumbel noise ``g = -log(-log(u))`` from ``rng``
    (``u`` kept above 0, so masked actions, at ``-inf``, never win); ``rng.random((B, 7))`` is
    ``B`` successive draws of 7, so batched and one-by-one sampling draw the same numbers.
    """

    def __init__(self, policy: OrchestrationPolicy, rng: np.random.Generator) -> None:
        self.policy, self.rng = policy, rng
        self._numpy: tuple | None = None
        self._torch: tuple | None = None
        try:
            aw, ab = folded_layers(policy, "actor")
            cw, cb = folded_layers(policy, "critic")
        except ValueError:  # GRU: the torch forward
            return
        # (in, out) copies: ``x @ W`` on contiguous weights is the fast BLAS case.
        self._numpy = (
            np.ascontiguousarray(np.concatenate((aw[0], cw[0])).T),
            np.concatenate((ab[0], cb[0])),
            aw[0].shape[0],
            [(np.ascontiguousarray(w.T), b) for w, b in zip(aw[1:], ab[1:], strict=True)],
            [(np.ascontiguousarray(w.T), b) for w, b in zip(cw[1:], cb[1:], strict=True)],
        )
        t = torch.from_numpy  # the same arrays, for batches above NUMPY_MAX_ROWS
        w0, b0, n, actor, critic = self._numpy
        self._torch = (t(w0), t(b0), n, [(t(w), t(b)) for w, b in actor],
                       [(t(w), t(b)) for w, b in critic])

    @staticmethod
    def _forward(x: Any, layers: tuple) -> tuple[Any, Any]:
        """The folded actor and critic on ``x`` (numpy arrays or torch tensors alike)."""
        w0, b0, n, actor, critic = layers
        h = x @ w0
        h += b0
        a, c = h[:, :n], h[:, n:]
        for w, b in actor:  # each layer after the first reads a ReLU of the last
            a = a.clip(min=0) @ w
            a += b
        for w, b in critic:
            c = c.clip(min=0) @ w
            c += b
        return a, c[:, 0]

    def heads(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(actor head outputs [B, 7] float32, values [B] float32)`` of observations [B, D].

        Up to ``NUMPY_MAX_ROWS`` rows the matrix products run in numpy, twice as fast as
        torch's there; above, in torch on the folded weights (one thread, as the trainers set
        it): numpy's BLAS (OpenBLAS) starts threads of its own for larger products, which on a
        busy 2-core machine made them 100x slower.
        """
        x = np.asarray(obs, dtype=np.float32)
        if self._numpy is None:
            p = self.policy
            with torch.inference_mode():
                t = torch.from_numpy(np.ascontiguousarray(x))
                return p.policy_head(p.actor(p.actor_encoder(t))).numpy(), p.value(t).numpy()
        if len(x) <= NUMPY_MAX_ROWS:
            return self._forward(x, self._numpy)
        with torch.inference_mode():
            a, c = self._forward(torch.from_numpy(np.ascontiguousarray(x)), self._torch)
            return a.numpy(), c.numpy()

    def value(self, obs: np.ndarray) -> np.ndarray:
        """State values [B] (float32)."""
        return self.heads(obs)[1]

    def noise(self, shape: tuple[int, int]) -> np.ndarray:
        """Gumbel noise for ``shape`` (B, 7)."""
        u = np.maximum(self.rng.random(shape), np.finfo(np.float64).tiny)
        return -np.log(-np.log(u))

    def act(self, obs: np.ndarray, masks: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(actions [B] int64, log-probabilities [B] float64, values [B] float32)``."""
        head, values = self.heads(obs)
        joint = masked_log_joint(head, masks)
        actions = (joint + self.noise(joint.shape)).argmax(axis=1)
        return actions, joint[np.arange(len(joint)), actions], values
