"""``rarrl-des train``: one orchestration policy, its checkpoint, log and learning curve.

torch, pandas and matplotlib are imported inside the command, when it runs: ``rarrl-des
--help`` does not load them.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from .._io import check_replaceable, check_writable, write_marker
from ..errors import UserError
from .common import STATE, SetOpt, check_train_seeds, console, echo, progress_bars

#: ``--policy`` values that train RARRL on an ablated world.
VARIANTS = ("no_budget", "no_history", "planner_only", "verifier_only", "fixed_level")


def _kind_and_variant(policy: str, kinds: tuple[str, ...]) -> tuple[str, str]:
    if policy in kinds:
        return policy, "full"
    if policy in VARIANTS:
        return "ppo", policy
    raise UserError(f"--policy {policy!r}: expected ppo, constrained_ppo or one of {list(VARIANTS)}")


def best_line(log) -> str:
    """Where a training's best validation return was (its ``policy_best.pt``), from its log."""
    if "selected" not in log or not (log["selected"].astype(str).str.lower() == "true").any():
        return "no validation return (no policy_best.pt)"
    r = log[log["selected"].astype(str).str.lower() == "true"].iloc[0]
    return (f"best validation return {r['val_return']:.4f} (TSR {100 * r['val_tsr']:.1f}%, "
            f"{r['val_tokens']:,.0f} tokens) at update {int(r['update'])} of "
            f"{int(log['update'].iloc[-1])}, step {int(r['global_step']):,}: policy_best.pt "
            f"(select: best_validation); the last update's is policy.pt (select: last)")


def stop_line(path: Path) -> str:
    """Where ``early_stop_patience`` ended a training (its ``policy.json``), or nothing."""
    meta = json.loads(path.with_suffix(".json").read_text())
    at = meta.get("stopped_early_at_update")
    if at is None:
        return ""
    return (f"; stopped early at update {at} (step {meta['training_steps']:,}): no new best "
            "validation return in early_stop_patience validations")


def _train_several(scn, spec, out: Optional[Path], n: int, workers: Optional[int], backend: str,
                   address: Optional[str]) -> None:
    """``--train-seeds N``: seeds ``spec.seed ..`` in parallel (``rl.cache.train_all``), each
    into the training cache (or ``out/s<seed>``) with its learning curve."""
    # imported when the command runs (see the module docstring)
    import pandas as pd

    from .._pool import cpu_count
    from ..report.figures import plot_learning_curve
    from ..rl.cache import Training, train_all
    from ..rl.spec import cached_checkpoint

    todo = [Training(scn, replace(spec, seed=s),
                     out / f"s{s}" / "policy.pt" if out else cached_checkpoint(scn, replace(spec, seed=s)))
            for s in range(spec.seed, spec.seed + n)]
    if out is not None:  # marked: a later --overwrite may train into it again, nothing else may
        out.mkdir(parents=True, exist_ok=True)
        write_marker(out, "trainings")
    with progress_bars() as bars:
        train_all(todo, bars, workers or cpu_count(), backend, address)
    for t in todo:
        log = pd.read_csv(t.path.parent / "train_log.csv")
        plot_learning_curve(log, t.path.parent / "learning_curve.png",
                            title=f"{spec.kind} ({spec.variant}, seed {t.spec.seed}) on {scn.name}")
        echo(f"seed {t.spec.seed}: {best_line(log)}{stop_line(t.path)}")
    where = f"{out}/s<seed>" if out else "the training cache (`rarrl-des run` uses them)"
    console.print(f"{n} checkpoints (seeds {spec.seed}-{spec.seed + n - 1}) in {where}: "
                  "policy.pt, policy.json, policy_best.pt, policy_best.json, train_log.csv, "
                  "learning_curve.png")


