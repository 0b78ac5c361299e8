"""Tokens spent by one LLM call.

Two models share one interface (``draw``, ``worst_case``, ``mean_total``):

- ``TokenModel``: prompt tokens per role plus completion tokens capped at ``max_tokens``,
  calibrated so that a 512-token call uses 380 tokens on average (the paper's measurement);
- ``UnitCostModel``: the abstract tasks' cost, sampled in units from a range per role and
  level (paper appendix: 5-20 units) and mapped linearly to tokens.
"""

from __future__ import annotations

import math
from typing import Protocol

from rarrl_des.sim.rng import BlockStream

#: The paper's measurement: mean tokens per invocation at ``max_tokens`` 512.
PAPER_MEAN_TOTAL_AT_512 = 380.0
#: Tokens per unit of reasoning cost (kilo-tokens): the ``cost`` of the adapter's infos, of
#: episode statistics and of constrained PPO's limit.
COST_UNIT_TOKENS = 1000.0


class TokenCostModel(Protocol):
    """What the endpoint and the budget need from a token model."""

    def draw(self, role: str, max_tokens: int, stream: BlockStream) -> tuple[int, int]: ...

    def prompt(self, role: str) -> int: ...

    def worst_case(self, role: str, max_tokens: int) -> int: ...

    def mean_total(self, role: str, max_tokens: int) -> float: ...


def _phi(x: float) -> float:
    return 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))


def lognormal_capped_mean(mu: float, sigma: float, cap: float) -> float:
    """``E[min(X, cap)]`` for ``X ~ Lognormal(mu, sigma)`` (closed form)."""
    lc = math.log(cap)
    body = math.exp(mu + 0.5 * sigma * sigma) * _phi((lc - mu - sigma * sigma) / sigma)
    return body + cap * (1.0 - _phi((lc - mu) / sigma))


def solve_lognormal_location(target: float, sigma: float, cap: float) -> float:
    """``mu`` such that ``E[min(X, cap)] = target`` (bisection; increasing in ``mu``)."""
    if not 0.0 < target < cap:
        raise ValueError(
            f"mean completion tokens {target:.1f} must be positive and below the cap {cap}"
        )
    lo, hi = math.log(target) - 20.0 * sigma - 5.0, math.log(cap) + 20.0 * sigma + 5.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if lognormal_capped_mean(mid, sigma, cap) < target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


class TokenModel:
    """Prompt tokens of the role + completion ``min(X, max_tokens)``, X lognormal.

    X is the length the model would write if uncapped (CV ``completion_cv``); its location is
    solved per role so that a call of that role at ``max_tokens`` 512 averages
    ``mean_total_at_512`` tokens in all (prompt included). The same X then applies at any cap,
    so a 256-token call averages less. Completions are rounded to integers, at least 1.
    """

    __slots__ = ("prompt_tokens", "mean_total_at_512", "completion_cv", "sigma", "mu")

    def __init__(
        self,
        prompt_tokens: dict[str, int] | None = None,
        mean_total_at_512: float = PAPER_MEAN_TOTAL_AT_512,
        completion_cv: float = 0.6,
    ) -> None:
        prompts = {"planner": 120, "verifier": 120} if prompt_tokens is None else prompt_tokens
        if not prompts:
            raise ValueError("prompt_tokens needs at least one role")
        for role, n in prompts.items():
            if int(n) != n or n < 0:
                raise ValueError(f"prompt tokens of role {role!r} must be an integer >= 0")
        if not (completion_cv > 0.0 and math.isfinite(completion_cv)):
            raise ValueError(f"completion_cv must be positive, got {completion_cv!r}")
        self.prompt_tokens = {r: int(n) for r, n in prompts.items()}
        self.mean_total_at_512 = float(mean_total_at_512)
        self.completion_cv = float(completion_cv)
        self.sigma = math.sqrt(math.log1p(self.completion_cv**2))
        self.mu: dict[str, float] = {}
        for role, prompt in self.prompt_tokens.items():
            target = self.mean_total_at_512 - prompt
            if not 0.0 < target < 512.0:
                raise ValueError(
                    f"mean_total_at_512 ({self.mean_total_at_512}) minus the {role} prompt "
                    f"({prompt}) must be in (0, 512) completion tokens"
                )
            self.mu[role] = solve_lognormal_location(target, self.sigma, 512.0)

    def _prompt(self, role: str) -> int:
        try:
            return self.prompt_tokens[role]
        except KeyError:
            raise ValueError(
                f"unknown role {role!r}; token model knows {sorted(self.prompt_tokens)}"
            ) from None

    def draw(self, role: str, max_tokens: int, stream: BlockStream) -> tuple[int, int]:
        """``(prompt, completion)`` tokens of one call."""
        mu = self.mu.get(role)
        if mu is None:
            self._prompt(role)  # raises the unknown-role error
        prompt = self.prompt_tokens[role]
        x = math.exp(mu + self.sigma * stream.normal())
        if x >= max_tokens:
            return prompt, max_tokens
        c = int(x + 0.5)
        return prompt, c if c >= 1 else 1

    def prompt(self, role: str) -> int:
        """Prompt tokens of a call of this role (spent even by an attempt that fails)."""
        return self._prompt(role)

    def worst_case(self, role: str, max_tokens: int) -> int:
        """Most tokens a call can use: prompt + ``max_tokens``."""
        return self._prompt(role) + int(max_tokens)

    def mean_total(self, role: str, max_tokens: int) -> float:
        """Expected tokens of a call (analytic, before integer rounding)."""
        prompt = self._prompt(role)
        return prompt + lognormal_capped_mean(self.mu[role], self.sigma, float(max_tokens))


