"""``rarrl-des trace``: replay one episode and print (and with ``--out`` write) its event log.

``trace RUN_DIR`` replays a recorded episode of a run exactly (the run's scenario, tuned
parameters, ``--eval-set`` and checkpoints: the totals equal its ``episodes.parquet`` row);
``trace SCENARIO`` replays an episode of a scenario file with ``--params`` (default: each
parameter's first candidate). The simulation and the figures are imported inside the command,
when it runs: ``rarrl-des --help`` does not load them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from ..errors import UserError
from .common import SetOpt, echo, out_console


def trace(
    target: Annotated[Path, typer.Argument(metavar="SCENARIO_OR_RUN_DIR", help="Scenario YAML file, or a run directory (replays its recorded episode with the run's tuned parameters).")],
    policy: Annotated[str, typer.Option(help="Policy name (as in the scenario).")],
    seed: Annotated[int, typer.Option(min=0, help="Test seed.")] = 0,
    episode: Annotated[int, typer.Option(min=0, help="Episode index within the seed.")] = 0,
    condition: Annotated[Optional[str], typer.Option(help="Condition name (default: the first).")] = None,
    train_seed: Annotated[Optional[int], typer.Option("--train-seed", min=0, help="A learned policy trained with several seeds: which one plays (default: its first).")] = None,
    params: Annotated[Optional[list[str]], typer.Option("--params", metavar="KEY=VALUE", help="A tunable policy's parameter, e.g. --params k=5 (repeatable; with a scenario file; default: the first candidate).")] = None,
    out: Annotated[Optional[Path], typer.Option(help="Write the event log (CSV) and a timeline PNG here.")] = None,
    set_: SetOpt = None,
    chrome_trace: Annotated[Optional[Path], typer.Option("--chrome-trace", help="Also write the episode as a Chrome / Perfetto trace (JSON): a track per robot and per endpoint slot.")] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace a trace folder (--out) or a Chrome trace (--chrome-trace) that this tool wrote.")] = False,
) -> None:
    """Replay one episode: its event log (every LLM call, failed and retried ones, the budget
    shock, why it ended) and, with --out, trace.csv and a timeline."""
    # imported when the command runs (see the module docstring)
    from ..experiment.replay import replay_episode
    from ..policies.factory import describe_params
    from ..report.chrome_trace import check_trace_path, write_chrome_trace
    from ..report.episode import trace_lines

    if out is not None:
        _check_out(out, overwrite)  # before anything runs or is printed
    if chrome_trace is not None:
        check_trace_path(chrome_trace, overwrite)
    scn, chosen, overrides, source, learned = _what_to_replay(target, policy, params, set_ or ())
    origin = f"{target / 'run.json'}: tuned" if target.is_dir() else "--params"
    tr, used = replay_episode(scn, policy, seed=seed, episode=episode, condition=condition,
                              params=chosen, eval_overrides=overrides, train_seed=train_seed,
                              learned=learned, origin=origin)
    echo(f"{policy}, condition {tr.condition}, seed {seed}, episode {episode}; parameters: "
         f"{describe_params(used) or 'none'} ({source})" + _outside_note(target, seed, episode))
    for line in trace_lines(tr.steps, tr.records, tr.deadline_s):
        out_console.print(line, markup=False, highlight=False, soft_wrap=True)
    if out is not None:
        _write_out(out, overwrite, policy, tr, f"{policy}, {tr.condition}, seed {seed}, episode {episode}")
    if chrome_trace is not None:
        echo(f"wrote {write_chrome_trace(chrome_trace, tr.steps, scn.llm.concurrency, overwrite)}")


def _check_out(out: Path, overwrite: bool) -> None:
    """``--out``: a new folder, or a trace folder this tool wrote with ``--overwrite``; never a
    run directory or a user's folder (issue 30 item 3)."""
    # imported when the command runs (see the module docstring)
    from .._io import check_replaceable, check_writable

    check_replaceable(out, overwrite, "trace folder", "trace")
    check_writable(out, "trace folder")


