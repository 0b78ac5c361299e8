"""The deterministic (factored-order) decision of an ``OrchestrationPolicy`` in numpy.

``factored_choice`` is the rule on rows of masked joint scores, ``NumpyActor`` the decision of
one observation (``decide``) or a batch (``decide_batch``) on the policy's folded weights
(``rl.fast.folded_layers``), with the same answers as the torch reference
(``OrchestrationPolicy.predict``; tests/test_fast_paths.py). A decision whose float32 margin
is below ``tolerance`` (a near-tie) is recomputed exactly (``NumpyActor.near_tie``: float64 on
the same weights); torch decides only what even that leaves too close to call.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from rarrl_des.rl.fast import _JOINT_MAP, folded_layers, joint_map
from rarrl_des.sim.actions import N_THINK, TABLE, ActionTable

#: The torch ``OrchestrationPolicy`` these read (not imported: ``networks`` imports this module).
OrchestrationPolicy = Any

#: float32's unit roundoff.
U32 = 2.0**-24
#: The exact path's margin must exceed twice this many times the row's estimated float32
#: error in log-probability: 4 x its float32 head's error (against its float64 one) plus the
#: rounding of float32 log-probabilities of the row's size. Torch's largest error on 2,000
#: random rows of each of three policies was 0.1-0.25 of the largest estimate.
EXACT_SAFETY = 16.0


def factored_choice(scores: np.ndarray, table: ActionTable = TABLE) -> tuple[np.ndarray, np.ndarray]:
    """The deterministic decision in the factored order, and its margin, for rows of masked
    joint log-scores [B, actions] (any per-row constant; infeasible at -inf; the layout of
    ``table``):

    1. think iff the feasible THINKs' total probability exceeds ACT's (a tie acts);
    2. then the role with the largest feasible probability (its feasible levels summed);
    3. then that role's feasible level of largest probability (the first on a tie).

    ``margin``: the smallest log-probability gap among the comparisons that decided (inf where
    nothing was close); callers recompute rows with a margin below their tolerance exactly
    (``NumpyActor.near_tie``), so float32 rounding never flips one.
    """
    scores = np.asarray(scores, dtype=np.float64)
    n = len(scores)
    rows = np.arange(n)
    # in probabilities relative to the row's best (ACT is finite, so the best is): fewer and
    # cheaper numpy calls than log-sum-exps, the same decisions up to rounding, which the
    # margin (in log-probability) leaves to the exact path
    p = np.exp(scores - scores.max(axis=1, keepdims=True))
    thinks = p[:, 1:].reshape(n, table.n_roles, table.n_levels)
    by_role = thinks.sum(axis=2)  # [B, roles]
    total = by_role.sum(axis=1)
    think = total > p[:, 0]
    role = by_role.argmax(axis=1)
    levels = thinks[rows, role]  # [B, levels]
    level = levels.argmax(axis=1)  # (the first on a tie)
    with np.errstate(divide="ignore", invalid="ignore"):
        log = np.log
        margin = np.abs(log(total) - log(p[:, 0]))
        role_gap, level_gap = _top_gap(by_role), _top_gap(levels)
    # fmin ignores NaN (a gap between two zeros); a row with no feasible THINK has margin inf
    margin = np.where(think, np.fmin(margin, np.fmin(role_gap, level_gap)), margin)
    margin[np.isnan(margin)] = np.inf
    actions = np.where(think, np.asarray(table.index)[role, level], 0)
    return actions, margin


def _top_gap(p: np.ndarray) -> np.ndarray:
    """log(largest) - log(second largest) of each row of probabilities (inf with one column)."""
    if p.shape[1] < 2:
        return np.full(len(p), np.inf)
    ranked = np.sort(p, axis=1)
    return np.log(ranked[:, -1]) - np.log(ranked[:, -2])


def _lae(a: float, b: float) -> float:
    """log(exp(a) + exp(b)) of two floats (-inf allowed)."""
    if a == -math.inf:
        return b
    if b == -math.inf:
        return a
    m = max(a, b)
    return m + math.log1p(math.exp(-abs(a - b)))


def _lse(xs: Sequence[float]) -> float:
    """log(sum(exp(x))) of finite floats."""
    m = max(xs)
    return m + math.log(sum(math.exp(x - m) for x in xs))


def _gap(xs: Sequence[float]) -> float:
    """Largest minus second largest of the finite values (inf with fewer than two)."""
    finite = sorted(x for x in xs if x != -math.inf)
    return finite[-1] - finite[-2] if len(finite) > 1 else math.inf


def _row_decision(head: Sequence[float], feasible: Sequence[bool],
                  table: ActionTable) -> tuple[int, float]:
    """(action, margin) of one row of head outputs, on plain floats: ``factored_choice``."""
    ninf = -math.inf
    nr = table.n_roles
    t0, t1 = head[0], head[1]
    roles, levels = head[N_THINK : N_THINK + nr], head[N_THINK + nr :]
    base = t1 - _lse(roles) - _lse(levels)
    by_role = []
    for r, row in enumerate(table.index):
        scores = [base + roles[r] + levels[lv] if feasible[a] else ninf
                  for lv, a in enumerate(row)]
        total_r = scores[0]
        for x in scores[1:]:
            total_r = _lae(total_r, x)
        by_role.append((total_r, scores))
    total = by_role[0][0]
    for r in range(1, nr):
        total = _lae(total, by_role[r][0])
    margin = abs(total - t0) if total != ninf else math.inf
    if not total > t0:
        return 0, margin
    role = max(range(nr), key=lambda r: (by_role[r][0], -r))
    margin = min(margin, _gap([b for b, _ in by_role]))
    scores = by_role[role][1]
    level = max(range(len(scores)), key=lambda lv: (scores[lv], -lv))
    return table.index[role][level], min(margin, _gap(scores))


class NumpyActor:
    """The deterministic (factored-order) decision of an ``OrchestrationPolicy``, in numpy.

    One decision in torch runs some 25 small operators at batch size 1, each paying torch's
    dispatch overhead; this runs 4 matrix-vector products. The history encoder is folded into
    the first layer (``pool``: the mean over the k pairs is linear, so each pair's columns get
    ``W / k``), and the factored-order decision (``factored_choice``) needs neither the
    ``log_softmax`` of the think head (common to all actions) nor the renormalisation over
    the feasible actions.

    The float32 arithmetic differs from torch's in the last bits, so where any comparison of
    the decision is closer than ``tolerance`` (in log-probability) the row is recomputed in
    float64 on the same weights (``near_tie``), which decides unless even its margin is within
    ``EXACT_SAFETY`` times the row's float32 rounding; only then does torch decide
    (``OrchestrationPolicy.predict``: ``torch_fallbacks``). The answers are those of
    ``predict`` (tests/test_fast_paths.py, near-ties included).

    ``kernels``: the ways to compute it (``rl.kernels``: ``greedy`` "numpy" or "torch" for one
    decision, ``greedy_batch`` for the products of a batch); every way gives the same answers.
    """

    def __init__(self, policy: OrchestrationPolicy, tolerance: float = 1e-3,
                 kernels: dict[str, str] | None = None) -> None:
        ws, bs = folded_layers(policy, "actor")
        head_w, head_b = ws.pop(), bs.pop()
        # Row-major (out, in) for ``W @ x``; transposed copies for batches ``X @ W.T``.
        self.weights = [np.ascontiguousarray(w) for w in ws]
        self.biases = bs
        self.head_w, self.head_b = np.ascontiguousarray(head_w), head_b
        self.tolerance = float(tolerance)
        self.policy = policy
        self.table: ActionTable = policy.table
        self._map = _JOINT_MAP if self.table is TABLE else joint_map(self.table)
        kernels = kernels or {}
        self.torch_single = kernels.get("greedy", "numpy") == "torch"
        self.torch_batch = kernels.get("greedy_batch", "torch") == "torch"
        self.fallbacks = 0  # near-ties (margin below tolerance), recomputed by ``near_tie``
        self.torch_fallbacks = 0  # near-ties that only torch could settle
        self.decisions = 0
        self.revision = policy.weights_revision  # the weights this copy was made from
        self._exact: tuple[list[np.ndarray], list[np.ndarray]] | None = None

    def head(self, obs: np.ndarray) -> np.ndarray:
        """The head outputs [think(2) | roles | levels] of one observation (float32)."""
        x = np.asarray(obs, dtype=np.float32)
        for w, b in zip(self.weights, self.biases, strict=True):
            x = w @ x
            x += b
            np.maximum(x, 0.0, out=x)
        return self.head_w @ x + self.head_b

    def _batch_heads(self, obs: np.ndarray) -> np.ndarray:
        """[B, head] float64 head outputs of a batch, in torch or numpy (``greedy_batch``)."""
        x = np.ascontiguousarray(obs, dtype=np.float32)
        if not self.torch_batch:
            for w, b in zip(self.weights, self.biases, strict=True):
                x = x @ w.T
                x += b
                np.maximum(x, 0.0, out=x)
            return (x @ self.head_w.T + self.head_b).astype(np.float64)
        tw = self.__dict__.get("_torch_weights")
        if tw is None:
            tw = self._torch_weights = (
                [torch.from_numpy(w) for w in self.weights], [torch.from_numpy(b) for b in self.biases],
                torch.from_numpy(self.head_w), torch.from_numpy(self.head_b))
        ws, bs, hw, hb = tw
        with torch.inference_mode():
            t = torch.from_numpy(x)
            for w, b in zip(ws, bs, strict=True):
                t = torch.addmm(b, t, w.T).relu_()
            return torch.addmm(hb, t, hw.T).numpy().astype(np.float64)

    def decide_batch(self, obs: np.ndarray, masks: np.ndarray) -> list[int]:
        """``decide`` for a batch: obs [B, obs_dim] float32, masks [B, actions] bool.

        The matrix products run in torch (one thread, as set by the caller) or numpy
        (``greedy_batch``), on the same folded weights.
        """
        self.decisions += len(obs)
        out = self._batch_heads(obs)
        nr, end = self.table.n_roles, N_THINK + self.table.n_roles
        # scores = [t0, t1 + r + l - lse(roles) - lse(levels)]: the joint up to a per-row
        # constant (the think head's log-sum-exp), as one linear map of the head outputs.
        roles, levels = out[:, N_THINK:end], out[:, end:]
        if nr == 3 and levels.shape[1] == 2:  # the world's table: the pairwise form, cheaper
            lse = np.logaddexp(np.logaddexp(out[:, 2], out[:, 3]), out[:, 4])
            lse += np.logaddexp(out[:, 5], out[:, 6])
        else:
            lse = np.logaddexp.reduce(roles, axis=1) + np.logaddexp.reduce(levels, axis=1)
        scores = out @ self._map
        scores[:, 1:] -= lse[:, None]
        scores[~np.asarray(masks, dtype=bool)] = -math.inf
        arg, margin = factored_choice(scores, self.table)
        actions = arg.tolist()
        for i in np.flatnonzero(margin < self.tolerance).tolist():
            self.fallbacks += 1
            actions[i] = self.near_tie(obs[i], masks[i])
        return actions

    def decide(self, obs: np.ndarray, feasible: Sequence[bool]) -> int:
        """The factored-order decision for one observation; ``feasible``: a bool per action."""
        self.decisions += 1
        if self.torch_single:
            return self.policy.predict(obs, np.asarray(feasible, dtype=bool), deterministic=True)
        action, margin = _row_decision(self.head(obs).tolist(), feasible, self.table)
        if margin < self.tolerance:
            self.fallbacks += 1
            return self.near_tie(obs, feasible)
        return action

    def near_tie(self, obs: np.ndarray, feasible: Sequence[bool]) -> int:
        """A near-tie's decision, exactly: the row in float64 on the same (float32) weights.

        Its margin must exceed ``EXACT_SAFETY`` times the row's float32 error (this row's
        float32 head against the float64 one, in log-probability) plus the float32 rounding
        of log-probabilities of its size; torch decides the rest (an exact tie, or closer).
        """
        if self._exact is None:
            self._exact = folded_layers(self.policy, "actor", dtype=np.float64)
        ws, bs = self._exact
        x32 = np.asarray(obs, dtype=np.float32)
        x = x32.astype(np.float64)
        for w, b in zip(ws[:-1], bs[:-1], strict=True):
            x = np.maximum(w @ x + b, 0.0)
        z64 = ws[-1] @ x + bs[-1]
        z32 = self.head(x32).astype(np.float64)
        action, margin = _row_decision(z64.tolist(), feasible, self.table)
        # the compared log-probabilities move by at most 4x the largest head error of each
        # group (log-softmax is 2-Lipschitz, applied twice)
        err = np.abs(z32 - z64)
        nr = self.table.n_roles
        groups = err[:N_THINK].max() + err[N_THINK : N_THINK + nr].max() + err[N_THINK + nr :].max()
        scale = 2.0 * float(np.abs(z64).max()) + 4.0  # the log-probabilities' size
        if margin > 2.0 * EXACT_SAFETY * (4.0 * float(groups) + U32 * scale):
            return action
        self.torch_fallbacks += 1
        return self.policy.predict(obs, np.asarray(feasible, dtype=bool), deterministic=True)
