"""The calibrated provider blocks of ``scenarios/providers/``, generated from the shipped
llmperf files (``scenarios/data/llmperf/``), and the target check behind them.

For each file: ``rarrl-des calibrate``'s fit of the successful requests' end-to-end latencies
(the recommended family: the lowest BIC unless rejected, else the best that is not, else an
empirical replay), its ``llm.faults`` block from the failures, and the check that the block,
simulated through ``LLMEndpoint`` (``N_DRAWS`` back-to-back calls, no queueing), reproduces
the data's p50/p90/p95/p99 (``target_row``). Writes ``scenarios/providers/<file>.yaml`` (an
``llm:`` section), ``scenarios/providers/README.md`` (the table, also in
docs/calibration.md) and the figure of the worst file (``docs/img/calibration_worst.png``).

    python -m rarrl_des.studies.provider_blocks [--out scenarios/providers] [--figure PATH]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

import numpy as np
import simpy
import yaml

from .._io import atomic_write_text
from ..calibrate import CHECKED_QUANTILES, faults_block, fit_latency, latency_block, plot_fit
from ..calibrate.fit import CalibrationReport
from ..scenario import scenario_from_dict
from ..scenario.build import world_config
from ..sim.rng import EpisodeStreams
from ..traces import load_llmperf
from . import study as S

__all__ = ["LLMPERF", "N_DRAWS", "PROVIDERS", "provider_llm", "simulate_latencies", "target_row"]

LLMPERF = S.SCENARIOS / "data" / "llmperf"
PROVIDERS = S.SCENARIOS / "providers"
#: Calls simulated per file: the p99 of 40,000 draws has a relative standard error below 1%.
N_DRAWS = 40_000
_BASE = {"task": {"kind": "delivery"}, "policies": [{"kind": "never"}]}


def simulate_latencies(llm: dict[str, Any], n: int, seed: int = 0, max_tokens: int = 512,
                       source: Path | None = None) -> np.ndarray:
    """End-to-end latencies of ``n`` back-to-back calls (one client: no queueing) through
    the ``LLMEndpoint`` of a scenario whose ``llm:`` section is ``llm`` (paths relative to
    ``source``)."""
    scn = scenario_from_dict({**_BASE, "llm": llm}, source=source)
    env = simpy.Environment()
    ep = world_config(scn).make_endpoint(env, EpisodeStreams.from_seed(seed))
    out = np.empty(n)

    def client():
        for i in range(n):
            r = yield from ep.call("planner", max_tokens)
            out[i] = r.latency_s

    env.process(client())
    env.run()
    return out


def provider_llm(path: Path, rel_to: Path) -> tuple[str, CalibrationReport]:
    """The ``llm:`` section (YAML text) calibrated from one llmperf file; a trace path in it is
    written relative to the folder ``rel_to``."""
    trace = load_llmperf(path)
    rep = fit_latency(trace.e2e_s, source=path)
    rel = Path(os.path.relpath(path, rel_to))
    text = latency_block(rep, path=rel if rep.recommended == "empirical" else None, indent=2)
    faults = faults_block(trace, indent=2)
    # the comments name the file as the block does: relative, not this machine's path
    text = ("llm:\n" + text + (faults or "")).replace(str(path), rel.as_posix())
    return text, rep


def target_row(path: Path, n: int = N_DRAWS) -> dict[str, Any]:
    """One llmperf file: the chosen block simulated; the data's and the simulation's
    p50/p90/p95/p99 and their mean absolute percentage error (``mape``)."""
    text, rep = provider_llm(path, path.parent)
    llm = yaml.safe_load(text)["llm"]
    llm.pop("faults", None)  # the target is the successful calls' latency
    sim = simulate_latencies(llm, n, source=path.parent / "_.yaml")
    data_q = np.quantile(rep.samples, CHECKED_QUANTILES)
    sim_q = np.quantile(sim, CHECKED_QUANTILES)
    err = sim_q / data_q - 1.0
    return {"file": path.stem, "n_ok": rep.n, "dist": rep.recommended,
            "warned": rep.warning is not None, "data_q": data_q, "sim_q": sim_q,
            "mape": float(np.mean(np.abs(err))), "max_err": float(np.max(np.abs(err)))}


def _table(rows: list[dict[str, Any]]) -> str:
    head = ("| file | ok | block dist | best rejected | data p50 / p90 / p95 / p99 (s) | "
            "simulated p50 / p90 / p95 / p99 (s) | MAPE | worst |\n|---|---|---|---|---|---|---|---|\n")
    body = "".join(
        f"| {r['file']} | {r['n_ok']} | {r['dist']} | {'yes' if r['warned'] else 'no'} | "
        f"{' / '.join(f'{v:.2f}' for v in r['data_q'])} | "
        f"{' / '.join(f'{v:.2f}' for v in r['sim_q'])} | {100 * r['mape']:.1f}% | "
        f"{100 * r['max_err']:.1f}% |\n" for r in rows)
    return head + body


def generate(out: Path = PROVIDERS, figure: Path | None = None) -> list[dict[str, Any]]:
    """Write every provider block, the README with the target table, and the worst file's
    figure; returns the table's rows."""
    files = sorted(LLMPERF.glob("*.json"))
    rows = []
    for path in files:
        text, _ = provider_llm(path, out)
        header = (f"# Calibrated from {Path(os.path.relpath(path, out)).as_posix()} by "
                  "`python -m rarrl_des.studies.provider_blocks` (do not edit; regenerate).\n")
        atomic_write_text(out / f"{path.stem}.yaml", header + text)
        rows.append(target_row(path))
    readme = ("# Calibrated provider blocks\n\nGenerated by `python -m "
              "rarrl_des.studies.provider_blocks` from `../data/llmperf/` (see its NOTICE.md); "
              "each file is an `llm:` section (latency, and faults where requests failed). The "
              "target: each block, simulated through `LLMEndpoint` "
              f"({N_DRAWS:,} calls, no queueing), against the data (docs/calibration.md).\n\n"
              + _table(rows))
    atomic_write_text(out / "README.md", readme)
    if figure is not None:
        worst = max(rows, key=lambda r: r["mape"])
        path = LLMPERF / f"{worst['file']}.json"
        plot_fit(fit_latency(load_llmperf(path).e2e_s, source=path.name), None, figure)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=PROVIDERS, help="folder of the blocks")
    ap.add_argument("--figure", type=Path, default=S.REPO / "docs" / "img" / "calibration_worst.png",
                    help="the worst file's calibration figure")
    args = ap.parse_args(argv)
    rows = generate(args.out, args.figure)
    print(_table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

