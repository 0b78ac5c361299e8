"""``_pool.imap_unordered``'s ``idle`` hook: called while a pool waits, never inline."""

from __future__ import annotations

import time

import pytest

from rarrl_des import _pool


def _nap(x: int) -> int:
    time.sleep(1.0)
    return x * x


@pytest.mark.slow  # starts a process pool
def test_idle_is_called_while_the_pool_waits_and_results_are_unchanged(monkeypatch):
    monkeypatch.setattr(_pool, "IDLE_S", 0.05)
    calls: list[float] = []
    got = dict(_pool.imap_unordered(_nap, [(i,) for i in range(4)], 2,
                                    idle=lambda: calls.append(time.monotonic())))
    assert got == {i: i * i for i in range(4)}
    assert len(calls) >= 10  # 2 s of tasks at least (after the workers start), polled each 0.05 s


def test_idle_is_not_called_inline():
    calls: list[int] = []
    got = dict(_pool.imap_unordered(lambda x: x + 1, [(i,) for i in range(3)], 1,
                                    idle=lambda: calls.append(1)))
    assert got == {0: 1, 1: 2, 2: 3} and calls == []
