"""Per-purpose random streams for one episode (common random numbers).

Every episode derives independent generators from ``SeedSequence(seed)``, one per purpose,
so that two policies run on the same episode seed face the same task instance and the same
luck. Scalars are served from pre-drawn blocks: a numpy call per scalar costs more than the
simulation step around it.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from typing import Any, NamedTuple

import numpy as np

from .seeding import pcg64_state, seed_words

#: Stream purposes, in spawn order. Appending a purpose keeps earlier streams unchanged.
PURPOSES = ("layout", "outcomes", "durations", "llm_latency", "llm_tokens", "shocks", "faults", "policy",
            "background")

#: Scalars drawn per refill of a block. Part of the streams' definition: a stream that serves
#: two kinds of draws (the gamma latency model: normals and uniforms) interleaves its blocks
#: in the bit stream, so another size would change its values.
_BLOCK = 256
_CHUNK = 16  # values turned into Python floats at a time (divides _BLOCK)

_DRAWS = (np.random.Generator.random, np.random.Generator.standard_normal,
          np.random.Generator.standard_exponential)
_UNIFORM, _NORMAL, _EXPONENTIAL = range(3)
_USED_UP: Iterator[float] = iter(())


class BlockStream:
    """A numpy Generator that hands out scalars from blocks drawn ahead.

    Each kind of draw (uniform, standard normal, standard exponential) keeps its own block
    of ``_BLOCK`` values, so the values a caller gets depend only on the order of its own
    calls. A block stays a numpy array; its values become Python floats ``_CHUNK`` at a time
    (converting a whole block costs more than drawing it, and many streams use a handful).

    ``BlockStream.lazy(seed)`` is the stream of ``Generator(PCG64(seed))`` without building
    that Generator: building one (``SeedSequence`` plus ``PCG64``, tens of microseconds) costs
    more than a short episode's whole decision loop, and most episodes draw from only some of
    their streams. A lazy stream keeps the PCG64 *state* (computed when first drawn from,
    ``pcg64_state``) and draws its blocks with a per-thread shared Generator set to that state.
    It does not read the state back after a block (reading it costs as much as drawing the
    block, and most streams never draw a second one): it notes the block's kind instead, and a
    later draw sets the state it has and draws the noted blocks again first.
    """

    __slots__ = ("_gen", "_seed", "_state", "_since", "_blocks", "_feeds", "_memo", "_first")

    def __init__(self, gen: np.random.Generator | None) -> None:
        self._gen = gen
        self._memo: tuple[list, int] | None = None  # lazy: where to remember its first block
        self._first: tuple[int, np.ndarray] | None = None  # lazy: (kind, block) remembered
        self._seed: Any = None  # lazy: a SeedSequence, or (entropy, spawn_key[, words])
        self._state: dict | None = None  # lazy: the PCG64 state before the blocks of ``_since``
        self._since: int = -1  # lazy: the kind of the one block drawn after ``_state`` (-1: none)
        self._blocks: list | None = None  # per kind: [numpy block, offset of the next chunk]
        self._feeds = [_USED_UP, _USED_UP, _USED_UP]  # per kind: the rest of its current chunk

    @classmethod
    def lazy(cls, seed: np.random.SeedSequence | tuple) -> BlockStream:
        """The stream of ``Generator(PCG64(seed))``, set up on its first draw.

        ``seed`` is a ``SeedSequence`` or ``(entropy, spawn_key)``, the arguments of one
        (which is then never built: see ``pcg64_state``), optionally with a third item, the
        sequence's words (``seed_words(entropy, spawn_key)``) when the caller has them.
        """
        stream = cls(None)
        stream._seed = seed
        return stream

    @property
    def gen(self) -> np.random.Generator:
        """A Generator of this stream (a lazy stream gets its own one from now on)."""
        if self._gen is None:
            bg = np.random.PCG64()
            bg.state = self._current_state()
            gen = np.random.Generator(bg)
            if self._since >= 0:  # the block drawn since that state
                _DRAWS[self._since](gen, _BLOCK)
            self._gen = gen
        return self._gen

    def _current_state(self) -> dict:
        if self._state is None:
            seed = self._seed
            if isinstance(seed, tuple):
                self._state = pcg64_state(*seed)
            else:
                self._state = np.random.PCG64(seed).state
        return self._state

    def _draw_block(self, kind: int) -> np.ndarray:
        gen = self._gen
        if gen is not None:
            return _DRAWS[kind](gen, _BLOCK)
        first = self._first
        if first is not None:  # a stream set up before: its first block, if of this kind
            self._first = None
            if first[0] == kind:
                self._since = kind
                return first[1]
        bg, shared = _shared_generator()
        bg.state = self._current_state()
        since = self._since
        if since < 0:  # the first block after the state: note its kind, read nothing back
            self._since = kind
            block = _DRAWS[kind](shared, _BLOCK)
            memo = self._memo
            if memo is not None:  # the stream's first block: remembered with its state
                self._memo = None  # (both only read from now on, by every stream alike)
                memo[0][memo[1]] = (self._state, kind, block)
            return block
        _DRAWS[since](shared, _BLOCK)  # the block noted, again, to reach where it ended
        block = _DRAWS[kind](shared, _BLOCK)
        self._state, self._since = bg.state, -1
        return block

    def _chunk(self, kind: int) -> list[float]:
        """The next ``_CHUNK`` values of ``kind`` as Python floats (a new block if needed)."""
        blocks = self._blocks
        if blocks is None:
            blocks = self._blocks = [None, 0, None, 0, None, 0]
        i = 2 * kind
        block, off = blocks[i], blocks[i + 1]
        if block is None or off >= _BLOCK:
            block = blocks[i] = self._draw_block(kind)
            off = 0
        blocks[i + 1] = off + _CHUNK
        return block[off:off + _CHUNK].tolist()

    def _next(self, kind: int) -> float:
        """The next value of ``kind`` (from a new chunk when the current one is used up)."""
        v = next(self._feeds[kind], None)
        if v is None:
            feed = self._feeds[kind] = iter(self._chunk(kind))
            v = next(feed)
        return v

    def random(self) -> float:
        """Uniform on [0, 1)."""
        return self._next(_UNIFORM)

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

    def normal(self) -> float:
        """Standard normal."""
        return self._next(_NORMAL)

    def exponential(self) -> float:
        """Standard exponential (mean 1)."""
        return self._next(_EXPONENTIAL)


_LOCAL = threading.local()


def _shared_generator() -> tuple[np.random.PCG64, np.random.Generator]:
    """This thread's Generator that lazy streams borrow for their block draws."""
    pair = getattr(_LOCAL, "pair", None)
    if pair is None:
        bg = np.random.PCG64(0)
        pair = _LOCAL.pair = (bg, np.random.Generator(bg))
    return pair


