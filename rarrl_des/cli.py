"""The ``rarrl-des`` command line: run, validate, trace, calibrate, train, sweep, report.

Mistakes in the input end with one line naming the file and field, and exit code 2
(``--debug`` shows the traceback). Ctrl-C stops promptly and says what was kept.
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from .errors import UserError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="When should an LLM-driven robot think? Discrete-event studies of the RARRL paper.",
    pretty_exceptions_enable=False,
)
console = Console(stderr=True)
# Tables are wide: when printing to a file or pipe, do not squeeze them into 80 columns.
out_console = Console() if sys.stdout.isatty() else Console(width=200)

_STATE = {"debug": False}


@app.callback()
def _main(
    debug: Annotated[bool, typer.Option("--debug", help="Show full tracebacks on errors.")] = False,
) -> None:
    _STATE["debug"] = debug


@contextlib.contextmanager
def progress_bars() -> Iterator:
    """A rich progress display; yields ``factory(description, total) -> advance(n, info=None)``.

    ``info`` (a training diagnostics dict) shows SPS, return, TSR and tokens beside the bar.
    """
    prog = Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
        TimeElapsedColumn(), TimeRemainingColumn(), TextColumn("{task.fields[info]}"),
        console=console, transient=False,
    )

    def factory(description: str, total: int):
        task = prog.add_task(description, total=total, info="")

        def advance(n: int, info: dict | None = None) -> None:
            fields = {}
            if info:
                fields["info"] = (f"SPS {info.get('sps', 0):.0f}  return {info.get('return_mean', 0):+.2f}"
                                  f"  TSR {100 * info.get('tsr', 0):.0f}%  tokens {info.get('tokens_mean', 0):.0f}")
            prog.update(task, advance=n, **fields)

        return advance

    with prog:
        yield factory


def _command_line() -> str:
    return "rarrl-des " + " ".join(sys.argv[1:])


SetOpt = Annotated[Optional[list[str]], typer.Option(
    "--set", help="Override a scenario key, e.g. --set llm.latency.inflation=1.5 (repeatable).")]


@app.command()
def run(
    scenario: Annotated[Path, typer.Argument(help="Scenario YAML file.")],
    out: Annotated[Optional[Path], typer.Option(help="Run directory (default: runs/<name>-<time>).")] = None,
    seeds: Annotated[Optional[int], typer.Option(min=1, help="Test seeds (default: the scenario's).")] = None,
    episodes: Annotated[Optional[int], typer.Option(min=1, help="Episodes per seed (default: the scenario's).")] = None,
    workers: Annotated[Optional[int], typer.Option(min=1, help="Worker processes (default: the scenario's).")] = None,
    set_: SetOpt = None,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing run directory.")] = False,
) -> None:
    """Run every policy x condition x seed of a scenario: table, figures, run directory."""
    from ._pool import freeze_import_heap
    from .experiment import run_scenario
    from .report.tables import console_table
    from .scenario import load_scenario

    freeze_import_heap()  # a CLI process: keep the import heap out of the cycle collector

    scn = load_scenario(scenario, set_ or ())
    if out is None:
        out = Path("runs") / f"{scn.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    t0 = time.perf_counter()
    try:
        with progress_bars() as bars:
            res = run_scenario(scn, out, seeds=seeds, episodes=episodes, workers=workers,
                               progress=bars, overwrite=overwrite, command=_command_line())
    except KeyboardInterrupt:
        kept = (f"{out} was left as it was" if out.exists() else f"{out} was not created")
        learned = any(p.is_learned for p in scn.policies)
        _STATE["interrupted"] = (f"interrupted: nothing was written ({kept}; the run's temporary "
                                 "folder was removed)" + ("; policies trained before the "
                                 "interrupt stay in the cache" if learned else ""))
        raise
    out_console.print(console_table(res.summary))
    wall = time.perf_counter() - t0
    console.print(f"{res.n_episodes} episodes, {res.n_steps} decision steps in {wall:.1f} s; "
                  f"results in [bold]{res.out_dir}[/]")


@app.command()
def validate(
    scenario: Annotated[Path, typer.Argument(help="Scenario YAML file.")],
    set_: SetOpt = None,
) -> None:
    """Check a scenario file (schema, ranges, referenced files) without running it."""
    from .scenario import condition_scenarios, load_scenario, world_config

    scn = load_scenario(scenario, set_ or ())
    for _name, cs in condition_scenarios(scn):
        for p in cs.policies:
            world_config(cs, variant=getattr(p, "variant", "full"))
    conds = [c.name for c in scn.conditions] or ["default"]
    out_console.print(f"{scenario}: ok ({scn.task.kind}; policies: "
                      f"{', '.join(p.label for p in scn.policies)}; conditions: {', '.join(conds)})")


@app.command()
def trace(
    scenario: Annotated[Path, typer.Argument(help="Scenario YAML file.")],
    policy: Annotated[str, typer.Option(help="Policy name (as in the scenario).")],
    seed: Annotated[int, typer.Option(help="Test seed.")] = 0,
    episode: Annotated[int, typer.Option(help="Episode index within the seed.")] = 0,
    condition: Annotated[Optional[str], typer.Option(help="Condition name (default: the first).")] = None,
    out: Annotated[Optional[Path], typer.Option(help="Write the event log (CSV) and a timeline PNG here.")] = None,
    set_: SetOpt = None,
) -> None:
    """Draw one episode and dump its event log (and a timeline with --out)."""
    from .experiment import trace_episode
    from .scenario import load_scenario

    scn = load_scenario(scenario, set_ or ())
    recs, steps = trace_episode(scn, policy, seed=seed, episode=episode, condition=condition)
    for s in steps:
        calls = "; ".join(f"{r} wait {w:.2f}s total {lat:.2f}s{'' if ok else ' FAILED'}"
                          for r, _t, w, lat, ok in s.calls)
        out_console.print(
            f"t={s.t_start:7.2f}-{s.t_end:7.2f}s  step {s.step:2d}  robot {s.robot}  "
            f"{s.stage:>16}  u={s.u:.2f}  {s.action:<22} {s.executed:<14} "
            f"{'FAIL' if s.failed else 'ok  '}  tok {s.tokens:4d}  r {s.reward:+.3f}"
            + (f"  [{calls}]" if calls else ""))
    for r in recs:
        out_console.print(f"robot {r.robot}: {'success' if r.success else 'failure'} after "
                          f"{r.steps} steps, {r.time_s:.1f} s, {r.tokens} tokens, return {r.return_:+.3f}")
    if out is not None:
        import pandas as pd

        from .report.figures import plot_timeline

        out.mkdir(parents=True, exist_ok=True)
        rows = [{**{k: getattr(s, k) for k in ("robot", "step", "t_start", "exec_start", "t_end",
                                              "action", "executed", "failed", "stage", "u",
                                              "tokens", "reward", "budget_left")},
                 "calls": ";".join(f"{r}:{t:.4f}:{w:.4f}:{lat:.4f}:{int(ok)}" for r, t, w, lat, ok in s.calls)}
                for s in steps]
        pd.DataFrame(rows).to_csv(out / "trace.csv", index=False)
        plot_timeline({policy: [s for s in steps if s.robot == 0]}, out / "timeline.png",
                      title=f"{policy}, seed {seed}, episode {episode}",
                      outcomes={policy: bool(recs[0].success)})
        console.print(f"wrote {out / 'trace.csv'} and {out / 'timeline.png'}")


@app.command()
def calibrate(
    latencies: Annotated[Path, typer.Argument(help="CSV (or one number per line) of measured latencies in seconds.")],
    column: Annotated[Optional[str], typer.Option(help="Column holding the latencies.")] = None,
    out: Annotated[Optional[Path], typer.Option(help="Output folder (default: <trace>_calibration/).")] = None,
    dist: Annotated[Optional[str], typer.Option(help="Force the block's distribution (lognormal, gamma, weibull, empirical).")] = None,
) -> None:
    """Fit lognormal, gamma and Weibull to measured LLM latencies; print a scenario block."""
    from .calibrate import run_calibrate

    run_calibrate(latencies, column=column, out_dir=out, dist=dist, console=out_console)


@app.command()
def train(
    scenario: Annotated[Path, typer.Argument(help="Scenario YAML file (trains on its nominal condition).")],
    policy: Annotated[str, typer.Option(help="ppo, constrained_ppo, or an ablation: no_budget, no_history, planner_only, verifier_only, fixed_level.")] = "ppo",
    steps: Annotated[int, typer.Option(min=1, help="Environment steps.")] = 60_000,
    seed: Annotated[int, typer.Option(help="Training seed.")] = 0,
    out: Annotated[Optional[Path], typer.Option(help="Output folder (default: runs/train-<name>-<policy>-s<seed>).")] = None,
    cost_limit: Annotated[Optional[float], typer.Option(help="Constrained PPO: C_max in kilo-tokens per episode.")] = None,
    history_encoder: Annotated[str, typer.Option(help="pool, gru or flat.")] = "pool",
    update_dtype: Annotated[str, typer.Option(help="float32, or bfloat16: the PPO update's matrix products in bfloat16 (1.1-1.4x faster training on CPUs with native bfloat16, much slower without; results differ).")] = "float32",
    set_: SetOpt = None,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing output folder.")] = False,
) -> None:
    """Train an orchestration policy (RARRL) with PPO through the step-level adapter."""
    from .rl.train import TrainSpec, train_policy
    from .scenario import LEARNED_KINDS, load_scenario

    variants = ("no_budget", "no_history", "planner_only", "verifier_only", "fixed_level")
    if policy in LEARNED_KINDS:
        kind, variant = policy, "full"
    elif policy in variants:
        kind, variant = "ppo", policy
    else:
        raise UserError(f"--policy {policy!r}: expected ppo, constrained_ppo or one of {list(variants)}")
    if history_encoder not in ("pool", "gru", "flat"):
        raise UserError(f"--history-encoder {history_encoder!r}: expected pool, gru or flat")
    if update_dtype not in ("float32", "bfloat16"):
        raise UserError(f"--update-dtype {update_dtype!r}: expected float32 or bfloat16")
    scn = load_scenario(scenario, set_ or ())
    if kind == "constrained_ppo" and cost_limit is None:
        raise UserError("--cost-limit is required for constrained_ppo (kilo-tokens per episode; "
                        "in `rarrl-des run` it defaults to RARRL's own cost)")
    out = out or Path("runs") / f"train-{scn.name}-{policy}-s{seed}"
    from ._io import check_replaceable, check_writable

    check_replaceable(out, overwrite, "output folder")  # before training, not after
    check_writable(out, "output folder")
    spec = TrainSpec(kind=kind, variant=variant, steps=steps, seed=seed,
                     history_encoder=history_encoder, cost_limit=cost_limit,
                     per_second_discount=scn.reward.per_second_discount, update_dtype=update_dtype)
    last = [0]
    try:
        with progress_bars() as bars:
            advance = bars(f"training {policy}", steps)

            def on_update(diag: dict) -> None:
                advance(int(diag["global_step"]) - last[0], diag)
                last[0] = int(diag["global_step"])

            path = train_policy(scn, spec, out, progress=on_update, cost_limit=cost_limit)
    except KeyboardInterrupt:
        kept = (f"{out} was left as it was" if out.exists() else f"{out} was not created")
        _STATE["interrupted"] = (f"interrupted after {last[0]} of {steps} training steps: no "
                                 f"checkpoint was written ({kept})")
        raise
    console.print(f"checkpoint {path} (+ policy.json), train_log.csv, learning_curve.png in {out}")


@app.command()
def sweep(
    sweep_file: Annotated[Path, typer.Argument(help="Sweep YAML file (base scenario + grid, list or zip).")],
    out: Annotated[Optional[Path], typer.Option(help="Sweep folder (default: runs/sweeps/<name>); re-running into it resumes.")] = None,
    backend: Annotated[str, typer.Option(help="serial, process or ray.")] = "serial",
    workers: Annotated[Optional[int], typer.Option(min=1, help="Parallel cells (process, ray; default 2).")] = None,
    address: Annotated[Optional[str], typer.Option(help="Join the ray cluster at ADDR (with --backend ray).")] = None,
    episodes: Annotated[Optional[int], typer.Option(min=1, help="Episodes per seed in every cell.")] = None,
    seeds: Annotated[Optional[int], typer.Option(min=1, help="Test seeds in every cell.")] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace a sweep folder that holds another sweep.")] = False,
    plots: Annotated[bool, typer.Option("--plots/--no-plots", help="Draw TSR, time, tokens and queue wait against the swept keys.")] = True,
) -> None:
    """Run a parameter sweep: one row per cell x policy x condition, plots; resumable."""
    from .sweep import sweep_command

    with progress_bars() as bars:
        sweep_command(sweep_file, out, backend=backend, workers=workers, address=address,
                      episodes=episodes, seeds=seeds, overwrite=overwrite, progress=bars,
                      plots=plots, echo=lambda m: console.print(m, markup=False, highlight=False, soft_wrap=True))


@app.command()
def reproduce(
    out: Annotated[Path, typer.Option(help="Output folder for every study.")] = Path("runs/reproduce"),
    quick: Annotated[bool, typer.Option(help="Fewer seeds, episodes and training steps (same code paths).")] = False,
    workers: Annotated[int, typer.Option(min=1, help="Worker processes.")] = 2,
    study: Annotated[Optional[list[str]], typer.Option(help="Run only these studies (repeatable).")] = None,
) -> None:
    """Regenerate every table and figure of the RARRL paper on this model (docs/results.md)."""
    from .reproduce import reproduce as run_reproduce

    with progress_bars() as bars:
        readme = run_reproduce(out, quick=quick, progress=bars, workers=workers, studies=study,
                               log=lambda m: console.print(m, markup=False, highlight=False, soft_wrap=True))
    console.print(f"done: {readme}")


@app.command()
def report(
    run_dir: Annotated[Path, typer.Argument(help="A run directory written by `rarrl-des run`.")],
    reference: Annotated[Optional[str], typer.Option(help="Policy for the paired t-tests (default: the scenario's).")] = None,
) -> None:
    """Recompute summary.csv, the summary figures and report.md from a run's episodes."""
    import pandas as pd

    from .metrics import summarize
    from .report import figures
    from .report.markdown import write_report
    from .report.tables import console_table, write_csv
    from .scenario import load_scenario

    episodes_path = run_dir / "episodes.parquet"
    if not episodes_path.is_file():
        raise UserError(f"{run_dir}: not a run directory (no episodes.parquet)")
    scn = load_scenario(run_dir / "scenario.resolved.yaml")
    episodes = pd.read_parquet(episodes_path)
    labels = list(dict.fromkeys(episodes["policy"]))
    ref = reference or scn.reference_policy
    if ref not in labels:
        raise UserError(f"--reference {ref!r}: not a policy of this run ({labels})")
    params = {(p, c): v for (p, c), v in
              episodes.groupby(["policy", "condition"], sort=False)["params"].first().items()}
    summary = summarize(episodes, ref, params)
    write_csv(summary, run_dir / "summary.csv")
    figures.plot_tsr_vs_tokens(summary, run_dir / "tsr_vs_tokens.png")
    figures.plot_metric_bars(summary, "tsr", run_dir / "tsr_by_condition.png", "TSR (%)")
    figs = [f for f in ("tsr_vs_tokens.png", "tsr_by_condition.png", "timeline.png")
            if (run_dir / f).exists()]
    seeds = sorted(episodes.loc[episodes["split"] == "test", "seed"].unique())
    per_seed = int(episodes.groupby(["policy", "condition", "seed"]).size().max() /
                   max(1, int(episodes["robot"].max()) + 1))
    seeds_info = f"test seeds {seeds[0]}..{seeds[-1]} x {per_seed} episodes" if seeds else ""
    write_report(run_dir, scn.name, scn.description, summary, figs, [], _command_line(), seeds_info)
    out_console.print(console_table(summary))
    console.print(f"rewrote summary.csv, figures and report.md in {run_dir} (reference: {ref})")


