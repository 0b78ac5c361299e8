"""The numpy fast paths behind ``OrchestrationPolicy``: the same answers, cheaper.

``rl.greedy.NumpyActor`` makes deterministic decisions (the factored order: think vs act, then
role, then level, over the feasible actions: ``rl.greedy.factored_choice``) and
``RolloutSampler`` samples masked actions and values for the trainers' rollouts; both read the
policy's current weights (a ``pool`` history encoder folded into the first layer) and are
tested for equality against the torch reference (``OrchestrationPolicy.joint_logits``,
``act``, ``value``) in tests/test_fast_paths.py.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import nn

from rarrl_des.sim.actions import N_THINK, TABLE, ActionTable

#: The torch ``OrchestrationPolicy`` these read (not imported: ``networks`` imports this module).
OrchestrationPolicy = Any


def folded_layers(policy: OrchestrationPolicy, side: str,
                  dtype: type = np.float32) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The linear layers of the actor or the critic, head last, as ``dtype`` numpy arrays.

    Weights are (out, in) and read the raw observation: a ``pool`` history encoder is folded
    into the first layer (the mean over the k pairs is linear, so each pair's columns get
    ``W / k``). Raises ValueError for a GRU encoder (not linear).
    """
    enc = policy.actor_encoder if side == "actor" else policy.critic_encoder
    body = policy.actor if side == "actor" else policy.critic
    head = policy.policy_head if side == "actor" else policy.value_head
    linears = [m for m in body if isinstance(m, nn.Linear)] + [head]
    ws = [m.weight.detach().cpu().numpy().astype(dtype) for m in linears]
    bs = [m.bias.detach().cpu().numpy().astype(dtype) for m in linears]
    obs_dim, h = policy.config.obs_dim, enc.history
    if h is not None and enc.kind == "pool":
        first = ws[0]
        lo, hi, pd = h.offset, h.offset + h.size, h.pair_dim
        full = np.zeros((first.shape[0], obs_dim), dtype=dtype)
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


def joint_map(table: ActionTable = TABLE) -> np.ndarray:
    """[head, actions]: head outputs [t0, t1, r_0.., l_0..] -> [t0, t1 + r_r + l_l (r, l)]."""
    m = np.zeros((table.head_size, table.n_actions))
    m[0, 0] = 1.0
    for r, row in enumerate(table.index):
        for lv, a in enumerate(row):
            m[1, a] = m[N_THINK + r, a] = m[N_THINK + table.n_roles + lv, a] = 1.0
    return m


_JOINT_MAP = joint_map()


def masked_log_joint(head: np.ndarray, masks: np.ndarray, table: ActionTable = TABLE) -> np.ndarray:
    """``OrchestrationPolicy.joint_logits`` from the 7 head outputs [B, 7], in float64 numpy.

    The joint before masking is ``head @ _JOINT_MAP`` less the log-sum-exps of the think head
    (common to all 7 actions, so left to the final normalisation) and of the role and level
    heads (common to the 6 THINKs); masking and the renormalisation over the feasible actions
    are one log-softmax of the row (ACT is always feasible: its maximum is finite).
    """
    head = np.asarray(head, dtype=np.float64)
    end = N_THINK + table.n_roles
    roles, level = head[:, N_THINK:end], head[:, end:]
    mr, ml = roles.max(axis=1, keepdims=True), level.max(axis=1, keepdims=True)
    sums = (np.exp(roles - mr).sum(axis=1, keepdims=True)
            * np.exp(level - ml).sum(axis=1, keepdims=True))
    joint = head @ (_JOINT_MAP if table is TABLE else joint_map(table))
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
        joint = masked_log_joint(head, masks, self.policy.table)
        actions = (joint + self.noise(joint.shape)).argmax(axis=1)
        return actions, joint[np.arange(len(joint)), actions], values