class EpisodeStreams:
    """One ``BlockStream`` per purpose (``PURPOSES``: ``layout``, ``outcomes``, ...), all
    derived from one seed. Each stream is made when first accessed."""

    __slots__ = PURPOSES + ("_source",)

    #: Each purpose's first PCG64 state and first block ``(state, kind, block)``, per (entropy,
    #: spawn key) seen lately: an episode seed comes back often (every policy and condition
    #: plays the same test episodes, every candidate of a tuned baseline the same validation
    #: ones), and computing a state and drawing a block cost more than a short episode's
    #: decisions. Cleared when it holds ``MEMO_SIZE`` keys (30 MB at most: 4,094 keys of
    #: Full Reasoning delivery episodes, ``tracemalloc``).
    _memo: dict[tuple, list] = {}
    MEMO_SIZE = 4096

    def __init__(self, *streams: BlockStream) -> None:
        if len(streams) != len(PURPOSES):
            raise TypeError(f"EpisodeStreams needs {len(PURPOSES)} streams, got {len(streams)}")
        for name, stream in zip(PURPOSES, streams, strict=True):
            object.__setattr__(self, name, stream)
        object.__setattr__(self, "_source", None)

    @classmethod
    def from_seed(cls, seed: int | np.random.SeedSequence) -> EpisodeStreams:
        """Streams from ``seed.spawn(len(PURPOSES))`` (each Generator built on first use)."""
        ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        return cls(*(BlockStream.lazy(c) for c in ss.spawn(len(PURPOSES))))

    @classmethod
    def from_key(cls, entropy: Any, spawn_key: tuple[int, ...]) -> EpisodeStreams:
        """``from_seed(SeedSequence(entropy, spawn_key=spawn_key))`` without building it.

        Purpose ``j`` draws from ``SeedSequence(entropy, spawn_key=spawn_key + (j,))``, what
        ``spawn`` gives a fresh sequence; neither is built (see ``BlockStream.lazy``).
        """
        self = cls.__new__(cls)
        key = tuple(spawn_key)
        kind = type(entropy)
        seen = None  # the purposes' first states, if the entropy is a plain int or ints
        if kind is int or (kind in (list, tuple) and all(type(v) is int for v in entropy)):
            memo, mkey = EpisodeStreams._memo, (entropy if kind is int else tuple(entropy), key)
            seen = memo.get(mkey)
            if seen is None:
                if len(memo) >= EpisodeStreams.MEMO_SIZE:
                    memo.clear()
                seen = memo[mkey] = [None] * len(PURPOSES)
        # [entropy, key, first states, the seed words of purpose 0 less its last (... until
        # a purpose needs them: purpose j's are the same with its last word j)]
        object.__setattr__(self, "_source", [entropy, key, seen, ...])
        return self

    def __getattr__(self, name: str) -> BlockStream:  # a purpose not accessed yet
        source = object.__getattribute__(self, "_source")
        if source is None or name not in PURPOSES:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        entropy, key, seen, words = source
        j = PURPOSES.index(name)
        known = None if seen is None else seen[j]
        if known is not None:  # set up before: its first state and first block
            stream = BlockStream.lazy((entropy, key + (j,)))
            stream._state, stream._first = known[0], known[1:]
        else:
            if words is ...:
                w = seed_words(entropy, key + (0,))
                words = source[3] = None if w is None else w[:-1]
            stream = BlockStream.lazy((entropy, key + (j,), None if words is None else words + (j,)))
            if seen is not None:
                stream._memo = (seen, j)
        object.__setattr__(self, name, stream)
        return stream

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError(f"{type(self).__name__} is read-only")


#: Seed splits: baselines are tuned on ``validation``, policies trained on ``train``, and every
#: reported number comes from ``test``.
SPLITS = {"test": 0, "validation": 1, "train": 2}


def episode_seed_sequence(split: str, seed: int, episode: int) -> np.random.SeedSequence:
    """The seed sequence of one episode, shared by every policy and condition (CRN)."""
    return np.random.SeedSequence([SPLITS[split], int(seed), int(episode)])


class SeedKey(NamedTuple):
    """What ``World`` reads of a ``SeedSequence``: its entropy and spawn key (building the
    sequence itself, which mixes the entropy, is then left out)."""

    entropy: Any
    spawn_key: tuple[int, ...] = ()


def episode_seed_key(split: str, seed: int, episode: int) -> SeedKey:
    """``episode_seed_sequence`` as a ``SeedKey``: the same episode for ``World``."""
    return SeedKey([SPLITS[split], int(seed), int(episode)])
