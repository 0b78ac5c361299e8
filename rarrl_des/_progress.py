"""Progress as plain lines: for logs, pipes and files, where a progress bar shows nothing.

``periodic_progress(say)`` is a progress factory (``factory(description, total)`` returns
``advance(n, info=None)``, the protocol of ``rl.cache.ProgressFactory``) that says a line
when a phase starts, then at most every ``every_s`` seconds, and when it ends: what is done,
out of how much, how long it took so far and roughly how long is left. The API logs through
it; the command line uses it when its output is not a terminal.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

__all__ = ["format_info", "periodic_progress"]


def format_info(info: dict[str, Any] | None) -> str:
    """A training update's diagnostics in a few words (return, TSR, tokens), or ``""``."""
    if not info:
        return ""
    return (f"return {info.get('return_mean', 0):+.2f}, TSR {100 * info.get('tsr', 0):.0f}%, "
            f"tokens {info.get('tokens_mean', 0):,.0f}")


def _clock(s: float) -> str:
    s = max(0, round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


def periodic_progress(say: Callable[[str], None], every_s: float = 10.0,
                      clock: Callable[[], float] = time.monotonic) -> Callable[..., Callable]:
    """A progress factory whose ``advance`` says a line at most every ``every_s`` seconds
    (and at the start and the end of each phase)."""

    def factory(description: str, total: int) -> Callable[..., None]:
        start = clock()
        state = {"done": 0, "said": start}
        say(f"{description}: 0/{total:,}")

        def advance(n: int = 1, info: dict[str, Any] | None = None) -> None:
            state["done"] += n
            now, done = clock(), state["done"]
            if done < total and now - state["said"] < every_s:
                return
            state["said"] = now
            elapsed = now - start
            line = f"{description}: {done:,}/{total:,} ({100 * done / max(1, total):.0f}%), {_clock(elapsed)}"
            if 0 < done < total:
                line += f", ~{_clock(elapsed * (total - done) / done)} left"
            extra = format_info(info)
            say(line + (f"; {extra}" if extra else ""))

        return advance

    return factory