def _train_one(scn, spec, policy: str, out: Optional[Path], overwrite: bool,
               cost_limit: Optional[float]) -> None:
    """One training into ``out`` (default: the training cache), its plan line first."""
    # imported when the command runs (see the module docstring)
    from ..experiment.preview import format_duration
    from ..report.figures import plot_learning_curve
    from ..rl.spec import TRAIN_STEPS_PER_CPU_S, cached_checkpoint, rollout_steps
    from ..rl.train import train_policy

    cached = out is None
    out = out or cached_checkpoint(scn, spec).parent
    if cached and (out / "policy.pt").is_file() and not overwrite:
        echo(f"{policy} for {scn.name} (seed {spec.seed}, {spec.steps:,} steps) is already trained: {out} "
             "(`rarrl-des run` uses it; --overwrite trains it again)")
        return
    check_replaceable(out, overwrite, "training folder", "train")  # before training, not after
    check_writable(out, "output folder")
    runs = rollout_steps(spec.steps)
    rounding = "" if runs == spec.steps else f" (asked {spec.steps:,}: whole rollouts of {rollout_steps(1):,} steps)"
    echo(f"plan: training {policy} on {scn.name}: {runs:,} steps{rounding}, seed {spec.seed}, "
         f"~{format_duration(runs / TRAIN_STEPS_PER_CPU_S)} on an idle CPU; into {out}"
         + (" (the training cache `rarrl-des run` reads)" if cached else ""))
    last = [0]
    try:
        with progress_bars() as bars:
            advance = bars(f"training {policy}", runs)

            def on_update(diag: dict) -> None:
                advance(int(diag["global_step"]) - last[0], diag)
                last[0] = int(diag["global_step"])

            path, log = train_policy(scn, spec, out, progress=on_update, cost_limit=cost_limit)
    except KeyboardInterrupt:
        kept = (f"{out} was left as it was" if out.exists() else f"{out} was not created")
        STATE["interrupted"] = (f"interrupted after {last[0]} of {runs} training steps: no "
                                f"checkpoint was written ({kept})")
        raise
    if len(log) >= 1:
        plot_learning_curve(log, path.parent / "learning_curve.png",
                            title=f"{spec.kind} ({spec.variant}) on {scn.name}")
    echo(f"checkpoint {path} (+ policy.json), train_log.csv, learning_curve.png in {out}")
    echo(best_line(log) + stop_line(path))


def _check_learner_options(scn: Any, init: str, ent_coef: float | None,
                           ent_coef_final: float | None) -> None:
    """The learner options a scenario entry would refuse, refused the same way."""
    if init not in ("fresh", "stage_rule"):
        raise UserError(f"--init {init!r}: expected fresh or stage_rule")
    if init == "stage_rule" and scn.fleet.robots > 1:
        raise UserError(f"--init stage_rule clones one robot's rule; {scn.source}: a fleet of "
                        f"{scn.fleet.robots} robots trains from a fresh network")
    if ent_coef_final is not None and ent_coef is None:
        raise UserError("--ent-coef-final ends a schedule that starts at --ent-coef: give both")


