"""Checks that keep the docs true to the code.

- every field of every scenario model (walked from ``Scenario``, every task and policy kind
  included) is documented in docs/scenarios.md, in a table marked ``<!-- defaults:Model -->``
  whose keys and defaults match the schema;
- every defaults table of docs/model.md (``<!-- defaults:name -->``) prints the code's values;
- every column of ``summary.csv`` and ``episodes.parquet`` is defined in docs/metrics.md;
- the annotated example scenario validates, and every cross-document link resolves.
"""

from __future__ import annotations

import inspect
import math
import re
import typing
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
import yaml
from pydantic import BaseModel

from rarrl_des.metrics import summarize
from rarrl_des.scenario import condition_scenarios, scenario_from_dict, world_config
from rarrl_des.scenario import schema as S

DOCS = Path(__file__).resolve().parents[1] / "docs"

_MARKER = re.compile(r"<!--\s*(defaults|columns|example)(?::([\w.]+))?\s*-->")
_CODE = re.compile(r"`([^`]*)`")
_CELL_SPLIT = re.compile(r"(?<!\\)\|")
_NUMBER = re.compile(r"^-?\d+(\.(\d+))?$")
_REQUIRED = object()


def _read(name: str) -> str:
    return (DOCS / name).read_text()


# --- parsing our own markdown -------------------------------------------------------------


def _table_after(lines: list[str], start: int) -> list[dict[str, str]]:
    """The markdown table that follows line ``start``: one dict per row, keyed by header."""
    i = start
    while i < len(lines) and not lines[i].strip():
        i += 1
    rows: list[list[str]] = []
    while i < len(lines) and lines[i].lstrip().startswith("|"):
        cells = _CELL_SPLIT.split(lines[i].strip())[1:-1]
        rows.append([c.strip() for c in cells])
        i += 1
    assert len(rows) >= 2, f"line {start + 1}: a marker must be followed by a table"
    header = [h.strip("`").strip() for h in rows[0]]
    return [dict(zip(header, r, strict=True)) for r in rows[2:]]


def _marked_tables(text: str, kind: str) -> dict[str, list[dict[str, str]]]:
    lines = text.splitlines()
    out: dict[str, list[dict[str, str]]] = {}
    for i, line in enumerate(lines):
        m = _MARKER.search(line)
        if m and m.group(1) == kind:
            name = m.group(2)
            assert name not in out, f"two tables marked {kind}:{name}"
            out[name] = _table_after(lines, i + 1)
    return out


def _row_key(row: dict[str, str]) -> str:
    first = next(iter(row.values()))
    m = _CODE.search(first)
    return m.group(1) if m else first


def _keyed(rows: list[dict[str, str]]) -> dict[str, dict[str, str]]:
    out: dict[str, dict[str, str]] = {}
    for row in rows:
        key = _row_key(row)
        assert key not in out, f"row {key!r} appears twice"
        out[key] = row
    return out


# --- comparing a printed default with the code's ------------------------------------------


