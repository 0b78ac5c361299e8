"""Issue 30, the third reliability pass: runaways and silent wrong work in the newer commands
and keys (the write rule of items 1-4 is ``test_write_rule.py``)."""

from __future__ import annotations

import json
import resource
import subprocess
import sys

import numpy as np
import pytest
import simpy
import yaml
from conftest import SCENARIOS
from test_reliability import BASE, SMALL, main_cli

from rarrl_des.scenario import load_scenario
from rarrl_des.scenario.build import world_config
from rarrl_des.sim.background import MAX_WAITING, BackgroundLoad
from rarrl_des.sim.rng import EpisodeStreams


def refused(monkeypatch, capsys, *args) -> str:
    code, out, err = main_cli(monkeypatch, capsys, *args)
    assert code == 2, (code, out, err)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def scenario(tmp_path, **sections) -> str:
    d = {**BASE, "evaluation": SMALL, **sections}
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    return str(p)


# --- item 5: background load cannot run away ---------------------------------------------


class CountingLatency:
    """The endpoint's latency model, counting the service times drawn (one per request that
    got its slot)."""

    def __init__(self, inner) -> None:
        self.inner, self.n = inner, 0
        self.mean_s, self.std_s = inner.mean_s, inner.std_s

    def sample(self, stream, completion_tokens: int = 0) -> float:
        self.n += 1
        return self.inner.sample(stream, completion_tokens)


def endpoint(concurrency: int = 1):
    scn = load_scenario(SCENARIOS / "fleet_contention.yaml", [f"llm.concurrency={concurrency}"])
    env = simpy.Environment()
    ep = world_config(scn).make_endpoint(env, EpisodeStreams.from_seed(0))
    ep.latency = CountingLatency(ep.latency)
    return env, ep


def test_gamma_arrivals_beyond_the_queue_bound_wait_and_are_not_simulated():
    """Item 5: every queued arrival was a live process; 10,000/s grew to 3.5 GB."""
    env, ep = endpoint()
    load = BackgroundLoad(rate_per_s=1000.0, log=True, max_waiting=50)
    load.start(env, ep, EpisodeStreams.from_seed(1).background)
    most = 0
    for t in range(1, 201):
        env.run(until=float(t))
        most = max(most, len(load.arrivals) - ep.latency.n)  # waiting for a slot now
    assert most == 50 and load.turned_away == 0
    # unbounded, 200 s at 1,000/s would have been ~200,000 arrivals
    assert len(load.arrivals) == ep.latency.n + 50 < 1_000
    assert MAX_WAITING == 10_000


def test_replayed_arrivals_beyond_the_queue_bound_are_turned_away():
    env, ep = endpoint()
    load = BackgroundLoad([0.0] * 200, [10] * 200, max_waiting=50)
    load.start(env, ep, EpisodeStreams.from_seed(1).background)
    env.run(until=1e-9)
    assert load.turned_away == 150  # all 200 at t = 0: 50 wait, the rest are turned away
    env.run(until=1e4)
    assert ep.latency.n == 50


def test_an_endpoint_the_background_overloads_without_a_deadline_is_refused(tmp_path,
                                                                            monkeypatch, capsys):
    """Item 5: ``rate_per_s: 10`` without a deadline never finished."""
    p = scenario(tmp_path, llm={"background": {"rate_per_s": 10}})
    for command in (["validate", p], ["run", p, "--out", tmp_path / "r"]):
        line = refused(monkeypatch, capsys, *command)
        assert line == (f"error: {p}: llm.background.rate_per_s: 10 requests/s need 8.2x what "
                        "the endpoint serves (concurrency 1, mean latency 0.82 s) and "
                        "task.deadline_s is not set: the queue grows without end and no episode "
                        "finishes; lower the rate or set a deadline")
    assert not (tmp_path / "r").exists()
    # below the endpoint's capacity, or with a deadline, it runs (and the plan says so)
    p = scenario(tmp_path, llm={"background": {"rate_per_s": 1}})
    code, _o, err = main_cli(monkeypatch, capsys, "validate", p)
    assert code == 0, err
    assert ("plan: background load: 1 requests/s from other tenants are simulated too (at most "
            "10,000 waiting at a time); the estimate below leaves them out") in err


def _limit_memory() -> None:
    limit = 3 * 1024**3  # the run reached 3.5 GB
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))


@pytest.mark.slow  # two episodes behind a full queue
def test_a_heavily_overloaded_endpoint_with_a_deadline_runs_in_bounded_memory(tmp_path):
    """Item 5: ``rate_per_s: 10000`` with a 12 s deadline ended in MemoryError and hung."""
    p = scenario(tmp_path, task={"kind": "delivery", "deadline_s": 12},
                 policies=[{"kind": "always"}], llm={"background": {"rate_per_s": 10000}})
    r = subprocess.run([sys.executable, "-m", "rarrl_des.cli", "run", p, "--out",
                        str(tmp_path / "r")], capture_output=True, text=True, timeout=300,
                       preexec_fn=_limit_memory)
    assert r.returncode == 0, r.stderr
    assert "MemoryError" not in r.stderr and (tmp_path / "r" / "summary.csv").is_file()


