"""The independent reference learner: sb3-contrib MaskablePPO, trained and played by rarrl-des.

    python benchmarks/reference_sb3.py SCENARIO [SCENARIO ...] [--settings sb3_defaults ours]
        [--steps 60000] [--seeds 0 1] [--eval-every STEPS] [--episodes 32] [--keep never ...]
        [--ours LABEL=train_log.csv ...] [--with-ours] [--no-run] [--out runs/reference_sb3]

SCENARIO is a scenario file or a Gymnasium id (``rarrl-des/Inspection-v0``; ``rarrl_des.envs``).
For each scenario, settings (``rl.sb3_reference``: ``sb3_defaults``, SB3's own, or ``ours``,
this project's PPO settings) and training seed it trains ``MaskablePPO`` on the scenario's train
split (``OUT/<scenario>/<settings>/seed<k>/model.zip`` and ``curve.csv``: the validation return
every ``--eval-every`` steps, greedy, on the validation episodes our ``train_log.csv`` uses; a
seed whose ``model.zip`` and ``curve.csv`` are there is not trained again). Then it writes
``OUT/<scenario>/reference.yaml`` (the scenario with the ``--keep`` baselines and one ``kind:
sb3`` entry per settings, its training seeds a checkpoint list) and evaluates it with
``rarrl-des run`` on the scenario's test episodes (``OUT/<scenario>/run``). Writes
``curves.csv`` (every seed's curve) and ``curves.png`` (validation return against environment
steps, each seed thin, the mean thick; beside it ours, from each ``--ours`` train_log.csv and,
with ``--with-ours``, from our PPO entry the run adds at the same steps and training seeds),
and prints each entry's TSR, mean return and THINKs per episode per condition.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
#: How each settings is named in the run's tables and the figure.
NAMES = {"sb3_defaults": "MaskablePPO, SB3 defaults", "ours": "MaskablePPO, our settings"}
#: The name of our PPO's entry (``--with-ours``).
OURS = "RARRL (our PPO)"


def _need_extra() -> None:
    try:
        import sb3_contrib  # noqa: F401
    except ImportError:
        print("error: the reference learner needs the sb3 extra (sb3-contrib is not installed): "
              "pip install 'rarrl-des[sb3]'", file=sys.stderr)
        raise SystemExit(2) from None


def scenario_path(arg: str) -> Path:
    from rarrl_des.envs import ENV_IDS, SCENARIOS

    if arg in ENV_IDS:
        return SCENARIOS / ENV_IDS[arg]
    path = Path(arg)
    if not path.is_file():
        print(f"error: {arg}: neither a scenario file nor one of {sorted(ENV_IDS)}", file=sys.stderr)
        raise SystemExit(2)
    return path


def train_all(scn, out: Path, args) -> pd.DataFrame:
    from rarrl_des.rl.sb3_reference import train_reference

    curves = []
    for settings in args.settings:
        for seed in args.seeds:
            folder = out / settings / f"seed{seed}"
            if (folder / "model.zip").is_file() and (folder / "curve.csv").is_file():
                print(f"{scn.name} {settings} seed {seed}: trained already ({folder})")
                curves.append(pd.read_csv(folder / "curve.csv"))
                continue

            def say(row, settings=settings, seed=seed):
                print(f"{scn.name} {settings} seed {seed}: step {row['global_step']:,.0f} "
                      f"val_return {row['val_return']:+.3f} TSR {row['val_tsr']:.1%} "
                      f"THINKs {row['val_thinks']:.2f} ({row['cpu_s']:.0f} CPU s)", flush=True)

            curves.append(train_reference(scn, settings, args.steps, seed, folder,
                                          eval_every=args.eval_every, episodes=args.episodes,
                                          on_row=say))
    df = pd.concat(curves, ignore_index=True)
    df.to_csv(out / "curves.csv", index=False)
    return df


def reference_scenario(scn, out: Path, args) -> Path:
    """The scenario with the kept baselines and one ``kind: sb3`` entry per settings."""
    from rarrl_des.scenario import scenario_from_dict

    d = scn.model_dump(mode="json")
    kept = [p for p in d["policies"] if p["kind"] in args.keep]
    entries = [{"kind": "sb3", "name": NAMES[s], "train_seed": min(args.seeds),
                "checkpoint": [str((out / s / f"seed{k}" / "model.zip").resolve())
                               for k in sorted(args.seeds)]} for s in args.settings]
    if args.with_ours:  # our PPO at the same steps and training seeds, trained (cached) by the run
        entries.append({"kind": "ppo", "name": OURS, "train_steps": args.steps,
                        "train_seed": min(args.seeds), "train_seeds": len(args.seeds)})
    d["policies"] = kept + entries
    d["evaluation"]["reference"] = (kept[0].get("name") or kept[0]["kind"]) if kept else entries[0]["name"]
    if sorted(args.seeds) != list(range(min(args.seeds), max(args.seeds) + 1)):
        print("note: the seeds are not consecutive; the run labels them "
              f"{min(args.seeds)}.. in order", file=sys.stderr)
    path = out / "reference.yaml"
    path.write_text(scenario_from_dict(d, source=scn.source).to_yaml())
    return path


def evaluate(path: Path, out: Path) -> pd.DataFrame:
    cmd = [sys.executable, "-m", "rarrl_des.cli", "run", str(path), "--out", str(out / "run"),
           "--overwrite"]
    print("$ rarrl-des " + " ".join(cmd[3:]), flush=True)
    subprocess.run(cmd, check=True)
    return pd.read_csv(out / "run" / "summary.csv")


def our_logs(args, run: Path | None) -> list[tuple[str, Path]]:
    """``(label, train_log.csv)`` of our learner: each ``--ours`` file, and with ``--with-ours``
    each training seed of the run's RARRL entry (its checkpoint's folder, from run.json)."""
    out = []
    for item in args.ours:
        label, _, file = item.rpartition("=")
        out.append((label or f"our PPO ({Path(file).parent.name})", Path(file).expanduser()))
    if run is not None and (run / "run.json").is_file():
        for rec in json.loads((run / "run.json").read_text()).get("learned", []):
            if rec.get("policy") == OURS:
                out.append((OURS, Path(rec["checkpoint"]).parent / "train_log.csv"))
    return out


def figure(curves: pd.DataFrame, ours: list[tuple[str, Path]], out: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    groups = [(NAMES[k], "-", g[["seed", "global_step", "val_return"]])
              for k, g in curves.groupby("settings", sort=False)]
    logs: dict[str, list[pd.DataFrame]] = {}
    for i, (label, file) in enumerate(ours):
        log = pd.read_csv(file).dropna(subset=["val_return"])
        logs.setdefault(label, []).append(log.assign(seed=i)[["seed", "global_step", "val_return"]])
    groups += [(label, "--", pd.concat(dfs)) for label, dfs in logs.items()]
    for i, (label, ls, g) in enumerate(groups):
        for _, one in g.groupby("seed"):
            ax.plot(one["global_step"], one["val_return"], color=f"C{i}", ls=ls, lw=0.7, alpha=0.5)
        mean = g.groupby("global_step")["val_return"].mean()
        ax.plot(mean.index, mean.values, color=f"C{i}", ls=ls, lw=2, marker="o", ms=3,
                label=label)
    ax.set(xlabel="environment steps", ylabel="validation return (greedy, 32 episodes)",
           title=title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="+")
    ap.add_argument("--settings", nargs="+", default=["sb3_defaults", "ours"],
                    choices=["sb3_defaults", "ours"])
    ap.add_argument("--steps", type=int, default=60_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--eval-every", type=int, default=None,
                    help="environment steps between validation plays (default: every 5 rollouts)")
    ap.add_argument("--episodes", type=int, default=32, help="validation episodes per play")
    ap.add_argument("--keep", nargs="*", default=["never"],
                    help="kinds of the scenario's own policies to evaluate beside (default never)")
    ap.add_argument("--ours", nargs="*", default=[],
                    help="[LABEL=]train_log.csv of our learner, drawn beside (one scenario)")
    ap.add_argument("--with-ours", action="store_true",
                    help="add our PPO (kind: ppo) at the same steps and seeds to the run, "
                         "and its train_log.csv curves to the figure")
    ap.add_argument("--no-run", action="store_true", help="train only, no rarrl-des run")
    ap.add_argument("--out", type=Path, default=Path("runs/reference_sb3"))
    args = ap.parse_args()
    _need_extra()
    from rarrl_des.scenario import load_scenario

    for arg in args.scenarios:
        scn = load_scenario(scenario_path(arg))
        out = args.out / Path(scn.source or scn.name).stem
        out.mkdir(parents=True, exist_ok=True)
        curves = train_all(scn, out, args)
        title = f"{scn.name}: {args.steps:,} steps"
        if args.no_run:
            figure(curves, our_logs(args, None), out, title)
            continue
        summary = evaluate(reference_scenario(scn, out, args), out)
        figure(curves, our_logs(args, out / "run"), out, title)
        cols = ["policy", "condition", "n_episodes", "n_train_seeds", "tsr", "tsr_train_std",
                "return", "ri"]
        print(summary[[c for c in cols if c in summary]].to_string(index=False))


if __name__ == "__main__":
    main()
