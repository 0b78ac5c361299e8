"""The studies (``rarrl_des.studies``), their command lines (``analysis/*.py``) and
``reproduce``.

Fast unit tests of the statistics and formatting the studies use (``metrics``, ``report``), of
the shared module (``studies.study``) and of each study's scenario construction, the scripts'
command lines, and one slow smoke test that runs ``reproduce(quick=True)`` end to end and
checks that every table and figure exists and is not empty.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import SCENARIOS

from rarrl_des.errors import UserError
from rarrl_des.metrics import paired_diff, per_seed, summarize
from rarrl_des.report import format_num, format_pm, write_table
from rarrl_des.report.labels import paper_key, paper_name
from rarrl_des.report.markdown import study_markdown
from rarrl_des.report.tables import format_change, pipe_table
from rarrl_des.scenario import condition_scenarios, load_scenario, scenario_from_dict, world_config
from rarrl_des.studies import ablation, budget_shock, ceiling, main_results, runtime_table
from rarrl_des.studies import calibration_transfer as T
from rarrl_des.studies import latency_robustness as L
from rarrl_des.studies import study as S
from rarrl_des.studies.reproduce import STUDIES, reproduce

REPO = Path(__file__).resolve().parents[1]
SCN = REPO / "scenarios"


def _episodes() -> pd.DataFrame:
    rows = []
    for pol in ("a", "b"):
        for seed in (0, 1):
            for e in range(4):
                success = (e % 2 == 0) if pol == "a" else True
                rows.append(dict(policy=pol, condition="default", seed=seed, episode=e, robot=0,
                                 success=success, steps=2 + seed, ri=1 if pol == "b" else 0,
                                 tokens=100.0 * (pol == "b"), budget_total=100.0,
                                 time_s=1.0 + seed, llm_time_s=0.5 * (pol == "b")))
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------------------------
# statistics, formatting and the shared module


def test_per_seed_means_and_std():
    st = per_seed(_episodes()).set_index("policy")
    assert st.loc["a", "tsr"] == pytest.approx(0.5)
    assert st.loc["a", "tsr_std"] == pytest.approx(0.0)
    assert st.loc["b", "re"] == pytest.approx(0.5)  # success / (1 + tokens / budget)
    assert st.loc["a", "el"] == pytest.approx(2.5)
    assert st.loc["a", "el_std"] == pytest.approx(np.std([2, 3], ddof=1))
    assert st.loc["b", "rf"] == pytest.approx(np.mean([1 / 2, 1 / 3]))
    assert st.loc["b", "n_seeds"] == 2


def test_per_seed_re_is_the_summary_re():
    """One RE definition: per_seed's (one seed) equals summarize's."""
    ep = _episodes().assign(return_=0.0, llm_wait_s=0.0, shock_time_s=np.nan)
    one = ep[ep["seed"] == 0]
    summ = summarize(one, reference="a").set_index("policy")
    st = per_seed(one).set_index("policy")
    assert st.loc["b", "re"] == summ.loc["b", "re"] and st.loc["a", "re"] == summ.loc["a", "re"]


def test_paired_diff_on_common_episodes():
    ep = _episodes()
    d = paired_diff(ep, "success", {"policy": "a"}, {"policy": "b"})
    assert d["n"] == 8
    assert d["diff"] == pytest.approx(0.5)
    assert d["diff_se"] == pytest.approx(np.std([0, 1] * 4, ddof=1) / math.sqrt(8))
    assert 0 < d["p"] < 0.05
    same = paired_diff(ep, "success", {"policy": "b"}, {"policy": "b"})
    assert same["diff"] == 0 and math.isnan(same["p"])


def test_paired_diff_of_a_policy_with_several_training_seeds_pairs_their_mean():
    """Policy b trained with 2 seeds plays every episode twice: each episode's value is the
    mean over them (the full reproduction's ceiling study crashed on the 2x longer side)."""
    ep = _episodes().assign(train_seed=-1)
    b = ep[ep["policy"] == "b"]
    twice = pd.concat([b.assign(train_seed=0),
                       b.assign(train_seed=1, success=b["episode"] < 2)])  # 2 of 4 succeed
    ep = pd.concat([ep[ep["policy"] == "a"], twice], ignore_index=True)
    d = paired_diff(ep, "success", {"policy": "a"}, {"policy": "b"})
    assert d["n"] == 8
    # per episode e of either seed: b = (1 + [e < 2]) / 2, a = [e even]
    expect = [(1 + (e < 2)) / 2 - (e % 2 == 0) for e in range(4)] * 2
    assert d["diff"] == pytest.approx(np.mean(expect))
    assert d["diff_se"] == pytest.approx(np.std(expect, ddof=1) / math.sqrt(8))


def test_formatting():
    assert format_pm(0.825, 0.0123, scale=100) == "82.5 ± 1.2"
    assert format_pm(float("nan")) == "—"
    assert format_pm(1234.4, None, decimals=0, mark="**") == "1,234**"
    assert format_pm(1.0, float("nan")) == "1.0"
    assert format_num(-0.0251, scale=100, signed=True) == "-2.5"
    assert paper_name("ppo") == "RARRL" and paper_name("custom") == "custom"


def test_sizing_overrides_quick_and_explicit(tmp_path):
    scn = load_scenario(SCN / "runtime_delivery.yaml")
    quick = S.sizing_overrides(scn, S.StudyOpts(out=tmp_path, quick=True))
    assert f"evaluation.seeds={S.QUICK['seeds']}" in quick
    assert f"evaluation.episodes={S.QUICK['episodes']}" in quick
    learned = [i for i, p in enumerate(scn.policies) if p.is_learned]
    assert learned and all(f"policies[{i}].train_steps={S.QUICK['train_steps']}" in quick for i in learned)
    assert S.sizing_overrides(scn, S.StudyOpts(out=tmp_path)) == []
    opts = S.StudyOpts(out=tmp_path, seeds=3, train_steps=4096, train_seed=2, overrides=["task.p_nav=0.2"])
    s = S.prepare(scn, opts)
    assert s.evaluation.seeds == 3 and s.task.p_nav == 0.2
    assert all(s.policies[i].train_steps == 4096 and s.policies[i].train_seed == 2 for i in learned)


def test_ensure_and_set_policies_keep_the_source():
    scn = load_scenario(SCN / "abstract_decomposition.yaml")
    with_ppo = S.ensure_policies(scn, [{"kind": "ppo"}])
    assert [p.label for p in with_ppo.policies][-1] == "ppo"
    assert S.ensure_policies(with_ppo, [{"kind": "ppo"}]).policies == with_ppo.policies
    assert with_ppo.source == scn.source
    only = S.set_policies(scn, [{"kind": "never"}, {"kind": "heuristic", "threshold": 0.4}], "never")
    assert [p.label for p in only.policies] == ["never", "heuristic"]
    assert only.reference_policy == "never"


def test_with_sampled_adds_one_sampled_copy_per_learned_policy():
    scn = S.with_sampled(load_scenario(SCN / "runtime_delivery.yaml"))
    labels = [p.label for p in scn.policies]
    assert labels[-4:] == ["constrained_ppo", "constrained_ppo_sampled", "ppo", "ppo_sampled"]
    sampled = {p.label: p for p in scn.policies}["ppo_sampled"]
    assert sampled.kind == "ppo" and not sampled.deterministic
    assert S.with_sampled(scn).policies == scn.policies
    assert paper_name("ppo_sampled") == "RARRL (sampled)" and paper_key("ppo_sampled") == "RARRL"
    assert len(S.training_groups([scn])) == 1  # no extra training


def test_training_groups_pair_constrained_with_rarrl_and_deduplicate():
    scn = load_scenario(SCN / "runtime_delivery.yaml")  # constrained_ppo and ppo
    groups = S.training_groups([scn, scn])
    assert len(groups) == 1
    assert [s.policies[0].kind for s in groups[0]] == ["ppo", "constrained_ppo"]
    other = load_scenario(SCN / "runtime_navigation.yaml")
    assert len(S.training_groups([scn, other])) == 2
    ckpt = S.set_policies(scn, [{"kind": "ppo", "checkpoint": "/nonexistent/policy.pt"}])
    assert S.training_groups([ckpt]) == []



def test_train_seeds_reach_every_learned_entry_and_train_once_per_seed(tmp_path):
    """--train-seeds N: each learned entry without a checkpoint trains N seeds (one training
    group per seed, the constrained PPO with the RARRL of its seed); a given checkpoint keeps one."""
    scn = load_scenario(SCN / "runtime_delivery.yaml")  # constrained_ppo and ppo
    opts = S.StudyOpts(out=tmp_path, train_seeds=3, train_seed=4)
    s = S.prepare(scn, opts)
    learned = [p for p in s.policies if p.is_learned]
    assert learned and all(p.train_seeds == 3 and p.train_seed == 4 for p in learned)
    groups = S.training_groups([s])
    assert len(groups) == 3
    assert [[(g.policies[0].kind, g.policies[0].train_seed, g.policies[0].train_seeds) for g in grp]
            for grp in groups] == [[("ppo", k, 1), ("constrained_ppo", k, 1)] for k in (4, 5, 6)]
    assert "--train-seed 4 --train-seeds 3" in S.command_line("x.py", opts)
    ckpt = S.set_policies(scn, [{"kind": "ppo", "checkpoint": "/nonexistent/policy.pt"}])
    assert "train_seeds" not in " ".join(S.sizing_overrides(ckpt, opts))

def test_write_table_and_report(tmp_path):
    df = pd.DataFrame({"policy": ["a"], "tsr": [0.5]})
    block = write_table(df, tmp_path, "t", shown=pd.DataFrame({"Policy": ["a"], "TSR (%)": ["50.0"]}),
                          title="Title", legend="Legend.")
    assert (tmp_path / "t.csv").read_text().startswith("policy,tsr")
    md = (tmp_path / "t.md").read_text()
    assert "**Title**" in md and "| Policy" in md and "Legend." in md and block in md
    scn = load_scenario(SCN / "budget_shock.yaml")
    S.write_study_report(tmp_path, "T", "Q?", "python x", [block], [("f.png", "cap")], [scn], t0=0.0)
    rep = (tmp_path / "report.md").read_text()
    assert "test seeds 0..4 x 200 episodes" in rep and "![cap](f.png)" in rep
    assert f"[`runs/{scn.name}`](runs/{scn.name}/report.md)" in rep and "Wall-clock time" in rep
    assert f"runs/{scn.name}" in (tmp_path / "seeds.json").read_text()


def test_plain_tables_and_the_study_page():
    assert pipe_table(["a", "b"], [[0.123456, 12345.6], ["x", 3]]) == (
        "| a | b |\n|---|---|\n| 0.1235 | 12,346 |\n| x | 3 |")
    assert format_change(0.01234) == "+1.23%" and format_change(-0.5) == "-50.00%"
    page = study_markdown("T", "Q?", "cmd", ["table"], [], [("runs/a", "seeds")], notes=["n"])
    assert page.startswith("# T\n\nQ?\n") and "- [`runs/a`](runs/a/report.md)" in page
    assert "## Notes\n\n- n" in page and "## Figures" not in page


def test_command_line(tmp_path):
    opts = S.StudyOpts(out=REPO / "runs" / "x", quick=True, overrides=["llm.latency.inflation=1.5"])
    cmd = S.command_line("budget_shock.py", opts, [SCN / "budget_shock.yaml"])
    assert cmd == ("python analysis/budget_shock.py scenarios/budget_shock.yaml --out runs/x --quick "
                   "--set llm.latency.inflation=1.5")
    opts = S.StudyOpts(out=tmp_path, extra={"cv": [1.0, 2.5], "inflation": SCN / "x.yaml", "no_ppo": True,
                                            "mix": [], "backend": None, "off": False})
    cmd = S.command_line("y.py", opts, (), {"--cv": "cv", "--inflation": "inflation", "--no-ppo": "no_ppo",
                                            "--mix": "mix", "--backend": "backend", "--off": "off"})
    assert cmd.endswith("--cv 1 2.5 --inflation scenarios/x.yaml --no-ppo --mix")


# --------------------------------------------------------------------------------------------
# the studies' scenarios


def test_main_results_adds_rarrl(tmp_path):
    scns = main_results.plan(S.StudyOpts(out=tmp_path))
    assert [s.task.kind for s in scns] == ["decomposition", "structured_navigation"]
    assert all(s.policies[-1].kind == "ppo" for s in scns)
    assert all(s.evaluation.seeds == 5 and s.evaluation.episodes == 200 for s in scns)


def test_runtime_table_reference_and_size(tmp_path):
    scns = runtime_table.plan(S.StudyOpts(out=tmp_path))
    assert [s.task.kind for s in scns] == ["navigation", "inspection", "delivery"]
    for s in scns:
        assert s.reference_policy == "constrained_ppo"
        assert (s.evaluation.seeds, s.evaluation.episodes) == (runtime_table.SEEDS, runtime_table.EPISODES)


def test_runtime_figures_group_by_task_and_say_so(tmp_path, monkeypatch):
    """The runtime bars are grouped by task: the x axis says "task" and its ticks name the
    tasks (they were labelled "condition"); other bar figures keep "condition"."""
    from rarrl_des.report.figures import summary as fig_summary

    drawn = []
    real_save = fig_summary.save
    monkeypatch.setattr(fig_summary, "save",
                        lambda fig, path, rect=None: drawn.append(fig) or real_save(fig, path, rect))
    rows = [dict(task=t, policy=p, condition="nominal", tsr=0.9, tsr_se=0.01, llm_time_s=1.0,
                 llm_time_s_se=0.1, tokens=500.0, tokens_se=10.0)
            for t in ("navigation", "delivery") for p in ("heuristic", "constrained_ppo")]
    runtime_table._figures(pd.DataFrame(rows), tmp_path)
    assert len(drawn) == 3
    for fig in drawn:
        ax = fig.axes[0]
        assert ax.get_xlabel() == "task"
        assert [t.get_text() for t in ax.get_xticklabels()] == ["Navigation", "Delivery (Pick-Place)"]
    drawn.clear()
    fig_summary.plot_metric_bars(pd.DataFrame(rows), "tsr", tmp_path / "c.png", "TSR (%)")
    assert drawn[0].axes[0].get_xlabel() == "condition"


def test_budget_shock_sham_condition(tmp_path):
    (scn,) = budget_shock.plan(S.StudyOpts(out=tmp_path))
    conds = dict(condition_scenarios(scn))
    assert list(conds) == ["no_shock", "shock", budget_shock.SHAM]
    assert [s.fraction for s in conds[budget_shock.SHAM].budget.shocks] == [0.0]
    assert conds[budget_shock.SHAM].budget.shocks[0].window_s == conds["shock"].budget.shocks[0].window_s
    assert budget_shock.shock_conditions(scn) == ("no_shock", ["shock"])


def test_latency_conditions(tmp_path):
    scns = L.plan(S.StudyOpts(out=tmp_path, extra={"cv": [1, 2.5]}))
    var = scns[0]
    conds = dict(condition_scenarios(var))
    assert list(conds) == ["cv_x1", "cv_x2.5"]
    assert conds["cv_x2.5"].llm.latency.cv_scale == 2.5 and conds["cv_x2.5"].robot.cv_scale == 2.5
    assert all(s.policies[-1].kind == "ppo" for s in scns)
    assert scns[-1].name == "latency_inflation"
    # the shipped latency scenarios train RARRL under randomised latency, and add RARRL
    # trained at the nominal latency beside it; the old tight world randomises nothing
    from rarrl_des.rl.spec import spec_for

    def trained(scn):
        return {p.label: spec_for(p, scn).randomize for p in scn.policies if p.is_learned}

    grid = (("llm.latency.cv_scale", 1.0, 3.0), ("llm.latency.inflation", 1.0, 3.0))
    for scn in (scns[0], scns[-1]):
        assert trained(scn) == {"ppo": grid, "ppo_sampled": grid, "ppo_nominal": ()}
    assert scns[1].name == "latency_variance_tight"
    assert trained(scns[1]) == {"ppo": (), "ppo_sampled": ()}


def test_ceiling_cells(tmp_path):
    cells = ceiling.prepared(S.StudyOpts(out=tmp_path, extra={"exec_scale": [2.0], "eta": [0.5]}))
    ((f, eta, scn),) = cells
    base = load_scenario(SCN / "abstract_decomposition.yaml")
    assert scn.task.difficulty.low == pytest.approx(2 * base.task.difficulty.low)
    assert scn.task.difficulty.high == pytest.approx(2 * base.task.difficulty.high)
    assert scn.reasoning.eta_planner == scn.reasoning.eta_verifier == 0.5
    assert sorted(p.label for p in scn.policies) == ["always", "heuristic", "never", "ppo", "ppo_sampled",
                                                    "stage_rule"]
    assert dict(condition_scenarios(scn))[ceiling.UNLIMITED].budget.tokens >= 1e9


def test_ablation_variants(tmp_path):
    (scn,) = ablation.plan(S.StudyOpts(out=tmp_path, train_seeds=2))
    assert len(scn.policies) == 2 * 2 * len(ablation.VARIANTS)  # seeds x (greedy, sampled)
    assert {(p.variant, p.train_seed, p.deterministic) for p in scn.policies} == {
        (v, s, d) for v in ablation.VARIANTS for s in (0, 1) for d in (True, False)}
    assert len(S.training_groups([scn])) == 2 * len(ablation.VARIANTS)  # sampled: same checkpoints
    assert scn.reference_policy == "full_s0"


def test_calibration_maps_units_to_tokens(tmp_path):
    w, info = T.worlds(S.StudyOpts(out=tmp_path))
    # default unit ranges at 512 tokens: planner [10, 20], verifier [8, 15]: 13.25 units on average
    assert info["mean_units_level2"] == pytest.approx(13.25)
    assert info["tokens_per_unit"] == pytest.approx(380 / 13.25)
    cal = w["C"]
    assert cal.llm.tokens.model == "units" and cal.llm.latency.dist == "lognormal"
    assert (cal.llm.latency.mean_s, cal.llm.latency.std_s) == (0.82, 0.27)
    assert cal.budget.tokens == w["R"].budget.tokens
    # the observation is the same in all three worlds (checkpoints transfer)
    names = {k: world_config(s).feature_names() for k, s in w.items()}
    assert names["A"] == names["C"] == names["R"]


def test_reproduce_rejects_unknown_study(tmp_path):
    with pytest.raises(UserError, match="unknown study"):
        reproduce(tmp_path, quick=True, studies=["nope"])


# --------------------------------------------------------------------------------------------
# the command lines (analysis/*.py)

SCRIPTS = sorted(p.name for p in (REPO / "analysis").glob("[a-z]*.py"))


def test_every_study_has_a_script():
    modules = {p.stem for p in (REPO / "rarrl_des" / "studies").glob("[a-z]*.py")}
    helpers = {"study", "study_seeds", "reproduce", "fleet_latency_tables", "validate_queueing",
               "validate_faults", "adaptation_report", "adaptation_verdict", "intervention"}
    assert {s[:-3] for s in SCRIPTS} == (modules - helpers) | {"reproduce_all"}


@pytest.mark.parametrize("script", SCRIPTS)
def test_script_help(script, monkeypatch, capsys):
    monkeypatch.syspath_prepend(str(REPO / "analysis"))
    ns: dict = {}
    exec(compile((REPO / "analysis" / script).read_text(), script, "exec"), ns)
    with pytest.raises(SystemExit) as e:
        ns["main"](["--help"])
    assert e.value.code == 0 and "usage:" in capsys.readouterr().out


@pytest.mark.slow
def test_script_user_error_is_one_line_and_status_2(tmp_path):
    r = subprocess.run([sys.executable, str(REPO / "analysis" / "budget_shock.py"),
                        str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith("error: ") and r.stderr.count("\n") == 1 and "missing.yaml" in r.stderr


# --------------------------------------------------------------------------------------------
# end to end


EXPECTED = {
    "main_results": ["main_results.csv", "main_results_decomposition.md",
                     "main_results_structured_navigation.md", "main_results_tsr_vs_tokens.png"],
    "runtime_table": ["runtime_table.csv", "runtime_navigation.md", "runtime_inspection.md",
                      "runtime_delivery.md", "runtime_delivery_slow_3x.md",
                      "runtime_inspection_slow_3x.md", "runtime_tsr.png", "runtime_llm_time_s.png"],
    "budget_shock": ["budget_shock.csv", "budget_shock.md", "budget_shock_rates.png", "budget_shock_tsr.png"],
    "latency_robustness": ["latency_variance.md", "latency_variance_tight.md", "latency_inflation.md",
                           "latency_variance_tsr.png", "latency_variance_ri.png",
                           "latency_inflation_tsr.png"],
    "ceiling": ["ceiling.csv", "ceiling.md", "ceiling_tsr.png", "ceiling_gap.png"],
    "ablation": ["ablation.csv", "ablation_no_shock.md", "ablation_shock.md", "ablation.png"],
    "calibration_transfer": ["calibration_transfer.csv", "calibration_transfer.md",
                             "calibration_summary.md", "calibration_transfer.png"],
}
# The who-adapts figures (issue 16; also checked on a smaller run by tests/test_study_figures.py).
EXPECTED["budget_shock"] += ["budget_shock_change.png"]
EXPECTED["latency_robustness"] += ["latency_variance_change.png", "latency_inflation_change.png"]


@pytest.mark.slow
def test_reproduce_quick_writes_every_table_and_figure(tmp_path, monkeypatch):
    monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "out"
    readme = reproduce(out, quick=True, workers=2, log=lambda m: None)
    assert readme == out / "README.md" and readme.stat().st_size > 0
    assert any((tmp_path / "cache" / "checkpoints").iterdir())
    assert not (out / "cache").exists()  # the given cache was used
    for study in STUDIES:
        d = out / study
        assert (d / "report.md").stat().st_size > 0, study
        assert (d / "seeds.json").stat().st_size > 0, study
        for name in EXPECTED[study]:
            f = d / name
            assert f.is_file() and f.stat().st_size > 0, f"{study}/{name}"
        for f in list(d.glob("*.csv")) + list(d.glob("*.md")) + list(d.glob("*.png")):
            assert f.stat().st_size > 0, f
        for png in d.glob("*.png"):
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
        runs = list((d / "runs").iterdir())
        assert runs, study
        for r in runs:
            for name in ("summary.csv", "episodes.parquet", "report.md", "scenario.resolved.yaml"):
                assert (r / name).stat().st_size > 0, f"{r}/{name}"
        for csv in d.glob("*.csv"):
            assert len(pd.read_csv(csv)) > 0, csv
    assert "Main results" in readme.read_text()
    # every learned row (2 training seeds in quick mode) against the rule and the best baseline
    # (the transfer study's rows load one checkpoint per training seed)
    vs = pd.read_csv(out / "learned_vs_rules.csv")
    assert (vs["n_train_seeds"] == 2).all() and vs["diff_best"].notna().all()
    assert "Learned policies against the stage rule" in readme.read_text()


def test_learned_vs_rules_pairs_each_training_seed_with_the_rule_and_the_best_baseline(tmp_path):
    from rarrl_des.studies.learned_vs_rules import compare, markdown

    rows = []
    for seed in (0, 1):
        for e in range(10):
            base = dict(condition="nominal", seed=seed, episode=e, robot=0, tokens=0.0)
            rows.append(dict(base, policy="never", train_seed=-1, success=e < 3))
            rows.append(dict(base, policy="stage_rule", train_seed=-1, success=e < 6))
            rows.append(dict(base, policy="ppo", train_seed=0, success=e < 8))
            rows.append(dict(base, policy="ppo", train_seed=1, success=e < 4))
    run = tmp_path / "study" / "runs" / "r"
    run.mkdir(parents=True)
    pd.DataFrame(rows).to_parquet(run / "episodes.parquet")
    df = compare([("study", run)])
    assert list(df["policy"]) == ["ppo"]  # the baselines are not compared
    r = df.iloc[0]
    assert r["n_train_seeds"] == 2 and r["tsr"] == pytest.approx(0.6)
    assert r["rule_policy"] == "stage_rule" and r["best_policy"] == "stage_rule"
    assert r["diff_rule"] == pytest.approx(np.mean([0.8 - 0.6, 0.4 - 0.6]))
    assert r["diff_rule_train_std"] == pytest.approx(np.std([0.2, -0.2], ddof=1))
    assert r["poi_rule"] == pytest.approx(0.5)  # seed 0 above in both test seeds, seed 1 below
    assert "| study | r | nominal | ppo | 2 | 60.0 [" in markdown(df)


def test_a_study_report_names_every_training_seed_and_the_tuned_stage_rule():
    from rarrl_des.studies.study_seeds import seeds_record, seeds_text

    d = load_scenario(SCENARIOS / "budget_shock.yaml").model_dump(mode="json")
    for p in d["policies"]:
        if p["kind"] in ("ppo", "constrained_ppo"):
            p["train_seeds"] = 5
    scn = scenario_from_dict(d, source=SCENARIOS / "budget_shock.yaml")
    text = seeds_text(scn, 7)
    assert "training on split `train`: train_seeds 0..4, 60,000 steps" in text
    assert "tuning of fixed, heuristic, stage_rule on validation seeds" in text
    assert seeds_record(scn)["train"]["ppo"]["train_seeds"] == 5