def _write_out(out: Path, overwrite: bool, policy: str, tr: Any, title: str) -> None:
    """``trace.csv`` and ``timeline.png`` into a staged folder, committed whole."""
    # imported when the command runs (see the module docstring)
    import shutil

    from .._io import commit_dir, stage_dir
    from ..report.episode import write_episode

    tmp = stage_dir(out, overwrite, "trace folder", "trace")
    try:
        shock = tr.records[0].shock_time_s
        write_episode(tmp, policy, tr.steps, bool(tr.records[0].success), title=title,
                      shock_s=None if shock != shock else shock, deadline_s=tr.deadline_s)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    commit_dir(tmp, out, "trace", overwrite)
    echo(f"wrote {out / 'trace.csv'} and {out / 'timeline.png'}")


def _what_to_replay(target: Path, policy: str, params: list[str] | None,
                    set_: tuple | list) -> tuple[Any, dict | None, list[str], str, list | None]:
    """``(scenario, parameters, --eval-set, where the parameters come from, the run's learned
    checkpoints)`` (a scenario file: no run, ``None``)."""
    # imported when the command runs (see the module docstring)
    from ..report.recompute import read_run_record
    from ..scenario import load_scenario, parse_override

    given = None
    if params:
        given = dict(parse_override(p) for p in params)
    if not target.is_dir():
        scn = load_scenario(target, set_)
        return scn, given, [], "given with --params" if given else "the first candidate", None
    resolved = target / "scenario.resolved.yaml"
    if not resolved.is_file():
        raise UserError(f"{target}: not a run directory (no scenario.resolved.yaml)")
    if set_ or given:
        raise UserError(f"{target}: --set and --params apply to a scenario file; a run directory "
                        "is replayed as it ran")
    record = read_run_record(target)
    if not record:
        raise UserError(f"{target}: no run.json (a run directory of an older version): replay "
                        "its scenario.resolved.yaml with --params instead")
    _check_record(target / "run.json", record)
    scn = load_scenario(resolved)
    tuned = (record.get("tuned") or {}).get(policy)
    return (scn, tuned, list(record.get("eval_overrides") or []),
            "tuned in the run" if tuned else "the run's only candidate",
            list(record.get("learned") or []))


def _check_record(path: Path, record: dict) -> None:
    """The fields of ``run.json`` that ``trace`` reads, of the types a run writes: a damaged
    one gave a traceback (issue 30 item 12)."""
    tuned, learned = record.get("tuned") or {}, record.get("learned") or []
    overrides = record.get("eval_overrides") or []
    if not isinstance(tuned, dict) or not all(isinstance(v, dict) for v in tuned.values()):
        raise UserError(f"{path}: tuned: expected a mapping of policy -> parameters; the run's "
                        "record is damaged")
    if not isinstance(learned, list) or not all(isinstance(v, dict) for v in learned):
        raise UserError(f"{path}: learned: expected a list of checkpoint records; the run's "
                        "record is damaged")
    if not isinstance(overrides, list) or not all(isinstance(v, str) for v in overrides):
        raise UserError(f"{path}: eval_overrides: expected a list of 'key=value' strings; the "
                        "run's record is damaged")


def _outside_note(target: Path, seed: int, episode: int) -> str:
    """`` (not an episode of the run: ...)`` for a run directory's episode it did not play."""
    # imported when the command runs (see the module docstring)
    from ..report.recompute import read_run_record

    if not target.is_dir():
        return ""
    seeds = read_run_record(target).get("seeds")
    try:
        base, n, per = int(seeds["base_seed"]), int(seeds["seeds"]), int(seeds["episodes"])
    except (TypeError, KeyError, ValueError):
        return ""
    if base <= seed < base + n and episode < per:
        return ""
    return (f"; not an episode of the run (it played test seeds {base}..{base + n - 1} x "
            f"{per} episodes): replayed as the run would have played it")