#: Default abstract cost ranges (units) by ``max_tokens`` then role: level 1 = 256, 2 = 512.
DEFAULT_UNIT_RANGES: dict[int, dict[str, tuple[float, float]]] = {
    256: {"planner": (5.0, 10.0), "verifier": (5.0, 8.0)},
    512: {"planner": (10.0, 20.0), "verifier": (8.0, 15.0)},
}


class UnitCostModel:
    """Abstract-task cost: ``U[lo, hi]`` units by level and role, ``tokens_per_unit`` each.

    A call reports ``round(units * tokens_per_unit)`` tokens, all as completion (prompt 0);
    ``max_tokens`` only selects the level, so a call may report more than ``max_tokens``
    (a unit is not a token). ``worst_case`` is ``round(hi * tokens_per_unit)``.
    """

    __slots__ = ("ranges", "tokens_per_unit", "_table")

    def __init__(
        self,
        ranges: dict[int, dict[str, tuple[float, float]]] | None = None,
        tokens_per_unit: float = 40.0,
    ) -> None:
        ranges = DEFAULT_UNIT_RANGES if ranges is None else ranges
        if not (tokens_per_unit > 0.0 and math.isfinite(tokens_per_unit)):
            raise ValueError(f"tokens_per_unit must be positive, got {tokens_per_unit!r}")
        if not ranges:
            raise ValueError("unit cost ranges need at least one level")
        self.tokens_per_unit = float(tokens_per_unit)
        self.ranges = {
            int(k): {r: (float(lo), float(hi)) for r, (lo, hi) in v.items()}
            for k, v in ranges.items()
        }
        self._table: dict[tuple[str, int], tuple[float, float]] = {}
        for max_tokens, by_role in self.ranges.items():
            for role, (lo, hi) in by_role.items():
                if not 0.0 <= lo <= hi:
                    raise ValueError(
                        f"unit range of {role!r} at max_tokens {max_tokens} must satisfy "
                        f"0 <= lo <= hi, got ({lo}, {hi})"
                    )
                self._table[(role, max_tokens)] = (lo, hi - lo)

    def _range(self, role: str, max_tokens: int) -> tuple[float, float]:
        try:
            return self._table[(role, max_tokens)]
        except KeyError:
            raise ValueError(
                f"no unit cost for role {role!r} at max_tokens {max_tokens}; "
                f"known: {sorted(self._table)}"
            ) from None

    def draw_units(self, role: str, max_tokens: int, stream: BlockStream) -> float:
        """Cost of one call in abstract units."""
        lo, width = self._range(role, max_tokens)
        return lo + width * stream.random()

    def draw(self, role: str, max_tokens: int, stream: BlockStream) -> tuple[int, int]:
        """``(0, tokens)`` of one call."""
        lo, width = self._range(role, max_tokens)
        return 0, int((lo + width * stream.random()) * self.tokens_per_unit + 0.5)

    def prompt(self, role: str) -> int:
        """Always 0: the whole unit cost is reported as completion."""
        return 0

    def worst_case(self, role: str, max_tokens: int) -> int:
        lo, width = self._range(role, max_tokens)
        return int((lo + width) * self.tokens_per_unit + 0.5)

    def mean_total(self, role: str, max_tokens: int) -> float:
        lo, width = self._range(role, max_tokens)
        return (lo + 0.5 * width) * self.tokens_per_unit