# --- item 7: --train-seeds is sized before it is planned -----------------------------------


def test_a_million_training_seeds_are_refused_at_once(tmp_path, monkeypatch, capsys):
    """Item 7: ``run --train-seeds 1000000``: 90 s and 633 MB of silence, no plan."""
    p = scenario(tmp_path, policies=[{"kind": "ppo", "train_steps": 2048}])
    line = refused(monkeypatch, capsys, "run", p, "--train-seeds", "1000000", "--out",
                   tmp_path / "r")
    assert line == ("error: --train-seeds 1,000,000: 1,000,000 trainings of 2,048 steps (~17 "
                    "days of CPU); at most 1,000 training seeds per learned policy")
    line = refused(monkeypatch, capsys, "train", p, "--train-seeds", "5000", "--steps", "10")
    assert line.startswith("error: --train-seeds 5,000: 5,000 trainings of 2,048 steps")
    bad = scenario(tmp_path, policies=[{"kind": "ppo", "train_seeds": 1_000_000}])
    line = refused(monkeypatch, capsys, "validate", bad)
    assert line == f"error: {bad}: policies[0].train_seeds: Input should be less than or equal to 1000"
    assert not (tmp_path / "r").exists()
    np.testing.assert_equal(load_scenario(scenario(tmp_path, policies=[
        {"kind": "ppo", "train_seeds": 1000}])).policies[0].train_seeds, 1000)


# --- item 6: a randomize grid is built when drawn ------------------------------------------

EIGHT = {"llm.latency.inflation": [1.0, 3.0], "llm.latency.cv_scale": [1.0, 3.0],
         "robot.inflation": [1.0, 2.0], "robot.cv_scale": [1.0, 2.0],
         "llm.tokens.prompt_tokens.planner": [100, 300],
         "llm.tokens.prompt_tokens.verifier": [100, 300],
         "llm.tokens.completion_cv": [0.3, 0.9], "reward.lam": [0.5, 1.5]}


def _randomized(randomize):
    from rarrl_des.scenario import scenario_from_dict

    d = load_scenario(SCENARIOS / "runtime_delivery.yaml").model_dump(mode="json")
    d["policies"] = [{"kind": "ppo", "train_steps": 2048}]
    d["evaluation"]["reference"] = None
    d["conditions"] = []
    d["training"] = {"randomize": randomize}
    return scenario_from_dict(d, source=SCENARIOS / "runtime_delivery.yaml")


@pytest.mark.slow  # builds a few worlds of the grid
def test_eight_ranges_are_390625_worlds_none_built_before_it_is_drawn():
    """Item 6: 5^8 worlds were all built up front until MemoryError at 3.2 GB."""
    import itertools
    import tracemalloc

    from rarrl_des.rl.env import make_env
    from rarrl_des.rl.spec import spec_for
    from rarrl_des.rl.train import training_worlds
    from rarrl_des.rl.worlds import WorldGrid

    scn = _randomized(EIGHT)
    tracemalloc.start()
    grid = training_worlds(scn, spec_for(scn.policies[0], scn))
    worlds = WorldGrid(grid)
    env = make_env(scn, seed=3, worlds=worlds)
    for _ in range(3):
        env.reset()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert len(grid) == len(worlds) == 5 ** 8 == 390_625
    assert peak < 50e6  # a few worlds, not 390,625
    # item i is the i-th combination in itertools.product order, as the list was
    axes = [np.linspace(lo, hi, 5) for lo, hi in (EIGHT[k] for k in sorted(EIGHT))]
    for i in (0, 1, 4, 5, 12_345, 390_624):
        combo = next(itertools.islice(itertools.product(*axes), i, None))
        assert grid.values(i) == tuple(float(v) for v in combo)
    w = grid[12_345]  # the ranges in sorted order: reward.lam is the sixth
    assert w.reward.lam == grid.values(12_345)[5] == axes[5][(12_345 // 25) % 5]
    with pytest.raises(IndexError):
        grid[390_625]


@pytest.mark.slow  # 60 episodes
def test_a_lazy_grid_plays_the_episodes_of_the_grid_built_up_front():
    from rarrl_des.rl.env import make_env
    from rarrl_des.rl.spec import spec_for
    from rarrl_des.rl.train import training_worlds
    from rarrl_des.rl.worlds import WorldGrid

    scn = _randomized({"llm.latency.inflation": [1.0, 3.0], "llm.latency.cv_scale": [1.0, 3.0]})
    grid = training_worlds(scn, spec_for(scn.policies[0], scn))
    eager = [world_config(w) for w in grid]

    def play(env, episodes=30):
        out = []
        for _ in range(episodes):
            env.reset()
            done, t = False, 0.0
            while not done:
                _, r, term, trunc, info = env.step(1)
                t += info["llm_time_s"] + r
                done = term or trunc
            out.append(t)
        return out

    assert play(make_env(scn, seed=5, worlds=WorldGrid(grid))) == play(
        make_env(scn, seed=5, worlds=eager))


# --- item 8: train and validate read training.randomize as run does ------------------------


def test_validate_and_train_refuse_a_randomize_that_run_refuses(tmp_path, monkeypatch, capsys):
    """Item 8: ``validate`` accepted randomize typos and out-of-range ends; ``train`` trained
    a nominal policy with no message."""
    monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path / "cache"))
    ppo = [{"kind": "ppo", "train_steps": 2048}]
    typo = scenario(tmp_path, policies=ppo,
                    training={"randomize": {"llm.latency.inflaton": [1, 3]}})
    want = (f"error: {typo}: training.randomize: llm.latency.inflaton: no key 'inflaton' at "
            "llm.latency.inflaton (did you mean 'inflation'?)")
    for command in (["validate", typo], ["train", typo, "--steps", "2048"],
                    ["run", typo, "--out", tmp_path / "r"]):
        assert refused(monkeypatch, capsys, *command) == want
    ends = scenario(tmp_path, policies=ppo,
                    training={"randomize": {"llm.latency.inflation": [-1, 3]}})
    for command in (["validate", ends], ["train", ends, "--steps", "2048"]):
        assert "training.randomize" in refused(monkeypatch, capsys, *command)
    assert not (tmp_path / "cache").exists() and not (tmp_path / "r").exists()


