"""rarrl-des: when should an LLM-driven robot think? (RARRL as a discrete-event simulation).

The public surface is ``rarrl_des.api``: ``load_scenario``, ``run_scenario``, ``make_env`` (and
the ``Scenario`` and ``Results`` types), named here too.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

# One OpenBLAS thread unless the user says otherwise, read when numpy loads (so before it
# does): the numpy fast paths multiply matrices of 1 to 64 rows, which OpenBLAS splits over
# threads that on a busy machine wait for a core, 15-70x slower, for the same bits
# (docs/benchmarks.md section 10). Worker processes inherit it.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from ._version import __version__

__all__ = ["Results", "Scenario", "__version__", "load_scenario", "make_env", "run_scenario"]

if TYPE_CHECKING:
    from .api import Results, Scenario, load_scenario, make_env, run_scenario


def __getattr__(name: str) -> Any:
    """The api names, imported on first use (PEP 562)."""
    if name in __all__:
        # lazy: ``import rarrl_des.<module>`` (a worker, ``--help``) loads no pandas, scipy, mpl
        from . import api

        return getattr(api, name)
    raise AttributeError(f"module 'rarrl_des' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
