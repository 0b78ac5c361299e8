"""What-if: the same robot task on each measured LLM provider. One run of the scenario per
calibrated provider block (``scenarios/providers/``: the latency of the successful requests,
and faults where the provider refused or failed requests), every policy on the same test
seeds: TSR, episode time, LLM time and tokens per provider and policy, providers ordered by
their median latency.

RARRL (``ppo``) is evaluated twice: ``ppo_nominal``, trained once on the base scenario's own
(nominal, paper-calibrated) latency and deployed unchanged on every provider, and
``ppo_provider``, trained on that provider's block (train seeds). ``--no-ppo`` leaves both out.

Outputs, in ``--out`` (default ``runs/whatif_providers``)::

    whatif_providers.csv     provider x policy: median latency, the run summary's columns
    whatif_providers_tsr.csv / .md, whatif_providers_llm_time.csv / .md
                             TSR and LLM time per provider (rows) and policy (columns)
    whatif_providers.png     TSR and mean LLM time per episode against the provider
    report.md, seeds.json    the question, the command, the seeds, the table and the figure
    runs/<scenario>-<provider>/   the run directories
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from ..report import write_csv, write_table
from ..report.figures.style import new_grid, policy_colors, save
from ..rl.cache import ensure_trained
from ..scenario import Scenario, load_scenario
from . import study as S

__all__ = ["DEFAULT", "PROVIDERS", "plan", "run"]

DEFAULT = S.SCENARIOS / "runtime_delivery.yaml"
PROVIDERS = S.SCENARIOS / "providers"
#: The baselines of every run (tunable ones tuned on each run's validation seeds).
BASELINES = [{"kind": "never"}, {"kind": "always"}, {"kind": "fixed", "k": [3, 5]},
             {"kind": "heuristic", "threshold": [0.2, 0.4, 0.6, 0.8]}]
#: ``--quick``: these providers only (fast, slow, bimodal, rate-limited), same code paths.
QUICK_PROVIDERS = ["anyscale_13b", "fireworks_7b", "replicate_13b", "lepton_7b"]


def provider_blocks(names: list[str] | None = None) -> dict[str, dict[str, Any]]:
    """Each provider's ``llm`` keys (a trace path made absolute), ordered by median latency."""
    out = {}
    for path in sorted(PROVIDERS.glob("*.yaml")):
        if names is not None and path.stem not in names:
            continue
        llm = yaml.safe_load(path.read_text())["llm"]
        lat = llm["latency"]
        if lat.get("path"):
            lat["path"] = str((path.parent / lat["path"]).resolve())
        out[path.stem] = llm
    return dict(sorted(out.items(), key=lambda kv: _median(kv[0])))


def _median(provider: str) -> float:
    from ..traces import load_llmperf  # noqa: PLC0415 (a data file read, only when ordering)

    return float(np.median(load_llmperf(S.SCENARIOS / "data" / "llmperf" / f"{provider}.json").e2e_s))


def _on_provider(base: Scenario, name: str, llm: dict[str, Any], policies: list[dict]) -> Scenario:
    def fn(d: dict) -> None:
        d["name"] = f"{base.name}-{name}"
        d["llm"]["latency"] = dict(llm["latency"])
        d["llm"]["faults"] = dict(llm["faults"]) if llm.get("faults") else None
        d["policies"] = [dict(p) for p in policies]
        d["evaluation"]["reference"] = None
    return S.modify(base, fn)


def prepared(opts: S.StudyOpts, *, train: bool = True) -> tuple[Scenario | None, list[tuple[str, Scenario]]]:
    """The nominal scenario (RARRL's training world for ``ppo_nominal``; None with
    ``--no-ppo``) and one scenario per provider, sized for the run. ``train``: train (or find
    cached) the nominal policy now, so that the provider runs can deploy its checkpoint.
    The scenario's own conditions are dropped: each provider is one (its first, nominal world
    is where ``ppo_nominal`` trains)."""
    path = S.scenario_paths(opts, [DEFAULT])[0]
    base = S.prepare(S.modify(load_scenario(path), lambda d: d.update(conditions=[])), opts)
    names = opts.extra.get("providers") or (QUICK_PROVIDERS if opts.quick else None)
    blocks = provider_blocks(names)
    policies: list[dict] = list(BASELINES)
    nominal = None
    if not opts.extra.get("no_ppo"):
        nominal = S.set_policies(base, [{"kind": "ppo"}])
        if train:
            ckpt = str(ensure_trained(nominal)["ppo"])
            policies.append({"kind": "ppo", "name": "ppo_nominal", "checkpoint": ckpt})
        policies.append({"kind": "ppo", "name": "ppo_provider"})
    return nominal, [(n, _on_provider(base, n, llm, policies)) for n, llm in blocks.items()]