@pytest.mark.slow  # one training
def test_train_trains_the_randomized_policy_that_run_uses(tmp_path, monkeypatch, capsys):
    """Item 8: ``train`` ignored ``training.randomize``, and ``run`` then trained again."""
    from rarrl_des.rl.spec import cached_checkpoint, spec_for

    monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path / "cache"))
    p = scenario(tmp_path, policies=[{"kind": "ppo", "train_steps": 2048}],
                 training={"randomize": {"llm.latency.inflation": [1, 3]}})
    code, _o, err = main_cli(monkeypatch, capsys, "train", p, "--steps", "2048")
    assert code == 0, err
    scn = load_scenario(p)
    path = cached_checkpoint(scn, spec_for(scn.policies[0], scn))
    assert path.is_file() and str(path.parent) in err
    spec = json.loads((path.parent / "train_spec.json").read_text())
    assert spec["randomize"] == [["llm.latency.inflation", 1.0, 3.0]]
    code, _o, err = main_cli(monkeypatch, capsys, "validate", p)
    assert code == 0 and f"plan: learned policy ppo: cached ({path.parent.name})" in err


# --- item 9: --eval-set changes the worlds, or is refused ----------------------------------


@pytest.mark.parametrize("item, top", [("policies[0].k=9", "policies"),
                                       ("evaluation.seeds=2", "evaluation"),
                                       ("training.randomize={}", "training")])
def test_eval_set_of_a_key_outside_the_worlds_is_refused(tmp_path, monkeypatch, capsys, item,
                                                         top):
    """Item 9: echoed in the plan and ignored."""
    p = scenario(tmp_path, policies=[{"kind": "fixed", "k": [3, 5]}])
    for command in (["validate", p], ["run", p, "--out", tmp_path / "r"]):
        line = refused(monkeypatch, capsys, *command, "--eval-set", item)
        assert line == (f"error: {p}: --eval-set {item}: changes only the evaluation worlds "
                        f"(task, robot, llm, ...); '{top}' is set with --set")
    assert not (tmp_path / "r").exists()
    code, _o, err = main_cli(monkeypatch, capsys, "validate", p, "--eval-set",
                             "llm.latency.inflation=2")
    assert code == 0 and "plan: evaluated with --eval-set llm.latency.inflation=2" in err


# --- item 10, 14: the Python API names what is wrong ---------------------------------------


def test_make_env_refuses_what_it_would_have_built_or_truncated_silently():
    from rarrl_des.api import make_env

    shock = SCENARIOS / "budget_shock.yaml"
    with pytest.raises(ValueError, match="variant 'no_budjet': expected one of full, no_budget"):
        make_env(shock, variant="no_budjet")
    with pytest.raises(TypeError, match="include_latency must be True, False or None, got 'yes'"):
        make_env(shock, include_latency="yes")
    with pytest.raises(TypeError, match="scenario must be a Scenario, a WorldConfig or the path"):
        make_env(None)
    env = make_env(shock)
    env.reset()
    for bad in (1.5, True, "1", [1, 2], np.float64(1.0)):
        with pytest.raises(ValueError, match=r"action must be an integer in \[0, 7\)"):
            env.step(bad)
    for good in (1, np.int64(0), np.array([0]), np.array(1)):  # as gymnasium and SB3 pass them
        env.step(good)