def _norm(v: Any) -> Any:
    if isinstance(v, BaseModel):
        return _norm(v.model_dump())
    if isinstance(v, (list, tuple)):
        return [_norm(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _norm(x) for k, x in v.items()}
    return v


def _has_model(v: Any) -> bool:
    if isinstance(v, BaseModel):
        return True
    if isinstance(v, dict):
        return any(_has_model(x) for x in v.values())
    if isinstance(v, (list, tuple)):
        return any(_has_model(x) for x in v)
    return False


def _deep_equal(a: Any, b: Any) -> bool:
    if isinstance(a, bool) or isinstance(b, bool) or a is None or b is None:
        return a is b or a == b and type(a) is type(b)
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_deep_equal(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_deep_equal(a[k], b[k]) for k in a)
    return a == b


def _same(literal: str, expected: Any) -> bool:
    """Whether a printed literal shows ``expected`` (numbers: to the printed precision)."""
    m = _NUMBER.match(literal)
    if m and isinstance(expected, (int, float)) and not isinstance(expected, bool):
        decimals = len(m.group(2) or "")
        tol = 0.5 * 10.0**-decimals if decimals else 0.0
        return abs(float(literal) - expected) <= tol + 1e-12
    try:
        parsed = yaml.safe_load(literal)
    except yaml.YAMLError:
        parsed = literal
    return _deep_equal(_norm(parsed), _norm(expected))


def _check_cell(cell: str, expected: Any, where: str) -> list[str]:
    if expected is _REQUIRED:
        return [] if "required" in cell else [f"{where}: should say 'required', says {cell!r}"]
    spans = _CODE.findall(cell)
    if not spans:
        if _has_model(expected):
            return []  # a nested section, documented in its own table
        return [f"{where}: no default printed (expected {_norm(expected)!r})"]
    if not _same(spans[0], expected):
        return [f"{where}: printed {spans[0]!r}, code has {_norm(expected)!r}"]
    return []


def _check_table(name: str, rows: list[dict[str, str]], expected: dict[str, Any]) -> list[str]:
    """Rows must be exactly ``expected``'s keys, each printing the expected default(s)."""
    keyed = _keyed(rows)
    errors = []
    missing = sorted(set(expected) - set(keyed))
    extra = sorted(set(keyed) - set(expected))
    if missing:
        errors.append(f"defaults:{name}: missing rows {missing}")
    if extra:
        errors.append(f"defaults:{name}: rows not in the code {extra}")
    for key in sorted(set(expected) & set(keyed)):
        row, exp = keyed[key], expected[key]
        if isinstance(exp, dict) and not _has_model(exp) and set(exp) <= set(row):
            for col, value in exp.items():  # one column per field (e.g. mean_s, cv)
                errors += _check_cell(row[col], value, f"defaults:{name}: {key}.{col}")
        else:
            col = next((h for h in row if h.lower() == "default"), None)
            if col is None:
                errors.append(f"defaults:{name}: the table has no 'default' column")
                break
            errors += _check_cell(row[col], exp, f"defaults:{name}: {key}")
    return errors


# --- the schema -------------------------------------------------------------------------


def _schema_models() -> list[type[BaseModel]]:
    """Every pydantic model reachable from ``Scenario`` (task and policy kinds included)."""
    seen: list[type[BaseModel]] = []

    def visit_annotation(ann: Any) -> None:
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            visit(ann)
        else:
            for arg in typing.get_args(ann):
                visit_annotation(arg)

    def visit(model: type[BaseModel]) -> None:
        if model not in seen:
            seen.append(model)
            for f in model.model_fields.values():
                visit_annotation(f.annotation)

    visit(S.Scenario)
    return seen


def _field_default(model: type[BaseModel], name: str) -> Any:
    f = model.model_fields[name]
    return _REQUIRED if f.is_required() else f.get_default(call_default_factory=True)


def _own_fields(model: type[BaseModel], documented: set[str]) -> list[str]:
    """Fields of ``model`` not inherited from a base model that has a table of its own."""
    inherited: set[str] = set()
    for base in model.__mro__[1:]:
        if isinstance(base, type) and issubclass(base, BaseModel) and base.__name__ in documented:
            inherited |= set(base.model_fields)
    return [n for n in model.model_fields if n not in inherited]


def test_every_schema_field_is_mentioned_in_scenarios_md() -> None:
    text = _read("scenarios.md")
    mentioned = set(_CODE.findall(text))
    missing = [f"{m.__name__}.{n}" for m in _schema_models() for n in m.model_fields
               if n not in mentioned]
    assert not missing, f"docs/scenarios.md does not mention: {missing}"


def test_scenarios_md_tables_match_the_schema() -> None:
    tables = _marked_tables(_read("scenarios.md"), "defaults")
    models = _schema_models()
    undocumented = [m.__name__ for m in models if m.__name__ not in tables]
    assert not undocumented, f"no <!-- defaults:Model --> table in docs/scenarios.md for {undocumented}"
    errors = []
    for name, rows in tables.items():
        model = getattr(S, name, None)
        assert isinstance(model, type) and issubclass(model, BaseModel), \
            f"defaults:{name} in docs/scenarios.md is not a model of rarrl_des.scenario.schema"
        expected = {n: _field_default(model, n) for n in _own_fields(model, set(tables))}
        errors += _check_table(name, rows, expected)
    assert not errors, "docs/scenarios.md is out of date:\n" + "\n".join(errors)


# --- docs/model.md defaults -------------------------------------------------------------


def _model_md_sources() -> dict[str, dict[str, Any]]:
    """The code's values for each defaults table of docs/model.md."""
    from rarrl_des.sim.latency_build import make_latency_model
    from rarrl_des.sim.robot import DEFAULT_DURATIONS
    from rarrl_des.sim.tasks import TASKS
    from rarrl_des.sim.tokens import DEFAULT_UNIT_RANGES, TokenModel

    def fields(model: type[BaseModel]) -> dict[str, Any]:
        return {n: _field_default(model, n) for n in model.model_fields}

    src: dict[str, dict[str, Any]] = {}
    for kind, cls in TASKS.items():
        params = inspect.signature(cls.__init__).parameters.values()
        src[kind] = {p.name: p.default for p in params if p.default is not inspect.Parameter.empty}
    src["episode"] = {
        "horizon": _field_default(S.TaskBase, "horizon"),
        "deadline_s": _field_default(S.TaskBase, "deadline_s"),
        "difficulty.low": _field_default(S.DifficultyCfg, "low"),
        "difficulty.high": _field_default(S.DifficultyCfg, "high"),
    }
    src["durations"] = {k: {"mean_s": m, "cv": c} for k, (m, c) in DEFAULT_DURATIONS.items()}
    lat = make_latency_model(_field_default(S.LatencyCfg, "dist"))  # the scenario default
    src["latency"] = {"mean_s": lat.mean_s, "p95_s": lat.p95_s, "mu": lat.mu,
                      "sigma": lat.sigma, "std_s": lat.std_s}
    tok = S.TokensCfg()
    tm = TokenModel(tok.prompt_tokens, tok.mean_total_at_512, tok.completion_cv)
    src["tokens"] = {
        **{f"prompt_tokens.{r}": n for r, n in tok.prompt_tokens.items()},
        "mean_total_at_512": tok.mean_total_at_512,
        "completion_cv": tok.completion_cv,
        "mean_total_at_256": tm.mean_total("planner", 256),
    }
    src["unit_ranges"] = {
        role: {str(mt): list(DEFAULT_UNIT_RANGES[mt][role]) for mt in DEFAULT_UNIT_RANGES}
        for role in DEFAULT_UNIT_RANGES[512]
    }
    src["units"] = {"tokens_per_unit": tok.tokens_per_unit}
    src["endpoint"] = {n: _field_default(S.LLMCfg, n) for n in ("concurrency", "discipline")}
    src["faults"] = fields(S.FaultsCfg)
    src["reasoning"] = fields(S.ReasoningCfg)
    src["budget"] = {
        "tokens": _field_default(S.BudgetCfg, "tokens"),
        "shock.fraction": _field_default(S.ShockCfg, "fraction"),
        "shock.window_s": _field_default(S.ShockCfg, "window_s"),
    }
    src["reward"] = fields(S.RewardCfg)
    src["observation"] = fields(S.ObservationCfg)
    return src


def test_model_md_defaults_tables_match_the_code() -> None:
    tables = _marked_tables(_read("model.md"), "defaults")
    sources = _model_md_sources()
    assert set(tables) == set(sources), (
        f"docs/model.md defaults tables {sorted(tables)} != sources {sorted(sources)}")
    errors = []
    for name, rows in tables.items():
        errors += _check_table(name, rows, sources[name])
    assert not errors, "docs/model.md is out of date:\n" + "\n".join(errors)


# --- docs/metrics.md columns ------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_run():
    """A few episodes of every kind of group: tuned, untuned, with and without a shock, a fleet."""
    from rarrl_des.experiment import run_scenario

    scn = scenario_from_dict({
        "name": "docs_check",
        "task": {"kind": "delivery", "horizon": 10},
        "budget": {"tokens": 3000},
        "policies": [{"kind": "never"}, {"kind": "fixed", "k": [2, 3]}],
        "conditions": [
            {"name": "nominal"},
            {"name": "shock",
             "set": {"budget.shocks": [{"fraction": 0.5, "window_s": [0.5, 1.0]}]}},
            {"name": "fleet", "set": {"fleet.robots": 2}},
        ],
        "evaluation": {"seeds": 2, "episodes": 3, "validation_seeds": 1,
                       "validation_episodes": 2, "reference": "fixed"},
    })
    return run_scenario(scn)


def _documented_columns(kind: str) -> set[str]:
    tables = _marked_tables(_read("metrics.md"), "columns")
    assert kind in tables, f"docs/metrics.md has no <!-- columns:{kind} --> table"
    return set(_keyed(tables[kind]))


def _with_learned_rows(episodes: pd.DataFrame) -> pd.DataFrame:
    """The tiny run's episodes plus a policy played by two training seeds (the columns a
    learned policy's row adds)."""
    first = episodes[episodes["policy"] == episodes["policy"].iloc[0]]
    learned = pd.concat([first.assign(policy="two_seeds", train_seed=t) for t in (0, 1)])
    base = episodes.assign(train_seed=-1) if "train_seed" not in episodes else episodes
    return pd.concat([base, learned], ignore_index=True)


def test_every_summary_column_is_defined_in_metrics_md(tiny_run) -> None:
    produced = set(tiny_run.summary.columns)
    ep = _with_learned_rows(tiny_run.episodes)
    produced |= set(summarize(ep, ep["policy"].iloc[0]).columns)
    assert "shocked_episodes" in produced, "the shock condition should add the shock columns"
    documented = _documented_columns("summary")
    assert produced - documented == set(), f"undocumented summary.csv columns: {sorted(produced - documented)}"
    assert documented - produced == set(), f"documented but never produced: {sorted(documented - produced)}"


def test_every_episode_column_is_defined_in_metrics_md(tiny_run) -> None:
    produced = set(tiny_run.episodes.columns)
    documented = _documented_columns("episodes")
    assert produced - documented == set(), f"undocumented episodes columns: {sorted(produced - documented)}"
    assert documented - produced == set(), f"documented but never produced: {sorted(documented - produced)}"


# --- the example and the links ----------------------------------------------------------


def test_annotated_example_is_a_valid_scenario() -> None:
    text = _read("scenarios.md")
    m = re.search(r"<!--\s*example\s*-->\s*```yaml\n(.*?)```", text, re.S)
    assert m, "docs/scenarios.md has no <!-- example --> yaml block"
    scn = scenario_from_dict(yaml.safe_load(m.group(1)))
    for _name, cond in condition_scenarios(scn):
        world_config(cond)


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading."""
    s = heading.strip().lower().replace("`", "")
    s = re.sub(r"[^\w\- ]", "", s)
    return s.replace(" ", "-")


def _anchors(text: str) -> set[str]:
    heads = {_slug(h) for h in re.findall(r"^#{1,6}\s+(.*)$", text, re.M)}
    return heads | set(re.findall(r'<a id="([^"]+)"></a>', text))


def test_links_between_docs_resolve() -> None:
    docs = {p.name: p.read_text() for p in DOCS.glob("*.md")}
    anchors = {name: _anchors(text) for name, text in docs.items()}
    mine = ("model.md", "scenarios.md", "metrics.md", "decisions.md")
    broken = []
    for name in mine:
        for target, anchor in re.findall(r"\]\(([\w.]*\.md)?(?:#([^)]+))?\)", docs[name]):
            file = target or name
            if file not in docs:
                broken.append(f"{name}: link to missing {file}")
            elif anchor and anchor not in anchors[file]:
                broken.append(f"{name}: no anchor #{anchor} in {file}")
    assert not broken, "\n".join(broken)
