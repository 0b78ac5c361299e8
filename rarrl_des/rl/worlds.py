"""The worlds of a ``training.randomize`` grid, built when an episode draws them.

A grid has ``RANDOMIZE_POINTS`` values per range and every combination: 8 ranges are 5^8 =
390,625 worlds, which built up front ran out of memory (issue 30 item 6). ``ScenarioGrid``
and ``WorldGrid`` are sequences of that length whose item ``i`` is built on demand (the
``i``-th combination in ``itertools.product`` order: the first range varies slowest), the
world configs of the last ``CACHED`` draws kept; training draws the same index, so the same
world, as from the list built up front.
"""

from __future__ import annotations

import copy
import math
from collections import OrderedDict
from collections.abc import Sequence
from typing import overload

import numpy as np

from ..scenario import Scenario, scenario_from_dict, set_path, world_config
from ..scenario.policy_schema import RANDOMIZE_POINTS
from ..sim.config import WorldConfig

__all__ = ["CACHED", "ScenarioGrid", "WorldGrid"]

#: World configs a ``WorldGrid`` keeps (the 25 of two ranges all; more are built again).
CACHED = 64


class ScenarioGrid(Sequence):
    """The scenarios of ``world`` with each ``(path, low, high)`` of ``ranges`` set to one of
    its ``RANDOMIZE_POINTS`` evenly spaced values (one value where ``low == high``)."""

    def __init__(self, world: Scenario, ranges: Sequence[tuple[str, float, float]]) -> None:
        self.world = world
        self.axes = [(path, np.linspace(lo, hi, RANDOMIZE_POINTS) if hi > lo else np.array([lo]))
                     for path, lo, hi in ranges]
        self._base = world.model_dump(mode="json")
        self._len = math.prod(len(a) for _, a in self.axes)

    def __len__(self) -> int:
        return self._len

    def values(self, i: int) -> tuple[float, ...]:
        """The ``i``-th combination of the ranges' values."""
        if not -self._len <= i < self._len:
            raise IndexError(f"world {i} of a grid of {self._len}")
        i %= self._len
        out = []
        for _, a in reversed(self.axes):
            i, k = divmod(i, len(a))
            out.append(float(a[k]))
        return tuple(reversed(out))

    @overload
    def __getitem__(self, i: int) -> Scenario: ...
    @overload
    def __getitem__(self, i: slice) -> list[Scenario]: ...

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(self._len))]
        d = copy.deepcopy(self._base)
        where = f"{self.world.source or '<scenario>'}: training.randomize"
        for (path, _), v in zip(self.axes, self.values(i), strict=True):
            set_path(d, path, v, where=where)
        return scenario_from_dict(d, source=self.world.source)


class WorldGrid(Sequence):
    """``world_config`` of each scenario of a ``ScenarioGrid``, built when drawn and kept for
    the last ``CACHED`` draws; each has the observation of the grid's first world (or raises
    ``ValueError``, as a list of worlds given to the environment does)."""

    def __init__(self, scenarios: ScenarioGrid, variant: str = "full") -> None:
        self.scenarios, self.variant = scenarios, variant
        self._cache: OrderedDict[int, WorldConfig] = OrderedDict()
        self._names = self[0].feature_names()

    def __len__(self) -> int:
        return len(self.scenarios)

    @overload
    def __getitem__(self, i: int) -> WorldConfig: ...
    @overload
    def __getitem__(self, i: slice) -> list[WorldConfig]: ...

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        if not -len(self) <= i < len(self):
            raise IndexError(f"world {i} of a grid of {len(self)}")
        i %= len(self)
        cfg = self._cache.get(i)
        if cfg is None:
            cfg = world_config(self.scenarios[i], variant=self.variant)
            if len(self._cache) and cfg.feature_names() != self._names:
                raise ValueError("every world of `worlds` must have the observation of `cfg`")
            self._cache[i] = cfg
            if len(self._cache) > CACHED:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(i)
        return cfg