def test_the_api_refuses_arguments_of_the_wrong_type_in_one_message(tmp_path):
    from rarrl_des.api import load_scenario as api_load
    from rarrl_des.api import run_scenario

    shock = SCENARIOS / "budget_shock.yaml"
    with pytest.raises(TypeError, match="path must be the path of a scenario file .*NoneType"):
        api_load(None)
    with pytest.raises(TypeError, match=r"got one string 'a=b' \(write \['a=b'\]\)"):
        api_load(shock, overrides="a=b")
    with pytest.raises(TypeError, match=r"got 1 \(int\)"):
        api_load(shock, overrides=[1])
    with pytest.raises(TypeError, match="run_scenario: scenario must be a Scenario or the path"):
        run_scenario(3)
    res = run_scenario(scenario(tmp_path), seeds=1, episodes=1, on_plan=lambda pv: None,
                       progress=lambda *a: lambda *b: None)  # a path is loaded
    assert list(res.summary["policy"]) == ["never"]


# --- items 11, 12: trace replays only parameters the policy takes --------------------------


@pytest.fixture(scope="module")
def fixed_run(tmp_path_factory):
    """A run directory with a tuned fixed-k policy."""
    d = tmp_path_factory.mktemp("fixed")
    p = d / "s.yaml"
    p.write_text(yaml.safe_dump({**BASE, "evaluation": SMALL,
                                 "policies": [{"kind": "fixed", "k": [3, 5]}]}, sort_keys=False))
    mp = pytest.MonkeyPatch()
    mp.setattr(sys, "argv", ["rarrl-des", "run", str(p), "--out", str(d / "run")])
    from rarrl_des import cli
    try:  # (main_cli needs capsys, which a module-scoped fixture cannot take)
        cli.main()
    except SystemExit as e:
        assert not e.code, e.code
    finally:
        mp.undo()
    return p, d / "run"


@pytest.mark.parametrize("k, why", [("0", "Input should be greater than or equal to 1"),
                                    ("abc", "Input should be a valid integer"),
                                    ("-3", "Input should be greater than or equal to 1"),
                                    ("2.5", "Input should be a valid integer, got a number with a "
                                            "fractional part")])
def test_trace_params_the_policy_does_not_take_are_refused(fixed_run, monkeypatch, capsys, k,
                                                           why):
    """Item 11: ``k=0`` was an internal error (ZeroDivisionError), ``k=-3`` replayed."""
    p, _run = fixed_run
    line = refused(monkeypatch, capsys, "trace", p, "--policy", "fixed", "--params", f"k={k}")
    assert line.startswith(f"error: --params k={k}: fixed: k: {why}")


def _damaged(run, tmp_path, **fields):
    import shutil

    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    rec = json.loads((copy / "run.json").read_text())
    rec.update(fields)
    (copy / "run.json").write_text(json.dumps(rec))
    return copy


@pytest.mark.parametrize("fields, why", [
    ({"learned": {"a": 1}}, "learned: expected a list of checkpoint records"),
    ({"eval_overrides": [5]}, "eval_overrides: expected a list of 'key=value' strings"),
    ({"tuned": ["k"]}, "tuned: expected a mapping of policy -> parameters"),
    ({"tuned": {"fixed": {"k": -7}}}, "tuned k=-7: fixed: k: Input should be greater than or "
                                      "equal to 1"),
])
def test_trace_of_a_damaged_run_record_is_one_line(fixed_run, tmp_path, monkeypatch, capsys,
                                                   fields, why):
    """Item 12: tracebacks (replay.py, overrides.py); a tuned ``k: -7`` was replayed as
    "tuned in the run"."""
    copy = _damaged(fixed_run[1], tmp_path, **fields)
    line = refused(monkeypatch, capsys, "trace", copy, "--policy", "fixed")
    assert line.startswith(f"error: {copy / 'run.json'}: {why}"), line


def test_trace_says_when_an_episode_was_not_played_in_the_run(fixed_run, monkeypatch, capsys):
    _p, run = fixed_run
    code, _o, err = main_cli(monkeypatch, capsys, "trace", run, "--policy", "fixed")
    assert code == 0 and "(tuned in the run)\n" in err
    code, _o, err = main_cli(monkeypatch, capsys, "trace", run, "--policy", "fixed", "--seed",
                             "4", "--episode", "9")
    assert code == 0, err
    assert ("(tuned in the run); not an episode of the run (it played test seeds 0..0 x 2 "
            "episodes): replayed as the run would have played it") in err
