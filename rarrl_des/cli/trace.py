"""``rarrl-des trace``: replay one episode and print (and with ``--out`` write) its event log.

The simulation and the figures are imported inside the command, when it runs: ``rarrl-des
--help`` does not load them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from .common import SetOpt, console, out_console


def trace(
    scenario: Annotated[Path, typer.Argument(help="Scenario YAML file.")],
    policy: Annotated[str, typer.Option(help="Policy name (as in the scenario).")],
    seed: Annotated[int, typer.Option(help="Test seed.")] = 0,
    episode: Annotated[int, typer.Option(help="Episode index within the seed.")] = 0,
    condition: Annotated[Optional[str], typer.Option(help="Condition name (default: the first).")] = None,
    out: Annotated[Optional[Path], typer.Option(help="Write the event log (CSV) and a timeline PNG here.")] = None,
    set_: SetOpt = None,
    chrome_trace: Annotated[Optional[Path], typer.Option("--chrome-trace", help="Also write the episode as a Chrome / Perfetto trace (JSON): a track per robot and per endpoint slot.")] = None,
) -> None:
    """Draw one episode and dump its event log (and a timeline with --out)."""
    # imported when the command runs (see the module docstring)
    from ..experiment import trace_episode
    from ..report.chrome_trace import write_chrome_trace
    from ..report.episode import write_episode
    from ..scenario import load_scenario

    scn = load_scenario(scenario, set_ or ())
    recs, steps = trace_episode(scn, policy, seed=seed, episode=episode, condition=condition)
    for s in steps:
        out_console.print(_step_line(s))
    for r in recs:
        out_console.print(f"robot {r.robot}: {'success' if r.success else 'failure'} after "
                          f"{r.steps} steps, {r.time_s:.1f} s, {r.tokens} tokens, return {r.return_:+.3f}")
    if out is not None:
        csv, png = write_episode(out, policy, steps, bool(recs[0].success),
                                 title=f"{policy}, seed {seed}, episode {episode}")
        console.print(f"wrote {csv} and {png}")
    if chrome_trace is not None:
        console.print(f"wrote {write_chrome_trace(chrome_trace, steps, scn.llm.concurrency)}")


def _step_line(s: Any) -> str:
    calls = "; ".join(f"{r} wait {w:.2f}s total {lat:.2f}s{'' if ok else ' FAILED'}"
                      for r, _t, w, lat, ok in s.calls)
    return (f"t={s.t_start:7.2f}-{s.t_end:7.2f}s  step {s.step:2d}  robot {s.robot}  "
            f"{s.stage:>16}  u={s.u:.2f}  {s.action:<22} {s.executed:<14} "
            f"{'FAIL' if s.failed else 'ok  '}  tok {s.tokens:4d}  r {s.reward:+.3f}"
            + (f"  [{calls}]" if calls else ""))
