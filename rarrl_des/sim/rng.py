"""Per-purpose random streams for one episode (common random numbers).

Every episode derives independent generators from ``SeedSequence(seed)``, one per purpose,
so that two policies run on the same episode seed face the same task instance and the same
luck. Scalars are served from pre-drawn blocks: a numpy call per scalar costs more than the
simulation step around it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

#: Stream purposes, in spawn order. Appending a purpose keeps earlier streams unchanged.
PURPOSES = ("layout", "outcomes", "durations", "llm_latency", "llm_tokens", "shocks", "faults", "policy")

_BLOCK = 256


class BlockStream:
    """A numpy Generator that hands out scalars from blocks drawn ahead.

    Each kind of draw (uniform, standard normal, standard exponential) keeps its own block,
    so the values a caller gets depend only on the order of its own calls.

    ``BlockStream.lazy(seed_sequence)`` defers building the Generator to the first draw:
    building one costs more than a short episode's whole decision loop, and most episodes
    use only some of their purposes' streams (a policy that never thinks draws nothing
    from the LLM streams).
    """

    __slots__ = ("_gen", "_seed", "_u", "_ui", "_z", "_zi", "_e", "_ei")

    def __init__(self, gen: np.random.Generator | None) -> None:
        self._gen = gen
        self._seed: Any = None  # what a lazy stream builds its Generator from
        self._u: list[float] = []
        self._ui = 0
        self._z: list[float] = []
        self._zi = 0
        self._e: list[float] = []
        self._ei = 0

    @classmethod
    def lazy(cls, seed: np.random.SeedSequence | tuple[Any, tuple[int, ...]]) -> BlockStream:
        """A stream whose ``Generator(PCG64(seed))`` is built on its first draw.

        ``seed`` is a ``SeedSequence`` or ``(entropy, spawn_key)``, the arguments of one
        (then not even the ``SeedSequence`` is built until the first draw).
        """
        stream = cls(None)
        stream._seed = seed
        return stream

    @property
    def gen(self) -> np.random.Generator:
        """The underlying numpy Generator (built now if the stream is lazy)."""
        if self._gen is None:
            seed = self._seed
            if isinstance(seed, tuple):
                seed = np.random.SeedSequence(seed[0], spawn_key=seed[1])
            self._gen = np.random.Generator(np.random.PCG64(seed))
            self._seed = None
        return self._gen

    def random(self) -> float:
        """Uniform on [0, 1)."""
        if self._ui >= len(self._u):
            self._u = self.gen.random(_BLOCK).tolist()
            self._ui = 0
        v = self._u[self._ui]
        self._ui += 1
        return v

    def normal(self) -> float:
        """Standard normal."""
        if self._zi >= len(self._z):
            self._z = self.gen.standard_normal(_BLOCK).tolist()
            self._zi = 0
        v = self._z[self._zi]
        self._zi += 1
        return v

    def exponential(self) -> float:
        """Standard exponential (mean 1)."""
        if self._ei >= len(self._e):
            self._e = self.gen.standard_exponential(_BLOCK).tolist()
            self._ei = 0
        v = self._e[self._ei]
        self._ei += 1
        return v

    def integers(self, n: int) -> int:
        """Uniform integer in [0, n)."""
        return min(int(self.random() * n), n - 1)

    def choice_index(self, weights: list[float]) -> int:
        """Index drawn with probability proportional to ``weights``."""
        total = sum(weights)
        x = self.random() * total
        acc = 0.0
        for i, w in enumerate(weights):
            acc += w
            if x < acc:
                return i
        return len(weights) - 1


@dataclass(frozen=True)
class EpisodeStreams:
    """One ``BlockStream`` per purpose, all derived from one seed."""

    layout: BlockStream
    outcomes: BlockStream
    durations: BlockStream
    llm_latency: BlockStream
    llm_tokens: BlockStream
    shocks: BlockStream
    faults: BlockStream
    policy: BlockStream

    @classmethod
    def from_seed(cls, seed: int | np.random.SeedSequence) -> EpisodeStreams:
        """Streams from ``seed.spawn(len(PURPOSES))`` (each Generator built on first use)."""
        ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        return cls(*(BlockStream.lazy(c) for c in ss.spawn(len(PURPOSES))))

    @classmethod
    def from_key(cls, entropy: Any, spawn_key: tuple[int, ...]) -> EpisodeStreams:
        """``from_seed(SeedSequence(entropy, spawn_key=spawn_key))`` without building it.

        Purpose ``j`` draws from ``SeedSequence(entropy, spawn_key=spawn_key + (j,))``, what
        ``spawn`` gives a fresh sequence; each is only built (with its Generator) on first use.
        """
        return cls(*(BlockStream.lazy((entropy, spawn_key + (j,))) for j in range(len(PURPOSES))))


#: Seed splits: baselines are tuned on ``validation``, policies trained on ``train``, and every
#: reported number comes from ``test``.
SPLITS = {"test": 0, "validation": 1, "train": 2}


def episode_seed_sequence(split: str, seed: int, episode: int) -> np.random.SeedSequence:
    """The seed sequence of one episode, shared by every policy and condition (CRN)."""
    return np.random.SeedSequence([SPLITS[split], int(seed), int(episode)])
