"""``PCG64(SeedSequence(entropy, spawn_key)).state`` in plain integer arithmetic.

What a lazy random stream (``sim.rng.BlockStream``) needs to start drawing, without building
the numpy objects, which costs more than a short episode's whole decision loop.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["adopt_pool", "pcg64_state", "seed_words"]

# --- PCG64(SeedSequence(entropy, spawn_key)).state in plain integer arithmetic ------------
#
# numpy's SeedSequence hashes the entropy words into a pool of 4 words (``mix_entropy``),
# then expands the pool into the generator's seed words (``generate_state``); PCG64 turns 4
# 64-bit words into its 128-bit state and increment. The same arithmetic on Python ints, with
# the pools of common prefixes cached (every stream of an episode shares the episode's
# entropy, every stream of a robot its spawn-key prefix), costs a fraction of building the
# numpy objects. ``pcg64_state`` checks itself against numpy once per process and uses numpy
# from then on if they ever disagree (and for any input it does not handle).

_M32 = 0xFFFFFFFF
_M128 = (1 << 128) - 1
_MULT_A, _MULT_B = 0x931E8875, 0x58F38DED
_MIX_L, _MIX_R = 0xCA01F9DD, 0x4973F715
_PCG_MULT = 0x2360ED051FC65DA44385DF649FCCF645
_POOL = 4
_MAX_WORDS = 32  # entropy + spawn-key words handled here (numpy beyond)


def _hash_constants(init: int, mult: int, n: int) -> tuple[int, ...]:
    out = [init]
    for _ in range(n):
        out.append(out[-1] * mult & _M32)
    return tuple(out)


# hash_const of mix_entropy before each hashmix: 4 fills, 12 cross-mixes, 4 per extra word.
_HA = _hash_constants(0x43B0D7E5, _MULT_A, 16 + 4 * _MAX_WORDS + 1)
_HB = _hash_constants(0x8B51F9DD, _MULT_B, 8)
_MIXED: dict[tuple[int, ...], list[int]] = {}
_numpy_only = False  # set when the self-check fails
_checked = False


def _words(x: Any) -> list[int] | None:
    """numpy's ``_coerce_to_uint32_array`` for ints and sequences of ints (None: other input)."""
    if type(x) is int and 0 <= x <= _M32:
        return [x]
    if type(x) in (list, tuple) and all(type(v) is int and 0 <= v <= _M32 for v in x):
        return list(x)  # the common case: a few small ints, one word each
    if isinstance(x, (int, np.integer)) and not isinstance(x, bool):
        x = int(x)
        if x < 0:
            return None
        if x == 0:
            return [0]
        out = []
        while x > 0:
            out.append(x & _M32)
            x >>= 32
        return out
    if isinstance(x, (list, tuple)):
        out = []
        for v in x:
            w = _words(v)
            if w is None:
                return None
            out += w
        return out
    return None


def _pool(words: tuple[int, ...]) -> list[int]:
    """The SeedSequence pool after mixing in ``words`` (entropy padded, then spawn key)."""
    pool = _MIXED.get(words)
    if pool is not None:
        return pool
    n = len(words)
    if n <= _POOL:
        ha = _HA
        pool = []
        for i in range(_POOL):
            v = (words[i] if i < n else 0) ^ ha[i]
            v = v * ha[i + 1] & _M32
            pool.append(v ^ (v >> 16))
        k = _POOL
        for src in range(_POOL):
            for dst in range(_POOL):
                if src != dst:
                    v = (pool[src] ^ ha[k]) * ha[k + 1] & _M32
                    v ^= v >> 16
                    r = (_MIX_L * pool[dst] - _MIX_R * v) & _M32
                    pool[dst] = r ^ (r >> 16)
                    k += 1
    else:
        pool = list(_pool(words[:-1]))
        w = words[-1]
        k = 16 + 4 * (n - 1 - _POOL)
        for dst in range(_POOL):
            v = (w ^ _HA[k]) * _HA[k + 1] & _M32
            v ^= v >> 16
            r = (_MIX_L * pool[dst] - _MIX_R * v) & _M32
            pool[dst] = r ^ (r >> 16)
            k += 1
    _remember(words, pool)
    return pool


