"""The cache folder of trained policies and of the kernels chosen per machine (``rl.kernels``).

Its own module, with no torch and nothing of ``rl`` below it, so that both ``rl.spec`` and
``rl.kernels`` read it without an import cycle.
"""

from __future__ import annotations

import os
from pathlib import Path


def cache_root() -> Path:
    """Where trained policies are cached (``$RARRL_DES_CACHE`` or ~/.cache/rarrl-des)."""
    env = os.environ.get("RARRL_DES_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "rarrl-des"
