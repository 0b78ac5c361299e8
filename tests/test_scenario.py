"""Scenario files: every mistake is one line naming the file and the field."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from conftest import SCENARIOS

from rarrl_des.errors import ScenarioError
from rarrl_des.scenario import condition_scenarios, load_scenario, nominal_scenario, world_config

SHIPPED = sorted(SCENARIOS.glob("*.yaml"))
BASE = {"task": {"kind": "delivery"}, "policies": [{"kind": "never"}]}


def write(tmp_path: Path, data, name: str = "s.yaml") -> Path:
    p = tmp_path / name
    p.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return p


def error_of(path: Path, overrides=()) -> str:
    with pytest.raises(ScenarioError) as e:
        sc = load_scenario(path, overrides)
        for _name, cs in condition_scenarios(sc):
            world_config(cs)
    msg = str(e.value)
    assert "\n" not in msg, msg
    assert msg.startswith(str(path.resolve())) or msg.startswith(str(path)), msg
    return msg


def merged(**sections):
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in BASE.items()}
    for k, v in sections.items():
        if isinstance(v, dict) and isinstance(d.get(k), dict):
            d[k] = {**d[k], **v}
        else:
            d[k] = v
    return d


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_every_shipped_scenario_validates_and_builds(path):
    scn = load_scenario(path)
    assert scn.policies and scn.source == path.resolve()
    for _name, cs in condition_scenarios(scn):
        for p in cs.policies:
            cfg = world_config(cs, variant=getattr(p, "variant", "full"))
            assert cfg.horizon >= 1 and cfg.task_kind == scn.task.kind


def test_shipped_scenarios_are_found():
    names = {p.stem for p in SHIPPED}
    assert {"runtime_delivery", "budget_shock", "latency_inflation"} <= names


@pytest.mark.parametrize("data,field,words", [
    (merged(task={"kind": "delivery", "p_naw": 0.1}), "task.p_naw", "did you mean 'p_nav'"),
    (merged(polices=[{"kind": "never"}]), "polices", "did you mean 'policies'"),
    (merged(llm={"latency": {"infaltion": 1.5}}), "llm.latency.infaltion", "did you mean 'inflation'"),
    (merged(task={"kind": "delivery", "horizon": "long"}), "task.horizon", "valid integer"),
    (merged(llm={"concurrency": "two"}), "llm.concurrency", "valid integer"),
    (merged(task={"kind": "delivery", "p_nav": 1.5}), "task.p_nav", "less than or equal to 1"),
    (merged(task={"kind": "delivery", "p_fp": -0.1}), "task.p_fp", "greater than or equal to 0"),
    (merged(reasoning={"eta_planner": 2}), "reasoning.eta_planner", "less than or equal to 1"),
    (merged(robot={"durations": {"navigate": {"mean_s": -1.0}}}), "robot.durations.navigate.mean_s",
     "greater than or equal to 0"),
    (merged(llm={"latency": {"mean_s": 1.0, "p95_s": 0.9}}), "llm.latency", "must be above mean_s"),
    (merged(llm={"concurrency": 0}), "llm.concurrency", "greater than or equal to 1"),
    (merged(budget={"tokens": 0}), "budget.tokens", "greater than 0"),
    (merged(budget={"tokens": -100}), "budget.tokens", "greater than 0"),
    (merged(budget={"shocks": [{"fraction": 1.5}]}), "budget.shocks[0].fraction", "less than or equal to 1"),
    (merged(budget={"shocks": [{"fraction": -0.5}]}), "budget.shocks[0].fraction", "greater than or equal to 0"),
    (merged(task={"kind": "delivery", "horizon": 0}), "task.horizon", "greater than or equal to 1"),
    (merged(policies=[]), "policies", "at least 1 item"),
    (merged(policies=[{"kind": "sometimes"}]), "policies[0]", "unknown kind 'sometimes'"),
    (merged(policies=[{"kind": "never"}, {"kind": "never"}]), "", "duplicate policy names ['never']"),
    (merged(task={"kind": "cooking"}), "task", "unknown kind 'cooking'"),
    (merged(task={"kind": "navigation", "legs": [9, 3]}), "task.legs", "low 9 is above high 3"),
])
def test_invalid_scenarios_name_the_file_and_the_field(tmp_path, data, field, words):
    p = write(tmp_path, data)
    msg = error_of(p)
    assert words in msg, msg
    if field:
        assert f": {field}: " in msg, msg


def test_pydantic_union_member_names_do_not_leak_into_the_field(tmp_path):
    # budget.tokens is a number or a [low, high] pair: the field must read as in the file.
    msg = error_of(write(tmp_path, merged(budget={"tokens": 0})))
    assert "constrained" not in msg and ": budget.tokens: " in msg


def test_not_yaml_and_not_a_mapping(tmp_path):
    msg = error_of(write(tmp_path, "task: [1, 2\n"))
    assert "not valid YAML at line 2" in msg
    msg = error_of(write(tmp_path, "- 1\n- 2\n"))
    assert "must be a YAML mapping, got list" in msg
    msg = error_of(write(tmp_path, ""))
    assert "must be a YAML mapping, got NoneType" in msg


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "nope.yaml")
    with pytest.raises(ScenarioError, match="is a directory"):
        load_scenario(tmp_path)


def test_model_level_errors_are_scenario_errors(tmp_path):
    """What only the latency or token model can check still names the file and the block."""
    p = write(tmp_path, merged(llm={"latency": {"mean_s": 0.82, "p95_s": 5.0}}))
    assert ": llm.latency: no lognormal has mean 0.82 and p95 5.0" in error_of(p)
    p = write(tmp_path, merged(llm={"latency": {"cv_scale": 0}}))
    assert ": llm.latency: cv_scale must be" in error_of(p)
    p = write(tmp_path, merged(llm={"tokens": {"mean_total_at_512": 100}}))
    assert ": llm.tokens: " in error_of(p)


# --- --set overrides --------------------------------------------------------------------


def test_set_overrides_apply_and_parse_yaml_values():
    path = SCENARIOS / "budget_shock.yaml"
    scn = load_scenario(path, ["llm.latency.inflation=1.5", "task.horizon=20",
                               "budget.tokens=[1000, 2000]", "robot.durations.navigate.mean_s=0.7",
                               "policies[0].name=no_reasoning"])
    assert scn.llm.latency.inflation == 1.5 and scn.task.horizon == 20
    assert scn.budget.token_range() == (1000.0, 2000.0)
    assert scn.robot.durations["navigate"].mean_s == 0.7
    assert scn.policies[0].label == "no_reasoning"
    assert scn.world_hash() != load_scenario(path).world_hash()


@pytest.mark.parametrize("override,words", [
    ("task.p_naw=0.1", "--set: task.p_naw: no key 'p_naw' at task.p_naw (did you mean 'p_nav'?)"),
    ("nokey.x=1", "--set: nokey.x: no key 'nokey'"),
    ("policies[9].k=3", "no item [9]"),
    ("task.horizon=abc", "after --set: task.horizon: Input should be a valid integer"),
    ("llm.latency.inflation=fast", "after --set: llm.latency.inflation: Input should be a valid number"),
    ("budget.tokens=-5", "after --set: budget.tokens: Input should be greater than 0"),
    ("task.horizon", "expected KEY=VALUE"),
])
def test_bad_set_overrides(override, words):
    msg = error_of(SCENARIOS / "budget_shock.yaml", [override])
    assert words in msg, msg


def test_bad_condition_override_names_the_file_and_condition(tmp_path):
    p = write(tmp_path, merged(conditions=[{"name": "slow", "set": {"llm.latency.inflaton": 2}}]))
    msg = error_of(p)
    assert "conditions[slow].set: llm.latency.inflaton" in msg and "did you mean 'inflation'" in msg


def test_conditions_override_the_base():
    scn = load_scenario(SCENARIOS / "budget_shock.yaml")
    conds = dict(condition_scenarios(scn))
    assert list(conds) == ["no_shock", "shock"]
    assert conds["no_shock"].budget.shocks == []
    assert [(s.fraction, s.window_s) for s in conds["shock"].budget.shocks] == [(0.5, (1.0, 3.0))]
    assert world_config(conds["shock"]).shocks[0].window_s == (1.0, 3.0)


# --- the package: one owner per concept -------------------------------------------------


def test_the_override_language_is_public_and_round_trips():
    from rarrl_des.scenario import get_path, set_path, split_path

    assert split_path("budget.shocks[1].window_s[0]") == ["budget", "shocks", 1, "window_s", 0]
    d = load_scenario(SCENARIOS / "budget_shock.yaml").model_dump(mode="json")
    set_path(d, "policies[0].name", "first")
    assert get_path(d, "policies[0].name") == "first"
    assert get_path(d, "policies[99].name") is None and get_path(d, "nokey.x") is None
    with pytest.raises(ScenarioError, match="bad override path"):
        split_path("task..x")


def test_is_learned_is_true_exactly_for_the_learned_kinds():
    from rarrl_des.scenario import LEARNED_KINDS, scenario_from_dict

    kinds = ["never", "always", "fixed", "heuristic", "ppo", "constrained_ppo"]
    scn = scenario_from_dict({"task": {"kind": "delivery"},
                              "policies": [{"kind": k} for k in kinds]})
    assert [p.kind for p in scn.policies if p.is_learned] == list(LEARNED_KINDS)
    assert LEARNED_KINDS == ("ppo", "constrained_ppo")


def test_defaults_the_simulation_defines_are_taken_from_it():
    """A default is written once: the schema's defaults equal the sim's."""
    from rarrl_des.scenario import schema as S
    from rarrl_des.sim.config import ObservationSpec, RewardParams, ShockSpec
    from rarrl_des.sim.faults import EndpointFaults
    from rarrl_des.sim.latency import PAPER_MEAN_S

    assert S.RewardCfg().params() == RewardParams()
    obs = S.ObservationCfg()
    assert ObservationSpec(**obs.model_dump()) == ObservationSpec()
    assert ShockSpec(S.ShockCfg().fraction, S.ShockCfg().window_s) == ShockSpec()
    f, ef = S.FaultsCfg(), EndpointFaults()
    assert (f.max_retries, f.backoff_base_s, f.backoff_factor, f.max_backoff_s, f.jitter) == (
        ef.max_retries, ef.base_s, ef.factor, ef.max_backoff_s, ef.jitter)
    # Without mean_s, the p95 check compares with the latency models' own default mean.
    with pytest.raises(ValueError, match=f"must be above mean_s \\({PAPER_MEAN_S}\\)"):
        S.LatencyCfg(p95_s=PAPER_MEAN_S)


def test_task_sections_are_the_task_classes_keyword_parameters(monkeypatch):
    """The keys of a task section are its sim class's keyword parameters, in order, with their
    defaults; a parameter that is not a probability (p_*, u_*) must be given its type."""
    import inspect

    from rarrl_des.scenario import task_schema as T
    from rarrl_des.sim.tasks import TASKS, Task

    for model in T.TASK_MODELS:
        kind = model.model_fields["kind"].annotation.__args__[0]
        sig = inspect.signature(TASKS[kind].__init__).parameters.values()
        params = [(p.name, p.default) for p in sig if p.kind is p.KEYWORD_ONLY]
        own = [(n, f.default) for n, f in model.model_fields.items()
               if n not in T.TaskBase.model_fields and n != "kind"]
        assert own == params, kind

    class Odd(Task):
        kind = "odd"

        def __init__(self, layout, difficulty, *, p_x: float = 0.1, speed: float = 2.0):
            super().__init__()

    monkeypatch.setitem(TASKS, "odd", Odd)
    with pytest.raises(TypeError, match=r"Odd\(speed=\.\.\.\): give the schema its type"):
        T._task_model("odd")
    with pytest.raises(TypeError, match="Odd has no parameter legs"):
        T._task_model("odd", speed=T.Pos, legs=T.IntRange)
    cfg = T._task_model("odd", speed=T.Pos)(kind="odd")
    assert cfg.task_params() == {"p_x": 0.1, "speed": 2.0}
    with pytest.raises(ValueError, match="less than or equal to 1"):
        T._task_model("odd", speed=T.Pos)(kind="odd", p_x=1.5)


def test_the_scenario_package_imports_only_downward():
    """Inside ``rarrl_des.scenario`` each module imports only the ones listed before it, and
    the package imports nothing above ``sim``, ``errors`` and ``traces``."""
    import ast

    import rarrl_des.scenario as pkg

    order = ["strict_yaml", "fields", "task_schema", "policy_schema", "llm_schema", "schema", "overrides", "messages", "load", "build"]
    allowed_outside = {"sim", "errors", "traces"}
    folder = Path(pkg.__file__).parent
    assert sorted(p.stem for p in folder.glob("*.py")) == sorted(order + ["__init__"])
    for i, name in enumerate(order):
        tree = ast.parse((folder / f"{name}.py").read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level:
                target = (node.module or "").split(".")[0]
                if node.level == 1:
                    assert target in order[:i], f"scenario/{name}.py imports .{target}"
                else:
                    assert target in allowed_outside, f"scenario/{name}.py imports ..{target}"
            elif isinstance(node, (ast.Import, ast.ImportFrom)) and not getattr(node, "level", 0):
                mods = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module]
                assert not any(m.startswith("rarrl_des") for m in mods), (name, mods)


def test_prompt_tokens_keep_the_default_of_a_role_left_out_and_refuse_unknown_roles():
    """Found by the fuzzer: deleting one role's prompt crashed the first episode."""
    from rarrl_des.sim.tokens import TokenModel

    s = load_scenario(SCENARIOS / "latency_inflation.yaml", ["llm.tokens.prompt_tokens={verifier: 7}"])
    assert s.llm.tokens.prompt_tokens == {**TokenModel().prompt_tokens, "verifier": 7}
    with pytest.raises(ScenarioError, match=r"llm.tokens.prompt_tokens: unknown role\(s\) \['critic'\]"):
        load_scenario(SCENARIOS / "latency_inflation.yaml", ["llm.tokens.prompt_tokens={critic: 7}"])


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.yaml")), ids=lambda p: p.stem)
def test_the_nominal_scenario_is_the_first_condition_built_alone(path):
    scn = load_scenario(path)
    first = condition_scenarios(scn)[0][1]
    nominal = nominal_scenario(scn)
    assert nominal.model_dump(mode="json") == first.model_dump(mode="json")
    assert nominal.world_hash() == first.world_hash() and nominal.source == scn.source
