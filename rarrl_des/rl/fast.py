"""The numpy fast paths behind ``OrchestrationPolicy``: the same answers, cheaper.

``NumpyActor`` makes deterministic decisions (the factored order: think vs act, then role,
then level, over the feasible actions: ``factored_choice``) and
``RolloutSampler`` samples masked actions and values for the trainers' rollouts; both read the
policy's current weights (a ``pool`` history encoder folded into the first layer) and are
tested for equality against the torch reference (``OrchestrationPolicy.joint_logits``,
``act``, ``value``) in tests/test_fast_paths.py.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from rarrl_des.sim.actions import N_ACTIONS, N_LEVELS, N_ROLES, N_THINK

#: The torch ``OrchestrationPolicy`` these read (not imported: ``networks`` imports this module).
OrchestrationPolicy = Any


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


def factored_choice(scores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The deterministic decision in the factored order, and its margin, for rows of masked
    joint log-scores [B, 7] (any per-row constant; infeasible at -inf; ACT at 0, then
    THINK(role r, level l) at ``1 + N_LEVELS * r + l``):

    1. think iff the feasible THINKs' total probability exceeds ACT's (a tie acts);
    2. then the role with the largest feasible probability (its feasible levels summed);
    3. then that role's feasible level of larger probability.

    ``margin``: the smallest log-probability gap among the comparisons that decided (inf where
    nothing was close); callers leave rows with a margin below their tolerance to the torch
    reference (``OrchestrationPolicy.factored_mode``), so float32 rounding never flips one.
    """
    scores = np.asarray(scores, dtype=np.float64)
    n = len(scores)
    rows = np.arange(n)
    # in probabilities relative to the row's best (ACT is finite, so the best is): fewer and
    # cheaper numpy calls than log-sum-exps, the same decisions up to rounding, which the
    # margin (in log-probability) leaves to the reference
    p = np.exp(scores - scores.max(axis=1, keepdims=True))
    thinks = p[:, 1:].reshape(n, N_ROLES, N_LEVELS)
    by_role = thinks.sum(axis=2)  # [B, roles]
    total = by_role.sum(axis=1)
    think = total > p[:, 0]
    role = by_role.argmax(axis=1)
    ranked = np.sort(by_role, axis=1)
    levels = thinks[rows, role]  # [B, levels]
    level = (levels[:, 1] > levels[:, 0]).astype(np.int64)  # (the first on a tie)
    with np.errstate(divide="ignore", invalid="ignore"):
        log = np.log
        margin = np.abs(log(total) - log(p[:, 0]))
        role_gap = log(ranked[:, -1]) - log(ranked[:, -2])
        level_gap = np.abs(log(levels[:, 0]) - log(levels[:, 1]))
    # fmin ignores NaN (a gap between two zeros); a row with no feasible THINK has margin inf
    margin = np.where(think, np.fmin(margin, np.fmin(role_gap, level_gap)), margin)
    margin[np.isnan(margin)] = np.inf
    actions = np.where(think, 1 + N_LEVELS * role + level, 0)
    return actions, margin


class NumpyActor:
    """The deterministic (factored-order) decision of an ``OrchestrationPolicy``, in numpy.

    One decision in torch runs some 25 small operators at batch size 1, each paying torch's
    dispatch overhead; this runs 4 matrix-vector products. The history encoder is folded into
    the first layer (``pool``: the mean over the k pairs is linear, so each pair's columns get
    ``W / k``), and the factored-order decision (``factored_choice``) needs neither the
    ``log_softmax`` of the think head (common to all 7 actions) nor the renormalisation over
    the feasible actions.

    The float32 arithmetic differs from torch's in the last bits, so where any comparison of
    the decision is closer than ``tolerance`` (in log-probability) the decision is left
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
        arg, margin = factored_choice(scores)
        actions = arg.tolist()
        for i in np.flatnonzero(margin < self.tolerance).tolist():
            self.fallbacks += 1
            actions[i] = self.policy.predict(obs[i], masks[i], deterministic=True)
        return actions

    def decide(self, obs: np.ndarray, feasible: Sequence[bool]) -> int:
        """The factored-order decision for one observation; ``feasible``: 7 bools."""
        self.decisions += 1
        t0, t1, r0, r1, r2, l0, l1 = self.head(obs).tolist()
        m = max(r0, r1, r2)
        lse_r = m + math.log(math.exp(r0 - m) + math.exp(r1 - m) + math.exp(r2 - m))
        m = max(l0, l1)
        lse_l = m + math.log(math.exp(l0 - m) + math.exp(l1 - m))
        base = t1 - lse_r - lse_l
        scores = (t0, base + r0 + l0, base + r0 + l1, base + r1 + l0, base + r1 + l1,
                  base + r2 + l0, base + r2 + l1)
        ninf = -math.inf
        # the factored order of ``factored_choice``, on plain floats (one row)
        by_role = []
        for r in range(N_ROLES):
            a, b = (scores[1 + 2 * r] if feasible[1 + 2 * r] else ninf,
                    scores[2 + 2 * r] if feasible[2 + 2 * r] else ninf)
            by_role.append((_lae(a, b), a, b))
        total = _lae(_lae(by_role[0][0], by_role[1][0]), by_role[2][0])
        margin = abs(total - t0) if total != ninf else math.inf
        if total > t0:
            role = max(range(N_ROLES), key=lambda r: (by_role[r][0], -r))
            others = [by_role[r][0] for r in range(N_ROLES) if r != role]
            margin = min(margin, by_role[role][0] - max(others))
            _, a, b = by_role[role]
            if a != ninf and b != ninf:
                margin = min(margin, abs(a - b))
            action = 1 + N_LEVELS * role + (1 if b > a else 0)
        else:
            action = 0
        if margin < self.tolerance:
            self.fallbacks += 1
            return self.policy.predict(obs, np.asarray(feasible, dtype=bool), deterministic=True)
        return action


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


def _lae(a: float, b: float) -> float:
    """log(exp(a) + exp(b)) of two floats (-inf allowed)."""
    if a == -math.inf:
        return b
    if b == -math.inf:
        return a
    m = max(a, b)
    return m + math.log1p(math.exp(-abs(a - b)))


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