def plan(opts: S.StudyOpts) -> list[Scenario]:
    nominal, cells = prepared(opts, train=False)
    return ([nominal] if nominal is not None else []) + [s for _n, s in cells]


def _rows(name: str, res: S.Results) -> list[dict[str, Any]]:
    keep = ["policy", "params", "tsr", "tsr_std", "time_s", "llm_time_s", "llm_wait_s", "tokens",
            "ri", "n_seeds", "n_episodes"]
    df = res.summary[[c for c in keep if c in res.summary.columns]].copy()
    df.insert(0, "median_latency_s", _median(name))
    df.insert(0, "provider", name)
    return df.to_dict("records")


def _figure(df: pd.DataFrame, path: Path) -> Path:
    """TSR and LLM time per episode against the provider (ordered by median latency)."""
    providers = list(dict.fromkeys(df["provider"]))
    policies = list(dict.fromkeys(df["policy"]))
    colors = policy_colors(policies)
    fig, axes = new_grid(12.0, 4.6, ncols=2)
    axes = list(np.ravel(axes))
    x = np.arange(len(providers))
    for pol in policies:
        sub = df[df["policy"] == pol].set_index("provider").reindex(providers)
        style = {"color": colors[pol], "marker": "o", "label": pol, "lw": 1.4}
        axes[0].plot(x, 100 * sub["tsr"], **style)
        axes[1].plot(x, sub["llm_time_s"], **style)
    labels = [f"{p} ({m:.1f} s)" for p, m in dict(zip(df["provider"], df["median_latency_s"], strict=False)).items()]
    for ax, ylab in zip(axes, ["TSR (%)", "LLM time per episode (s)"], strict=True):
        ax.set_xticks(x, labels, rotation=60, ha="right", fontsize=7)
        ax.set_ylabel(ylab)
        ax.set_xlabel("provider (median end-to-end latency), fastest first")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncols=2)
    return save(fig, path)


def _wide(df: pd.DataFrame, col: str, scale: float, fmt: str) -> pd.DataFrame:
    """``col`` per provider (rows, with the median latency) and policy (columns), as text."""
    wide = df.pivot_table(index=["provider", "median_latency_s"], columns="policy", values=col,
                          sort=False).reset_index()
    for c in wide.columns[2:]:
        wide[c] = [fmt.format(scale * v) for v in wide[c]]
    wide["median_latency_s"] = [f"{v:.2f}" for v in wide["median_latency_s"]]
    return wide


def run(opts: S.StudyOpts) -> Path:
    t0 = time.perf_counter()
    nominal, cells = prepared(opts)
    S.pretrain([s for _n, s in cells], workers=opts.workers, log=opts.say)
    rows = [r for name, scn in cells for r in _rows(name, S.run(scn, opts))]
    df = pd.DataFrame(rows)
    out = opts.out
    write_csv(df, out / "whatif_providers.csv")
    table = write_table(_wide(df, "tsr", 100.0, "{:.1f}"), out, "whatif_providers_tsr",
                        title="TSR (%) per provider (fastest first) and policy")
    table += "\n\n" + write_table(_wide(df, "llm_time_s", 1.0, "{:.1f}"), out,
                                  "whatif_providers_llm_time",
                                  title="LLM time per episode (s) per provider and policy")
    fig = _figure(df, out / "whatif_providers.png")
    question = ("How does each policy do on the measured providers (scenarios/providers/, "
                "calibrated from llmperf), and does a RARRL policy trained at the nominal "
                "latency transfer, or must it be trained on the provider?")
    cmd = S.command_line("whatif_providers.py", opts, [Path(str(cells[0][1].source))],
                         {"--no-ppo": "no_ppo", "--providers": "providers"})
    return S.write_study_report(out, "What-if: measured LLM providers", question, cmd,
                                [table], [(fig.name, "TSR and LLM time per provider")],
                                [s for _n, s in cells], t0=t0)
