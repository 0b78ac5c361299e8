"""Fuzzing the scenario loader and the runner with random mutations of the shipped scenarios.

Each mutated scenario (keys deleted, set to random types and values or out-of-range numbers,
unknown keys added, keys misspelt) is either rejected with a one-line ``UserError``, or it is
accepted and runs to completion (1 seed, 2 episodes) with the invariants of DESIGN.md: the
budget never negative, tokens within the budget, steps within the horizon, rates in [0, 1];
a few cases also write their run directory (summary, episodes, figures, report), since a
value can run every episode and still break a figure or the episode table.
Never another exception, never a hang (a per-case alarm). Learned policies are replaced by
the baselines (no training here).

``RARRL_FUZZ_EXAMPLES`` raises the number of cases (default 60; deterministic), and
``RARRL_FUZZ_DIR_EXAMPLES`` those that also write their run directory (default 10);
``RARRL_FUZZ_VERBOSE=1`` (with ``pytest -s``) prints each case's mutations and outcome.
"""

from __future__ import annotations

import copy
import math
import os
import signal
import tempfile
from pathlib import Path
from typing import Any

import pytest
import yaml
from conftest import BASELINES, SCENARIOS
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rarrl_des.api import run_scenario
from rarrl_des.errors import UserError
from rarrl_des.scenario import LEARNED_KINDS, condition_scenarios, load_scenario, world_config

VERBOSE = os.environ.get("RARRL_FUZZ_VERBOSE") == "1"
CASE_SECONDS = 30  # one case may take this long, no more (a hang fails the test)
BASELINE_POLICIES = yaml.safe_load(BASELINES.split("=", 1)[1])
LEARNED = LEARNED_KINDS


def _with_baselines(d: dict) -> dict:
    d = copy.deepcopy(d)
    kept = [p for p in d.get("policies", []) if p.get("kind") not in LEARNED]
    d["policies"] = kept or copy.deepcopy(BASELINE_POLICIES)
    labels = [p.get("name") or p["kind"] for p in d["policies"]]
    ev = d.get("evaluation") or {}
    if ev.get("reference") not in (None, *labels):
        ev.pop("reference")
    return d


def _bases() -> list[dict]:
    out = [_with_baselines(yaml.safe_load(p.read_text())) for p in sorted(SCENARIOS.glob("*.yaml"))]
    # One with an empirical latency trace too (the path is absolute: the mutant lives elsewhere).
    trace = copy.deepcopy(out[0])
    trace.setdefault("llm", {})["latency"] = {
        "dist": "empirical", "path": str(SCENARIOS / "data" / "gpt4o_mini_latencies.csv")}
    return out + [trace]


BASES = _bases()

# Values that break things: wrong types, edges, out of range, non-finite, huge.
ODD_NUMBERS = [-1, 0, 0.5, 1, 1.5, 2, -0.001, 1e-9, 1e6, -1e6, 10**9, 2**63, 1e300,
               math.nan, math.inf, -math.inf]
VALUES = st.one_of(
    st.none(), st.booleans(), st.sampled_from(ODD_NUMBERS),
    st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8), st.sampled_from(["fifo", "lognormal", "delivery", "never", "[1, 2]", ""]),
    st.lists(st.sampled_from(ODD_NUMBERS), max_size=3),
    st.dictionaries(st.sampled_from(["kind", "name", "x", "mean_s"]), st.sampled_from(ODD_NUMBERS),
                    max_size=2),
)


def _paths(x: Any, prefix: tuple = ()) -> list[tuple]:
    """Every key path (mapping keys and list indices) of a nested value."""
    out = []
    if isinstance(x, dict):
        for k, v in x.items():
            out.append(prefix + (k,))
            out += _paths(v, prefix + (k,))
    elif isinstance(x, list):
        for i, v in enumerate(x):
            out.append(prefix + (i,))
            out += _paths(v, prefix + (i,))
    return out


def _parent(d: Any, path: tuple) -> Any:
    for p in path[:-1]:
        d = d[p]
    return d


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