def _usage_error_types() -> tuple[tuple[type, ...], tuple[type, ...]]:
    """The exception classes of a command-line usage error and of an abort.

    Typer 0.29+ carries its own copy of click (``typer.exceptions.TyperException`` is the base
    of its usage errors); older typer releases use click itself, which is then installed. Only
    what is importable is used: click is not a dependency of this project.
    """
    usage: list[type] = []
    abort: list[type] = [typer.Abort]
    with contextlib.suppress(ImportError):
        from typer.exceptions import TyperException

        usage.append(TyperException)
    with contextlib.suppress(ImportError):
        import click

        usage.append(click.exceptions.ClickException)
        abort.append(click.exceptions.Abort)
    return tuple(usage), tuple(abort)


def main() -> None:
    """Console entry point: one-line errors with exit code 2, tracebacks only with --debug.

    Ctrl-C (and SIGTERM) stop the command and print what was kept; exit code 130 (143).
    """
    import signal

    from rich.text import Text

    from .errors import EpisodeError

    debug = "--debug" in sys.argv

    def error_line(msg: str, hint: str = "") -> None:
        # Plain text: a message is never read as rich markup (e.g. 'conditions[slow]').
        console.print(Text.assemble(("error:", "red"), " ", msg, hint), soft_wrap=True)

    def interrupted(code: int = 130) -> None:
        console.print(_STATE.get("interrupted") or
                      "interrupted: finished results already written are kept; "
                      "nothing half-written was left", highlight=False, soft_wrap=True, markup=False)
        sys.exit(code)

    def on_sigterm(signum, frame) -> None:
        _STATE["signal"] = signum
        raise KeyboardInterrupt

    with contextlib.suppress(ValueError):  # not in the main thread
        signal.signal(signal.SIGTERM, on_sigterm)
    try:
        rc = app(standalone_mode=False)
    except UserError as e:
        if debug:
            raise
        error_line(str(e))
        sys.exit(e.exit_code)
    except EpisodeError as e:
        if debug:
            raise
        error_line(str(e), " (an internal error: rerun with --debug for the traceback)")
        sys.exit(e.exit_code)
    except (typer.Exit, SystemExit) as e:
        code = getattr(e, "exit_code", None)
        if code is None:
            code = getattr(e, "code", 0)
        sys.exit(code or 0)
    except KeyboardInterrupt:
        interrupted(128 + _STATE["signal"] if "signal" in _STATE else 130)
    except Exception as e:  # usage errors (bad option, missing argument, value out of range)
        usage, abort = _usage_error_types()
        if isinstance(e, usage) and hasattr(e, "show"):
            if debug:
                raise
            e.show()
            sys.exit(2)
        if isinstance(e, abort):
            interrupted(130)
        raise
    # Without standalone mode typer turns Ctrl-C into exit code 130 and returns the code of
    # a ``typer.Exit`` instead of exiting with it.
    if isinstance(rc, int) and not isinstance(rc, bool) and rc:
        if rc == 130:
            interrupted(128 + _STATE["signal"] if "signal" in _STATE else 130)
        sys.exit(rc)


if __name__ == "__main__":  # pragma: no cover
    main()