def train(
    scenario: Annotated[Path, typer.Argument(help="Scenario YAML file (trains on its nominal condition).")],
    policy: Annotated[str, typer.Option(help="ppo, constrained_ppo, or an ablation: no_budget, no_history, planner_only, verifier_only, fixed_level.")] = "ppo",
    steps: Annotated[int, typer.Option(min=1, help="Environment steps.")] = 60_000,
    seed: Annotated[int, typer.Option(help="Training seed (the first one with --train-seeds).")] = 0,
    train_seeds: Annotated[int, typer.Option(min=1, help="Train seeds seed .. seed + N - 1, in parallel (into the training cache, or <out>/s<seed> with --out).")] = 1,
    workers: Annotated[Optional[int], typer.Option(min=1, help="Trainings at a time with --train-seeds (default: the CPU count).")] = None,
    backend: Annotated[str, typer.Option(help="Where parallel trainings run: process (this machine's process pool) or ray.")] = "process",
    address: Annotated[Optional[str], typer.Option(help="--backend ray: the cluster's address (default: a local Ray instance).")] = None,
    out: Annotated[Optional[Path], typer.Option(help="Output folder (default: the training cache that `rarrl-des run` reads, so a later run trains nothing again).")] = None,
    cost_limit: Annotated[Optional[float], typer.Option(help="Constrained PPO: C_max in kilo-tokens per episode.")] = None,
    history_encoder: Annotated[str, typer.Option(help="pool, gru or flat.")] = "pool",
    update_dtype: Annotated[str, typer.Option(help="float32, or bfloat16: the PPO update's matrix products in bfloat16 (1.1-1.4x faster training on CPUs with native bfloat16, much slower without; results differ).")] = "float32",
    early_stop_patience: Annotated[Optional[int], typer.Option(min=1, help="End training after this many validations (every 5 updates) without a new best validation return (default: run every step). Part of the training: another cache entry.")] = None,
    early_stop_margin: Annotated[float, typer.Option(min=0.0, help="With --early-stop-patience: a validation return counts as a new best only if it beats the best by more than this.")] = 0.0,
    validation_episodes: Annotated[int, typer.Option(min=1, max=10_000, help="Validation episodes played every 5 updates (what --early-stop-patience and policy_best.pt act on). Part of the training.")] = 32,
    init: Annotated[str, typer.Option(help="fresh, or stage_rule: start the network as the scenario's tuned stage rule (behaviour cloning, then PPO; one robot). Part of the training.")] = "fresh",
    ent_coef: Annotated[Optional[float], typer.Option(min=0.0, help="Weight of the entropy bonus (default 0.01).")] = None,
    ent_coef_final: Annotated[Optional[float], typer.Option(min=0.0, help="With --ent-coef: the weight moves linearly to this by the last update.")] = None,
    set_: SetOpt = None,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing output folder.")] = False,
) -> None:
    """Train an orchestration policy (RARRL) with PPO through the step-level adapter, by
    default into the training cache that `rarrl-des run` reads (nothing is trained twice).
    Steps are whole rollouts of 2,048: another count is rounded down, and said so.
    --train-seeds N trains seeds --seed .. --seed + N - 1 in parallel."""
    # imported when the command runs (see the module docstring)
    from ..rl.spec import TrainSpec, check_randomize, rollout_steps, rule_source
    from ..scenario import LEARNED_KINDS, load_scenario

    kind, variant = _kind_and_variant(policy, LEARNED_KINDS)
    if history_encoder not in ("pool", "gru", "flat"):
        raise UserError(f"--history-encoder {history_encoder!r}: expected pool, gru or flat")
    if update_dtype not in ("float32", "bfloat16"):
        raise UserError(f"--update-dtype {update_dtype!r}: expected float32 or bfloat16")
    scn = load_scenario(scenario, set_ or ())
    _check_learner_options(scn, init, ent_coef, ent_coef_final)
    if kind == "constrained_ppo" and cost_limit is None:
        raise UserError("--cost-limit is required for constrained_ppo (kilo-tokens per episode; "
                        "in `rarrl-des run` it defaults to RARRL's own cost)")
    spec = TrainSpec(kind=kind, variant=variant, steps=steps, seed=seed,
                     history_encoder=history_encoder, cost_limit=cost_limit,
                     per_second_discount=scn.reward.per_second_discount, update_dtype=update_dtype,
                     early_stop_patience=early_stop_patience,
                     early_stop_margin=early_stop_margin, init=init,
                     init_rule=rule_source(scn) if init == "stage_rule" else "",
                     ent_coef=ent_coef, ent_coef_final=ent_coef_final,
                     validation_episodes=validation_episodes,
                     randomize=tuple((k, float(lo), float(hi)) for k, (lo, hi)
                                     in sorted(scn.training.randomize.items())))
    check_randomize(scn)  # a misspelt path trained a nominal policy, silently (issue 30 item 8)
    check_train_seeds(train_seeds, rollout_steps(spec.steps))
    if train_seeds > 1:
        if out is not None:
            check_replaceable(out, overwrite, "folder of trainings", "trainings")  # before training
            check_writable(out, "output folder")
        _train_several(scn, spec, out, train_seeds, workers, backend, address)
        return
    _train_one(scn, spec, policy, out, overwrite, cost_limit)
