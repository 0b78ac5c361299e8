"""``rarrl-des train``: one orchestration policy, its checkpoint, log and learning curve.

torch, pandas and matplotlib are imported inside the command, when it runs: ``rarrl-des
--help`` does not load them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from .._io import check_replaceable, check_writable
from ..errors import UserError
from .common import STATE, SetOpt, echo, progress_bars

#: ``--policy`` values that train RARRL on an ablated world.
VARIANTS = ("no_budget", "no_history", "planner_only", "verifier_only", "fixed_level")


def _kind_and_variant(policy: str, kinds: tuple[str, ...]) -> tuple[str, str]:
    if policy in kinds:
        return policy, "full"
    if policy in VARIANTS:
        return "ppo", policy
    raise UserError(f"--policy {policy!r}: expected ppo, constrained_ppo or one of {list(VARIANTS)}")


def _say_plan(what: str, steps: int, seed: int, out: Path, cached: bool) -> int:
    """Say what will be trained, and how long it roughly takes; returns the steps run."""
    # imported when the command runs (see the module docstring)
    from ..experiment.preview import format_duration
    from ..rl.spec import TRAIN_STEPS_PER_CPU_S, rollout_steps

    runs = rollout_steps(steps)
    rounding = ("" if runs == steps
                else f" (asked {steps:,}: whole rollouts of {rollout_steps(1):,} steps)")
    echo(f"plan: training {what}: {runs:,} steps{rounding}, seed {seed}, "
         f"~{format_duration(runs / TRAIN_STEPS_PER_CPU_S)} on an idle CPU; into {out}"
         + (" (the training cache `rarrl-des run` reads)" if cached else ""))
    return runs


def train(
    scenario: Annotated[Path, typer.Argument(help="Scenario YAML file (trains on its nominal condition).")],
    policy: Annotated[str, typer.Option(help="ppo, constrained_ppo, or an ablation: no_budget, no_history, planner_only, verifier_only, fixed_level.")] = "ppo",
    steps: Annotated[int, typer.Option(min=1, help="Environment steps.")] = 60_000,
    seed: Annotated[int, typer.Option(help="Training seed.")] = 0,
    out: Annotated[Optional[Path], typer.Option(help="Output folder (default: the training cache that `rarrl-des run` reads, so a later run trains nothing again).")] = None,
    cost_limit: Annotated[Optional[float], typer.Option(help="Constrained PPO: C_max in kilo-tokens per episode.")] = None,
    history_encoder: Annotated[str, typer.Option(help="pool, gru or flat.")] = "pool",
    update_dtype: Annotated[str, typer.Option(help="float32, or bfloat16: the PPO update's matrix products in bfloat16 (1.1-1.4x faster training on CPUs with native bfloat16, much slower without; results differ).")] = "float32",
    set_: SetOpt = None,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing output folder.")] = False,
) -> None:
    """Train an orchestration policy (RARRL) with PPO through the step-level adapter, by
    default into the training cache that `rarrl-des run` reads (nothing is trained twice).
    Steps are whole rollouts of 2,048: another count is rounded down, and said so."""
    # imported when the command runs (see the module docstring)
    from ..report.figures import plot_learning_curve
    from ..rl.spec import TrainSpec, cached_checkpoint
    from ..rl.train import train_policy
    from ..scenario import LEARNED_KINDS, load_scenario

    kind, variant = _kind_and_variant(policy, LEARNED_KINDS)
    if history_encoder not in ("pool", "gru", "flat"):
        raise UserError(f"--history-encoder {history_encoder!r}: expected pool, gru or flat")
    if update_dtype not in ("float32", "bfloat16"):
        raise UserError(f"--update-dtype {update_dtype!r}: expected float32 or bfloat16")
    scn = load_scenario(scenario, set_ or ())
    if kind == "constrained_ppo" and cost_limit is None:
        raise UserError("--cost-limit is required for constrained_ppo (kilo-tokens per episode; "
                        "in `rarrl-des run` it defaults to RARRL's own cost)")
    spec = TrainSpec(kind=kind, variant=variant, steps=steps, seed=seed,
                     history_encoder=history_encoder, cost_limit=cost_limit,
                     per_second_discount=scn.reward.per_second_discount, update_dtype=update_dtype)
    cached = out is None
    out = out or cached_checkpoint(scn, spec).parent
    if cached and (out / "policy.pt").is_file() and not overwrite:
        return echo(f"{policy} for {scn.name} (seed {seed}, {steps:,} steps) is already "
                    f"trained: {out} (`rarrl-des run` uses it; --overwrite trains it again)")
    check_replaceable(out, overwrite, "output folder")  # before training, not after
    check_writable(out, "output folder")
    runs = _say_plan(f"{policy} on {scn.name}", steps, seed, out, cached)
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
