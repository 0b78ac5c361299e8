"""Shared helpers of the analysis studies: arguments, run-directory layout, seeds, output.

Every study (``analysis/<study>.py``) is a script and a module. As a script it takes one or
more scenario files (defaults: the shipped ones), runs them through ``rarrl_des.run_scenario``
and writes, into its output folder::

    <out>/
      runs/<name>/            one run directory per scenario run (summary.csv,
                              episodes.parquet, report.md, scenario.resolved.yaml, figures)
      <table>.csv, <table>.md the study's tables (the Markdown has the legend)
      <figure>.png            the study's figures
      report.md               tables, figures, the command, every seed, the run directories

As a module it exposes ``plan(opts) -> [Scenario]`` (the scenarios whose learned policies it
needs, so that ``reproduce`` can train them all up front, in parallel) and
``run(opts) -> Path`` (the study itself). ``rarrl_des.reproduce`` runs all seven.

Nothing here tunes anything: baselines are tuned by ``run_scenario`` on validation seeds,
learned policies are trained on train seeds, every reported number is from test seeds.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # ``python analysis/x.py``: make ``analysis.*`` importable
    sys.path.insert(0, str(REPO))

from rarrl_des._io import atomic_write_text  # noqa: E402
from rarrl_des.api import Results, run_scenario  # noqa: E402
from rarrl_des.report.tables import to_markdown, write_csv  # noqa: E402
from rarrl_des.scenario import LEARNED_KINDS, Scenario, load_scenario, scenario_from_dict  # noqa: E402

SCENARIOS = REPO / "scenarios"

#: The paper's names of our policy kinds (table rows).
PAPER_NAMES: dict[str, str] = {
    "never": "No Reasoning",
    "always": "Full Reasoning",
    "fixed": "Fixed",
    "heuristic": "Heuristic",
    "ppo": "RARRL",
    "constrained_ppo": "Constrained PPO",
}

LEARNED = LEARNED_KINDS

#: Label suffix of a learned policy evaluated by sampling its actions (``deterministic:
#: false``) instead of taking the mode of its action distribution (the default, "greedy").
SAMPLED = "_sampled"
#: Seed of torch's generator for sampled learned policies (set before each run; with one
#: worker process the sampled decisions are then reproducible).
SAMPLING_SEED = 20240601

#: What ``--quick`` changes: fewer seeds, episodes and training steps, same code paths.
QUICK = dict(seeds=2, episodes=20, validation_seeds=1, validation_episodes=20, train_steps=2048)

ProgressFactory = Callable[[str, int], Callable[..., None]]


# --------------------------------------------------------------------------------------------
# Options


@dataclass
class StudyOpts:
    """How one study is run (the script's arguments; ``reproduce`` builds one per study)."""

    out: Path
    scenarios: list[Path] = field(default_factory=list)  # empty: the study's defaults
    quick: bool = False
    seeds: int | None = None  # test seeds (None: the scenario's, or QUICK's)
    episodes: int | None = None  # test episodes per seed
    train_steps: int | None = None  # training steps of every learned policy
    train_seed: int = 0
    workers: int = 1
    overrides: list[str] = field(default_factory=list)  # --set, applied to every scenario
    progress: ProgressFactory | None = None
    log: Callable[[str], None] | None = None
    extra: dict[str, Any] = field(default_factory=dict)  # study-specific options

    def say(self, msg: str) -> None:
        (self.log or _stderr)(msg)

    def with_out(self, out: Path) -> StudyOpts:
        return replace(self, out=Path(out))


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def add_common_args(ap: argparse.ArgumentParser, default_scenarios: Sequence[Path] | None,
                    default_out: str) -> None:
    """The arguments every study script takes."""
    if default_scenarios is not None:
        names = ", ".join(str(_rel(p)) for p in default_scenarios)
        ap.add_argument("scenarios", nargs="*", type=Path,
                        help=f"scenario file(s) (default: {names})")
    ap.add_argument("--out", type=Path, default=Path(default_out),
                    help=f"output folder (default: {default_out}; replaced if it exists)")
    ap.add_argument("--quick", action="store_true",
                    help=f"smoke-test sizes: {QUICK['seeds']} seeds x {QUICK['episodes']} episodes, "
                         f"{QUICK['train_steps']} training steps (numbers are not meaningful)")
    ap.add_argument("--seeds", type=int, default=None, help="test seeds (default: the scenario's)")
    ap.add_argument("--episodes", type=int, default=None,
                    help="test episodes per seed (default: the scenario's)")
    ap.add_argument("--train-steps", type=int, default=None,
                    help="training steps of every learned policy (default: the scenario's)")
    ap.add_argument("--train-seed", type=int, default=0, help="seed of every training run")
    ap.add_argument("--workers", type=int, default=1, help="worker processes (results do not depend on it)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="override a scenario key in every scenario (repeatable), as rarrl-des run --set")


def opts_from_args(args: argparse.Namespace, **extra: Any) -> StudyOpts:
    return StudyOpts(out=args.out, scenarios=list(getattr(args, "scenarios", None) or []),
                     quick=args.quick, seeds=args.seeds, episodes=args.episodes,
                     train_steps=args.train_steps, train_seed=args.train_seed,
                     workers=args.workers, overrides=list(args.overrides), extra=extra)


def _rel(p: Path | str) -> Path:
    p = Path(p)
    try:
        return p.resolve().relative_to(REPO)
    except ValueError:
        return p


def command_line(script: str, opts: StudyOpts, scenarios: Sequence[Path] = (),
                 extra_args: Sequence[str] = ()) -> str:
    """The shell command that reproduces a study (what the report shows)."""
    parts = ["python", f"analysis/{script}"] + [str(_rel(s)) for s in scenarios]
    parts += ["--out", str(_rel(opts.out))]
    if opts.quick:
        parts.append("--quick")
    for flag, v in (("--seeds", opts.seeds), ("--episodes", opts.episodes),
                    ("--train-steps", opts.train_steps)):
        if v is not None:
            parts += [flag, str(v)]
    if opts.train_seed:
        parts += ["--train-seed", str(opts.train_seed)]
    if opts.workers > 1:
        parts += ["--workers", str(opts.workers)]
    for o in opts.overrides:
        parts += ["--set", o]
    parts += list(extra_args)
    return " ".join(shlex.quote(p) for p in parts)


# --------------------------------------------------------------------------------------------
# Scenarios


def scenario_paths(opts: StudyOpts, defaults: Sequence[Path]) -> list[Path]:
    return [Path(p) for p in (opts.scenarios or defaults)]


def learned_indices(scn: Scenario) -> list[int]:
    return [i for i, p in enumerate(scn.policies) if p.is_learned]


def sizing_overrides(scn: Scenario, opts: StudyOpts) -> list[str]:
    """``--set`` items for the run's size: seeds, episodes and training steps."""
    out: list[str] = []
    seeds = opts.seeds if opts.seeds is not None else (QUICK["seeds"] if opts.quick else None)
    episodes = opts.episodes if opts.episodes is not None else (QUICK["episodes"] if opts.quick else None)
    if seeds is not None:
        out.append(f"evaluation.seeds={seeds}")
    if episodes is not None:
        out.append(f"evaluation.episodes={episodes}")
    if opts.quick:
        out += [f"evaluation.validation_seeds={QUICK['validation_seeds']}",
                f"evaluation.validation_episodes={QUICK['validation_episodes']}"]
    steps = opts.train_steps if opts.train_steps is not None else (QUICK["train_steps"] if opts.quick else None)
    for i in learned_indices(scn):
        if steps is not None:
            out.append(f"policies[{i}].train_steps={steps}")
        if opts.train_seed:
            out.append(f"policies[{i}].train_seed={opts.train_seed}")
    return out


def modify(scn: Scenario, fn: Callable[[dict], None]) -> Scenario:
    """A copy of ``scn`` changed by ``fn(data)`` on its dict form, validated again (the
    source file is kept, so relative paths still resolve against it)."""
    data = scn.model_dump(mode="json")
    fn(data)
    return scenario_from_dict(data, source=scn.source)


def apply_overrides(scn: Scenario, overrides: Sequence[str]) -> Scenario:
    """``--set`` items applied to an already loaded (possibly modified) scenario."""
    if not overrides:
        return scn
    from rarrl_des.scenario import parse_override, set_path

    def fn(d: dict) -> None:
        for item in overrides:
            key, value = parse_override(item)
            set_path(d, key, value, where=f"{scn.source or '<scenario>'}: --set")

    return modify(scn, fn)


def ensure_policies(scn: Scenario, wanted: Sequence[dict[str, Any]]) -> Scenario:
    """Append each policy of ``wanted`` whose label (``name``, else kind) is not in ``scn``."""
    have = {p.label for p in scn.policies}
    missing = [dict(w) for w in wanted if (w.get("name") or w["kind"]) not in have]
    if not missing:
        return scn
    return modify(scn, lambda d: d["policies"].extend(missing))


def with_sampled(scn: Scenario) -> Scenario:
    """Add, after each learned policy, the same policy evaluated by sampling
    (``<label>_sampled``, ``deterministic: false``; same checkpoint, no extra training).

    Greedy evaluation takes the most probable of the 7 joint actions; a policy that spreads
    its thinking probability over several THINK actions, or thinks with probability below
    one half, never thinks greedily although it was trained (and scored in training) as the
    stochastic policy. Both are reported.
    """
    def fn(d: dict) -> None:
        out = []
        labels = {p.get("name") or p["kind"] for p in d["policies"]}
        for p in d["policies"]:
            out.append(p)
            label = p.get("name") or p["kind"]
            if (p["kind"] in LEARNED and p.get("deterministic", True)
                    and not label.endswith(SAMPLED) and label + SAMPLED not in labels):
                out.append({**p, "name": label + SAMPLED, "deterministic": False})
        d["policies"] = out

    return modify(scn, fn)


def set_policies(scn: Scenario, policies: Sequence[dict[str, Any]], reference: str | None = None) -> Scenario:
    """Replace the policy list (and the reference of the paired tests)."""
    def fn(d: dict) -> None:
        d["policies"] = [dict(p) for p in policies]
        d["evaluation"]["reference"] = reference

    return modify(scn, fn)


def prepare(scn: Scenario, opts: StudyOpts, *, name: str | None = None,
            evaluation: dict[str, Any] | None = None) -> Scenario:
    """Final form of a study's scenario: the study's own evaluation settings, then the
    user's ``--set`` items, then the run size (seeds, episodes, training steps)."""
    if name is not None or evaluation:
        def fn(d: dict) -> None:
            if name is not None:
                d["name"] = name
            for k, v in (evaluation or {}).items():
                d["evaluation"][k] = v

        scn = modify(scn, fn)
    scn = apply_overrides(scn, opts.overrides)
    return apply_overrides(scn, sizing_overrides(scn, opts))


def load(path: Path | str) -> Scenario:
    return load_scenario(path)


# --------------------------------------------------------------------------------------------
# Training up front (shared cache, parallel)


def _train_group(scns: list[Scenario]) -> list[str]:
    """Train (or find cached) every learned policy of these scenarios, in order."""
    from rarrl_des.rl.cache import ensure_trained

    paths: list[str] = []
    for scn in scns:
        paths += [str(p) for p in ensure_trained(scn).values()]
    return paths


def training_groups(scns: Iterable[Scenario]) -> list[list[Scenario]]:
    """The trainings the scenarios need, as groups that must run in order.

    Each learned policy without a checkpoint becomes a one-policy scenario; a constrained PPO
    without a ``cost_limit`` joins the group of the RARRL policy (same world, variant, seed and
    steps) whose cost sets its C_max. Equal trainings (same cache key) are kept once. Groups are
    independent of each other and may train in parallel.
    """
    from dataclasses import replace as dc_replace

    from rarrl_des.rl.spec import cached_checkpoint, spec_for

    groups: dict[str, list[Scenario]] = {}
    seen: set[str] = set()
    for scn in scns:
        for p in scn.policies:
            if not p.is_learned or p.checkpoint:
                continue
            spec = spec_for(p, scn)
            path = str(cached_checkpoint(scn, spec))
            if path in seen:
                continue
            seen.add(path)
            partner = dc_replace(spec, kind="ppo", cost_limit=None)
            key = str(cached_checkpoint(scn, partner)) if p.cost_limit is None else path
            one = modify(scn, lambda d, p=p: (d.__setitem__("policies", [p.model_dump(mode="json")]),
                                              d["evaluation"].__setitem__("reference", None)))
            groups.setdefault(key, []).append(one)
    for g in groups.values():  # RARRL before the constrained PPO that takes its cost
        g.sort(key=lambda s: s.policies[0].kind != "ppo")
    return list(groups.values())


def pretrain(scns: Iterable[Scenario], workers: int = 1, log: Callable[[str], None] | None = None,
             progress: ProgressFactory | None = None) -> None:
    """Train every learned policy the scenarios need (``training_groups``), ``workers``
    trainings at a time, into the cache (``$RARRL_DES_CACHE``). Each training itself is
    single-threaded and deterministic, so the checkpoints do not depend on ``workers``."""
    todo = training_groups(scns)
    if not todo:
        return
    say = log or _stderr
    t0 = time.perf_counter()
    advance = progress("training learned policies", len(todo)) if progress else None
    from rarrl_des._pool import imap_unordered

    for _i, _paths in imap_unordered(_train_group, [(g,) for g in todo], workers):
        if advance:
            advance(1)
    say(f"  trained/checked {sum(len(g) for g in todo)} learned policies in "
        f"{time.perf_counter() - t0:.0f} s")


# --------------------------------------------------------------------------------------------
# Running


def run(scn: Scenario, run_dir: Path, opts: StudyOpts, command: str = "") -> Results:
    """``run_scenario`` into ``run_dir`` (replaced if it exists).

    With a sampled learned policy, torch's generator is seeded first (``SAMPLING_SEED`` plus
    the scenario's base seed) and the run uses one process, so that its decisions are
    reproducible: the jobs then run in a fixed order in this process.
    """
    workers = opts.workers
    if any(p.is_learned and not p.deterministic for p in scn.policies):
        import torch

        from rarrl_des.rl.cache import ensure_trained, make_learned_decider

        # Train and load every learned policy first: building a network draws from torch's
        # generator (and training reseeds it), and a policy already loaded in this process
        # (by an earlier run) would not, so the sampled decisions would depend on history.
        ensure_trained(scn)
        for p in scn.policies:
            if p.is_learned:
                make_learned_decider(p, scn)
        torch.manual_seed(SAMPLING_SEED + scn.evaluation.base_seed)
        workers = 1
    opts.say(f"  running {scn.name} -> {_rel(run_dir)}")
    return run_scenario(scn, run_dir, workers=workers, progress=opts.progress,
                        overwrite=True, command=command)


def seeds_text(scn: Scenario) -> str:
    """Every seed a run used, in words (test, validation, train)."""
    ev = scn.evaluation
    parts = [f"test seeds {ev.base_seed}..{ev.base_seed + ev.seeds - 1} x {ev.episodes} episodes "
             f"(split `test`)"]
    tunable = [p.label for p in scn.policies
               if (p.kind == "fixed" and isinstance(p.k, list) and len(p.k) > 1)
               or (p.kind == "heuristic" and isinstance(p.threshold, list) and len(p.threshold) > 1)]
    if tunable:
        parts.append(f"tuning of {', '.join(tunable)} on validation seeds {ev.base_seed}.."
                     f"{ev.base_seed + ev.validation_seeds - 1} x {ev.validation_episodes} episodes "
                     f"(split `validation`)")
    learned = [p for p in scn.policies if p.is_learned]
    trained = sorted({(p.train_seed, p.train_steps) for p in learned if not p.checkpoint})
    if trained:
        parts.append("training on split `train`: " + "; ".join(
            f"train_seed {s}, {n:,} steps" for s, n in trained))
    loaded = [p.label for p in learned if p.checkpoint]
    if loaded:
        parts.append(f"{', '.join(loaded)} loaded from checkpoint(s), not retrained")
    sampled = [p.label for p in learned if not p.deterministic]
    if sampled:
        parts.append(f"{', '.join(sampled)}: actions sampled, torch seed {SAMPLING_SEED + ev.base_seed}, "
                     "one process")
    return "; ".join(parts)


def seeds_record(scn: Scenario) -> dict[str, Any]:
    ev = scn.evaluation
    return {
        "test": {"split": "test", "seeds": list(range(ev.base_seed, ev.base_seed + ev.seeds)),
                 "episodes": ev.episodes},
        "validation": {"split": "validation",
                       "seeds": list(range(ev.base_seed, ev.base_seed + ev.validation_seeds)),
                       "episodes": ev.validation_episodes},
        "train": {p.label: {"train_seed": p.train_seed, "train_steps": p.train_steps,
                            "checkpoint": p.checkpoint}
                  for p in scn.policies if p.is_learned},
    }


# --------------------------------------------------------------------------------------------
# Statistics from episode records


def episode_re(ep: pd.DataFrame) -> pd.Series:
    """Per-episode resource efficiency (docs/metrics.md): success / (1 + tokens / budget)."""
    return ep["success"].astype(float) / (1.0 + ep["tokens"].astype(float) / ep["budget_total"].astype(float))


#: Per-episode columns aggregated by ``per_seed``: name -> episode column (or function).
SEED_METRICS: dict[str, Any] = {
    "tsr": "success", "el": "steps", "re": episode_re, "ri": "ri", "tokens": "tokens",
    "time_s": "time_s", "llm_time_s": "llm_time_s",
}


def per_seed(episodes: pd.DataFrame, by: Sequence[str] = ("policy", "condition"),
             metrics: dict[str, Any] | None = None) -> pd.DataFrame:
    """Mean and std over seeds of each metric's per-seed mean: columns ``m`` and ``m_std``.

    ``rf`` is the pooled per-step reasoning rate of each seed (``sum ri / sum steps``).
    """
    metrics = metrics or SEED_METRICS
    ep = episodes.copy()
    cols = {}
    for name, src in metrics.items():
        ep[f"_{name}"] = src(ep) if callable(src) else ep[src].astype(float)
        cols[name] = f"_{name}"
    keys = list(by) + ["seed"]
    g = ep.groupby(keys, sort=False)
    seed_df = g[[c for c in cols.values()]].mean()
    seed_df["_rf"] = g["ri"].sum() / g["steps"].sum().clip(lower=1)
    seed_df = seed_df.reset_index()
    out = []
    for key, sub in seed_df.groupby(list(by), sort=False):
        key = key if isinstance(key, tuple) else (key,)
        row = dict(zip(by, key, strict=True))
        row["n_seeds"] = len(sub)
        for name in list(metrics) + ["rf"]:
            x = sub[f"_{name}"].to_numpy(dtype=float)
            row[name] = float(x.mean())
            row[f"{name}_std"] = float(x.std(ddof=1)) if len(x) > 1 else 0.0
        out.append(row)
    return pd.DataFrame(out)


def paired_diff(episodes: pd.DataFrame, col: str, a: dict[str, str], b: dict[str, str]) -> dict[str, float]:
    """``mean(col | b) - mean(col | a)`` over the episodes both have (same seed, episode and
    robot: common random numbers), its standard error and the paired t-test p-value."""
    from rarrl_des.metrics import paired_pvalue

    key = ["seed", "episode", "robot"]

    def pick(sel: dict[str, str]) -> pd.Series:
        m = np.ones(len(episodes), dtype=bool)
        for k, v in sel.items():
            m &= (episodes[k] == v).to_numpy()
        return episodes[m].set_index(key)[col].astype(float)

    xa, xb = pick(a), pick(b)
    common = xa.index.intersection(xb.index)
    d = (xb.loc[common] - xa.loc[common]).to_numpy(dtype=float)
    n = len(d)
    return {
        "diff": float(d.mean()) if n else math.nan,
        "diff_se": float(d.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan,
        "p": paired_pvalue(xb.loc[common].to_numpy(), xa.loc[common].to_numpy()) if n > 1 else math.nan,
        "n": n,
    }


# --------------------------------------------------------------------------------------------
# Formatting and output


def pm(x: float, s: float | None = None, *, scale: float = 1.0, decimals: int = 1, mark: str = "") -> str:
    """``x ± s`` with ``decimals`` after scaling (``—`` for NaN)."""
    if x is None or not np.isfinite(x):
        return "—"
    cell = f"{x * scale:,.{decimals}f}"
    if s is not None and np.isfinite(s):
        cell += f" ± {s * scale:,.{decimals}f}"
    return cell + mark


def num(x: float, *, scale: float = 1.0, decimals: int = 1, signed: bool = False) -> str:
    if x is None or not np.isfinite(x):
        return "—"
    return f"{x * scale:+,.{decimals}f}" if signed else f"{x * scale:,.{decimals}f}"


def base_label(label: str) -> str:
    """``ppo_sampled`` -> ``ppo``: the policy a sampled entry evaluates."""
    return label[: -len(SAMPLED)] if label.endswith(SAMPLED) else label


def paper_key(label: str) -> str:
    """The paper's row a policy compares with (``ppo`` and ``ppo_sampled``: ``RARRL``)."""
    return PAPER_NAMES.get(base_label(label), base_label(label))


def paper_name(label: str, kind: str | None = None) -> str:
    """A row label in the paper's terms: ``Heuristic``, ``RARRL`` (greedy evaluation, the
    default), ``RARRL (sampled)``; other labels unchanged."""
    base = base_label(label)
    name = PAPER_NAMES.get(base, base)
    return f"{name} (sampled)" if label.endswith(SAMPLED) else name


def write_table(df: pd.DataFrame, out_dir: Path, name: str, *, shown: pd.DataFrame | None = None,
                title: str = "", legend: str = "") -> str:
    """``name.csv`` (the numbers, ``df``) and ``name.md`` (``shown``, the display strings, or
    ``df``); returns the Markdown block (title, table, legend)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    write_csv(df, out_dir / f"{name}.csv")
    md = to_markdown(shown if shown is not None else df)
    block = "\n\n".join(x for x in (f"**{title}**" if title else "", md, legend) if x)
    atomic_write_text(out_dir / f"{name}.md", block + "\n")
    return block


def write_json(path: Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, default=str) + "\n")


def write_study_report(out_dir: Path, title: str, question: str, command: str,
                       sections: Sequence[str], figures: Sequence[tuple[str, str]],
                       runs: Sequence[tuple[str, Scenario]], notes: Sequence[str] = (),
                       elapsed_s: float | None = None) -> Path:
    """``report.md`` of a study: the question, the command, seeds per run, tables, figures."""
    parts = [f"# {title}", "", question.strip(), "", "## Command", "", "```", command, "```", ""]
    parts += ["## Runs and seeds", ""]
    for rel, scn in runs:
        parts.append(f"- [`{rel}`]({rel}/report.md) (`{rel}/scenario.resolved.yaml`): {seeds_text(scn)}")
    parts.append("")
    if notes:
        parts += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    parts += ["## Tables", ""]
    for s in sections:
        parts += [s, ""]
    if figures:
        parts += ["## Figures", ""]
        for fn, cap in figures:
            parts += [f"![{cap}]({fn})", "", f"*{cap}*", ""]
    if elapsed_s is not None:
        parts += [f"_Wall-clock time of this study: {elapsed_s:.0f} s._", ""]
    out = out_dir / "report.md"
    atomic_write_text(out, "\n".join(parts))
    write_json(out_dir / "seeds.json", {rel: seeds_record(scn) for rel, scn in runs})
    return out


def new_figure(width: float, height: float, ncols: int = 1, nrows: int = 1):
    """A matplotlib figure (Agg, no pyplot state) with its axes."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=110)
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def save_figure(fig: Any, path: Path, rect: Sequence[float] | None = None) -> Path:
    from rarrl_des.report.tables import atomic_write

    fig.tight_layout(rect=rect)
    return atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=110), binary=True)


def main_guard(main: Callable[[list[str] | None], int]) -> None:
    """Run a study's ``main`` with user errors as one line and exit code 2."""
    from rarrl_des.errors import UserError

    try:
        raise SystemExit(main(None))
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None


def elapsed(t0: float) -> float:
    return time.perf_counter() - t0


os.environ.setdefault("MPLBACKEND", "Agg")