@st.composite
def mutants(draw) -> tuple[dict, list[str]]:
    """A shipped scenario with 1-3 mutations; returns it and what was done (for the report)."""
    d = copy.deepcopy(draw(st.sampled_from(BASES)))
    done = []
    for _ in range(draw(st.sampled_from([1, 1, 2, 3]))):
        paths = _paths(d)
        # "nudge" keeps a number plausible (most such mutants run), "number" pushes it out of
        # range or to NaN/inf (most are rejected).
        op = draw(st.sampled_from(["nudge"] * 4 + ["number"] * 3 + ["delete"] * 2 + ["value"] * 2
                                  + ["unknown", "typo"]))
        if op in ("number", "nudge"):
            paths = [q for q in paths if _is_number(_parent(d, q)[q[-1]])]
        elif op == "typo":
            paths = [q for q in paths if isinstance(q[-1], str) and len(q[-1]) > 1]
        elif op == "unknown":
            paths = [()] + [q for q in paths if isinstance(_parent(d, q)[q[-1]], dict)]
        if not paths:
            continue
        path = draw(st.sampled_from(paths))
        if op == "unknown":
            target = d
            for q in path:
                target = target[q]
            key = draw(st.sampled_from(["colour", "p_navv", "horizont", "extra", "kind2"]))
            target[key] = draw(VALUES)
            done.append(f"unknown {'.'.join(map(str, path + (key,)))}")
            continue
        parent, key = _parent(d, path), path[-1]
        cur = parent[key]
        if op == "delete":
            del parent[key]
        elif op == "nudge":
            new = cur * draw(st.sampled_from([0.5, 0.9, 1.1, 2.0]))
            parent[key] = (max(1, round(new)) if isinstance(cur, int) else new)
        elif op == "number":
            parent[key] = draw(st.sampled_from([-cur, 0, cur * 10, cur * 1e6, cur + 1, cur - 1,
                                                cur * 0.5, cur * 2, -1, 1.5, math.nan, math.inf]))
        elif op == "typo":
            i = draw(st.integers(0, len(key) - 1))
            parent[key[:i] + key[i + 1:]] = parent.pop(key)
        else:
            parent[key] = draw(VALUES)
        done.append(f"{op} {'.'.join(map(str, path))}"
                    + (f" = {parent[key]!r}" if op in ("number", "nudge", "value") else ""))
    return d, done


class _CaseTimeout(Exception):
    pass


def _alarm(signum, frame):
    raise _CaseTimeout(f"a case ran over {CASE_SECONDS} s")


# Whatever a mutant sets, the run itself stays small: 1 seed, 2 episodes, short tuning, a
# bounded fleet and horizon (large values are still loaded and validated as written).
RUN_LIMITS = ["evaluation.seeds=1", "evaluation.episodes=2", "evaluation.validation_seeds=1",
              "evaluation.validation_episodes=2", "evaluation.workers=1"]


def check_invariants(scn, res) -> None:
    e = res.episodes
    conds = dict(condition_scenarios(scn))
    assert len(e) == 2 * len(scn.policies) * len(conds) * scn.fleet.robots
    for cond, g in e.groupby("condition"):
        assert (g["steps"] <= conds[cond].task.horizon).all()
        assert (g["steps"] >= 1).all()
    assert (e["budget_left"] >= -1e-6).all(), e["budget_left"].min()
    assert (e["tokens"] <= e["budget_total"] + 1e-6).all()
    assert (e["tokens"] >= 0).all() and (e["ri"] <= e["steps"]).all()
    assert e["time_s"].map(math.isfinite).all() and (e["time_s"] >= 0).all()
    s = res.summary
    for col in ("tsr", "rf", "re"):
        vals = s[col].dropna()
        assert ((vals >= 0) & (vals <= 1)).all(), (col, list(vals))


def _check_case(case, write_run_dir: bool) -> None:
    """Load a mutant and run it if accepted (into a run directory if ``write_run_dir``)."""
    data, mutations = case
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(CASE_SECONDS)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "mutant.yaml"
            path.write_text(yaml.safe_dump(data, sort_keys=False))
            out = Path(tmp) / "run" if write_run_dir else None
            try:
                scn = load_scenario(path)
                for _name, cs in condition_scenarios(scn):
                    for p in cs.policies:
                        world_config(cs, variant=getattr(p, "variant", "full"))
                limits = list(RUN_LIMITS)
                if scn.task.horizon > 300:
                    limits.append("task.horizon=300")
                if scn.fleet.robots > 3:
                    limits.append("fleet.robots=3")
                scn = load_scenario(path, limits)
                res = run_scenario(scn, out)
            except UserError as e:
                msg = str(e)
                if VERBOSE:
                    print(f"REJECTED {mutations}: {msg.replace(tmp, '')}")
                assert msg and "\n" not in msg, (mutations, msg)
                assert str(path) in msg or "mutant" in msg or "gpt4o" in msg or "--set" in msg, \
                    (mutations, msg)
                return
            check_invariants(scn, res)
            if out is not None:
                assert {"summary.csv", "report.md"} <= {q.name for q in out.iterdir()}, mutations
            if VERBOSE:
                print(f"ACCEPTED {mutations}: {scn.name}, {len(res.episodes)} episode rows")
    except _CaseTimeout:
        pytest.fail(f"hang: {mutations}")
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


_SETTINGS = dict(deadline=None, derandomize=os.environ.get("RARRL_FUZZ_RANDOM") != "1",
                 database=None, print_blob=True,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@pytest.mark.slow  # 60 mutated scenarios, each validated or run
@settings(max_examples=int(os.environ.get("RARRL_FUZZ_EXAMPLES", "60")), **_SETTINGS)
@given(mutants())
def test_mutated_scenarios_are_rejected_cleanly_or_run(case):
    _check_case(case, write_run_dir=False)


# Writing the run directory (figures, report) costs some 6 s a case: fewer cases, but an
# accepted value must not break a figure or the episode table after every episode has run.
@pytest.mark.slow
@settings(max_examples=int(os.environ.get("RARRL_FUZZ_DIR_EXAMPLES", "10")), **_SETTINGS)
@given(mutants())
def test_accepted_mutants_write_their_run_directory(case):
    _check_case(case, write_run_dir=True)
