"""Shared helpers of the benchmark scripts: timing, medians, machine description, tables.

Timings are CPU seconds of this process (``time.process_time``) unless a benchmark says
otherwise: on a shared machine they move less with other tenants' load than wall time
does (the work timed is single-threaded; torch is set to one thread). Each benchmark runs
the variants it compares in turn, ``repeats`` times (A, B, A, B, ...), and reports medians
and the ratio of medians measured in the same run.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

# One thread for every math library, set before numpy or torch load (OpenBLAS reads it then):
# a benchmark importing this module before numpy times single-threaded BLAS.
for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"
DELIVERY = SCENARIOS / "runtime_delivery.yaml"

cpu_time = time.process_time


def limit_threads() -> None:
    """One BLAS / OpenMP / torch thread: the benchmarks time single-threaded work."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass


def interleaved(variants: dict[str, Callable[[], float]], repeats: int) -> dict[str, list[float]]:
    """Run every variant once per round, ``repeats`` rounds; each call returns one figure."""
    out: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(repeats):
        for name, fn in variants.items():
            out[name].append(fn())
    return out


def med(xs: list[float]) -> float:
    return statistics.median(xs)


def ratio(num: list[float], den: list[float]) -> float:
    """Median over rounds of ``num[i] / den[i]``: each round's two figures were measured
    back to back, under the same load, so their ratio moves less than either figure."""
    return statistics.median(a / b for a, b in zip(num, den, strict=True))


def spread(xs: list[float]) -> str:
    """``min-max`` of the repeats, for the tables."""
    return f"{min(xs):,.0f}-{max(xs):,.0f}"


def machine() -> dict[str, str]:
    """CPU model, cores, load, versions: the header of every report."""
    model = platform.processor() or "unknown"
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=5).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                model = line.split(":", 1)[1].strip()
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        load = " / ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:  # pragma: no cover
        load = "n/a"
    versions = {}
    for mod in ("numpy", "simpy", "torch", "stable_baselines3", "gymnasium"):
        try:
            versions[mod] = __import__(mod).__version__
        except ImportError:
            versions[mod] = "-"
    return {
        "cpu": model,
        "vector extensions": vector_extensions(),
        "cores": str(os.cpu_count()),
        "load (1/5/15 min)": load,
        "python": sys.version.split()[0],
        **versions,
    }


#: The CPU flags that decide which fast paths pay (/proc/cpuinfo names).
VECTOR_FLAGS = ("avx2", "fma", "avx512f", "avx512_vnni", "avx512_bf16", "amx_bf16")


def vector_extensions() -> str:
    """The vector extensions of this CPU among ``VECTOR_FLAGS`` (Linux), e.g. "avx2 avx512f"."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
                return " ".join(f for f in VECTOR_FLAGS if f in flags) or "none of " + ", ".join(VECTOR_FLAGS)
    except OSError:
        pass
    return "unknown"


def table(header: list[str], rows: list[list[object]]) -> str:
    """A Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def verdict(ok: bool) -> str:
    return "**met**" if ok else "**not met**"


def print_result(res: dict, as_json: bool = False) -> None:
    """A benchmark's command-line output: the machine, its Markdown, its data as JSON."""
    print(machine())
    print(res["markdown"])
    if as_json:
        print(json.dumps(res["data"], indent=2))