def _remember(words: tuple[int, ...], pool: list[int]) -> None:
    """Cache the pool of ``words`` (cleared when it holds 4,096)."""
    if len(_MIXED) >= 4096:
        _MIXED.clear()
    _MIXED[words] = pool


def seed_words(entropy: Any, spawn_key: tuple[int, ...]) -> tuple[int, ...] | None:
    """The 32-bit words ``SeedSequence(entropy, spawn_key=spawn_key)`` mixes into its pool,
    in order (entropy padded to the pool size, then the spawn key); None for input that
    ``pcg64_state`` leaves to numpy."""
    run = _words(entropy)
    spawn = _words(list(spawn_key))
    if run is None or spawn is None or len(run) + len(spawn) > _MAX_WORDS:
        return None
    if spawn and len(run) < _POOL:
        run += [0] * (_POOL - len(run))
    return tuple(run + spawn)


#: (hash constant, next hash constant) of ``generate_state``'s 8 output words.
_HB_PAIRS = tuple((_HB[i], _HB[i + 1]) for i in range(8))


def _pcg64_state_fast(words: tuple[int, ...]) -> dict:
    # generate_state(4, uint64): 8 hashed words from the pool (word i from pool[i % 4]),
    # unrolled (the loop costs a third more); then PCG64's seeding step
    p0, p1, p2, p3 = _pool(words)
    (a0, b0), (a1, b1), (a2, b2), (a3, b3), (a4, b4), (a5, b5), (a6, b6), (a7, b7) = _HB_PAIRS
    v0, v1 = (p0 ^ a0) * b0 & _M32, (p1 ^ a1) * b1 & _M32
    v2, v3 = (p2 ^ a2) * b2 & _M32, (p3 ^ a3) * b3 & _M32
    v4, v5 = (p0 ^ a4) * b4 & _M32, (p1 ^ a5) * b5 & _M32
    v6, v7 = (p2 ^ a6) * b6 & _M32, (p3 ^ a7) * b7 & _M32
    initstate = ((v0 ^ v0 >> 16) | (v1 ^ v1 >> 16) << 32) << 64 | (v2 ^ v2 >> 16) | (v3 ^ v3 >> 16) << 32
    initseq = ((v4 ^ v4 >> 16) | (v5 ^ v5 >> 16) << 32) << 64 | (v6 ^ v6 >> 16) | (v7 ^ v7 >> 16) << 32
    inc = (initseq << 1 | 1) & _M128
    state = ((inc + initstate) & _M128) * _PCG_MULT + inc & _M128
    return {"bit_generator": "PCG64", "state": {"state": state, "inc": inc},
            "has_uint32": 0, "uinteger": 0}


def _pcg64_state_numpy(entropy: Any, spawn_key: tuple[int, ...]) -> dict:
    return np.random.PCG64(np.random.SeedSequence(entropy, spawn_key=spawn_key)).state


def pcg64_state(entropy: Any, spawn_key: tuple[int, ...],
                words: tuple[int, ...] | None = None) -> dict:
    """``PCG64(SeedSequence(entropy, spawn_key=spawn_key)).state``, computed cheaply.

    ``words``: ``seed_words(entropy, spawn_key)`` if the caller has it already.
    """
    global _checked, _numpy_only
    if words is None:
        words = seed_words(entropy, spawn_key)
    if words is None or _numpy_only:
        return _pcg64_state_numpy(entropy, spawn_key)
    state = _pcg64_state_fast(words)
    if not _checked:
        _checked = True
        if state != _pcg64_state_numpy(entropy, spawn_key):  # pragma: no cover - numpy changed
            _numpy_only = True
            return _pcg64_state_numpy(entropy, spawn_key)
    return state


def adopt_pool(seed: Any) -> None:
    """Let a built ``SeedSequence``'s pool (mixed by numpy when it was made) stand in for
    ``_pool`` of its words, so that the streams derived from it skip that arithmetic (the
    gymnasium adapter builds one per episode). Anything else: nothing to adopt."""
    if not isinstance(seed, np.random.SeedSequence) or seed.pool_size != _POOL or _numpy_only:
        return
    words = seed_words(seed.entropy, tuple(seed.spawn_key))
    if words is not None and words not in _MIXED:
        _remember(words, seed.pool.tolist())
