"""Report layer: cell formatting and significance marks, markdown tables, every figure writes a
real PNG, and report.md carries the table, the tests and the figure links."""

from __future__ import annotations

import io
import math
import re
import struct
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from rich.console import Console

from rarrl_des.report import (
    console_table,
    format_summary,
    plot_heatmap,
    plot_lines,
    plot_metric_bars,
    plot_timeline,
    plot_tsr_vs_tokens,
    policy_colors,
    significance_mark,
    to_markdown,
    write_report,
)
from rarrl_des.sim.records import StepRecord

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
POLICIES = ["never", "always", "fixed", "heuristic", "ppo"]
CONDITIONS = ["nominal", "slow_x1.5"]


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) from the IHDR chunk; asserts the signature and a non-trivial file."""
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    assert data[12:16] == b"IHDR"
    assert len(data) > 10_000, f"{path.name} is suspiciously small ({len(data)} bytes)"
    return struct.unpack(">II", data[16:24])


def make_summary() -> pd.DataFrame:
    """Five policies x two conditions, the reference `heuristic`, known p-values."""
    rng = np.random.default_rng(0)
    rows = []
    for cond in CONDITIONS:
        for i, pol in enumerate(POLICIES):
            ref = pol == "heuristic"
            rows.append(
                {
                    "policy": pol,
                    "condition": cond,
                    "params": {"fixed": "k=3", "heuristic": "threshold=0.4"}.get(pol, ""),
                    "n_episodes": 200,
                    "n_seeds": 10,
                    "tsr": 0.4 + 0.1 * i,
                    "tsr_std": 0.05,
                    "tsr_se": 0.03,
                    "el": 20.0 - i,
                    "el_se": 0.5,
                    "time_s": 30.0 + 2 * i,
                    "time_s_se": 1.2,
                    "llm_time_s": 3.0 * i,
                    "llm_time_s_se": 0.2,
                    "llm_wait_s": 0.05 * i,
                    "tokens": 800.0 * i,
                    "tokens_se": 40.0,
                    "ri": 2.0 * i,
                    "ri_se": 0.1,
                    "rf": 0.1 * i,
                    "re": 0.01 * (i + 1),
                    "p_tsr": math.nan if ref else [0.2, 0.004, 0.03, 0.5, 0.0001][i],
                    "p_time_s": math.nan if ref else 0.04,
                    "p_tokens": math.nan if ref else 0.001,
                    "p_llm_time_s": math.nan if ref else rng.uniform(0, 1),
                    "reference": "heuristic",
                    "ri_before_shock": 1.0 * i,
                    "ri_after_shock": 0.5 * i,
                    "rate_before_shock": 0.1 * i,
                    "rate_after_shock": 0.05 * i,
                }
            )
    return pd.DataFrame(rows)


@pytest.fixture
def summary() -> pd.DataFrame:
    return make_summary()


def make_steps(n: int, think_every: int, *, robot: int = 0, seed: int = 0) -> list[StepRecord]:
    """A plausible episode: think (queue + planner, sometimes verifier) then execute."""
    rng = np.random.default_rng(seed)
    t, out = 0.0, []
    for k in range(n):
        t0, calls = t, []
        if think_every and k % think_every == 0:
            for role in ("planner", "verifier")[: 1 + k % 2]:
                wait = float(rng.uniform(0, 0.4))
                lat = wait + float(rng.lognormal(-0.25, 0.33))
                calls.append((role, t, wait, lat, True))
                t += lat
        ex = float(rng.uniform(0.3, 1.0))
        out.append(
            StepRecord(
                robot=robot,
                step=k,
                t_start=t0,
                t_end=t + ex,
                action="THINK(planner,1)" if calls else "ACT",
                executed="navigate(1)",
                failed=bool(rng.random() < 0.2),
                stage="search",
                u=0.5,
                tokens=300 * len(calls),
                reward=0.0,
                budget_left=1000.0,
                calls=calls,
                exec_start=t,
            )
        )
        t += ex
    return out


# ------------------------------------------------------------------------------------------
# Tables


def test_significance_marks():
    assert significance_mark(0.2) == ""
    assert significance_mark(0.049) == "*"
    assert significance_mark(0.05) == ""
    assert significance_mark(0.0099) == "**"
    assert significance_mark(math.nan) == ""
    assert significance_mark(None) == ""


def test_format_summary_cells_and_marks(summary):
    shown = format_summary(summary)
    assert list(shown.columns[:3]) == ["Policy", "Condition", "Params"]
    assert "TSR (%)" in shown.columns and "Tokens" in shown.columns
    tsr = shown["TSR (%)"].tolist()
    # p_tsr: never 0.2 -> none, always 0.004 -> **, fixed 0.03 -> *, heuristic ref, ppo 1e-4 -> **
    assert tsr[:5] == ["40.0 ± 3.0", "50.0 ± 3.0**", "60.0 ± 3.0*", "70.0 ± 3.0", "80.0 ± 3.0**"]
    assert shown["Policy"].tolist()[3] == "heuristic (ref)"
    assert shown["Time (s)"].tolist()[1] == "32.0 ± 1.2*"
    assert shown["Tokens"].tolist()[2] == "1,600 ± 40**"
    assert shown["Tokens"].tolist()[3] == "2,400 ± 40"  # the reference has no mark
    assert shown["RF (%)"].tolist()[1] == "10.0"
    # std over seeds instead of SE; fractions instead of percent
    std = format_summary(summary, columns=["policy", "tsr"], pct=False, spread="std")
    assert list(std.columns) == ["Policy", "TSR"]
    assert std["TSR"].tolist()[0] == "0.400 ± 0.050"


def test_format_summary_missing_values_and_columns(summary):
    s = summary.copy()
    s.loc[0, "tokens"] = math.nan
    assert format_summary(s, columns=["tokens"])["Tokens"][0] == "—"
    with pytest.raises(KeyError, match="nope"):
        format_summary(s, columns=["policy", "nope"])


def test_to_markdown_shape():
    df = pd.DataFrame({"a": ["x", "y|z", "w"], "b": ["1.0", "2.5", "—"], "c": ["p", "q", "r"]})
    md = to_markdown(df)
    lines = md.splitlines()
    assert len(lines) == 2 + len(df)
    for line in lines:
        cells = re.split(r"(?<!\\)\|", line)
        assert cells[0] == "" and cells[-1] == ""
        assert len(cells) - 2 == df.shape[1]
    assert re.fullmatch(r"\| :-+ \| -+: \| :-+ \|", lines[1])  # numbers right-aligned
    assert "y\\|z" in md


def test_console_table_renders(summary):
    table = console_table(summary, title="test")
    assert table.row_count == len(summary)
    buf = io.StringIO()
    Console(file=buf, width=250, color_system=None).print(table)
    assert "heuristic (ref)" in buf.getvalue() and "80.0±3.0**" in buf.getvalue()


def test_the_console_table_fits_100_columns_and_keeps_every_mark():
    """Six policies (a long label, tuned parameters), two conditions, one robot (no queue
    wait): within 100 columns, no cell cut or folded, every significance mark there."""
    rows = []
    for cond in ("no_shock", "shock"):
        for pol, par in [("never", ""), ("always", ""), ("fixed", "k=5"),
                         ("heuristic", "threshold=0.4"), ("constrained_ppo", ""), ("ppo", "")]:
            rows.append({"policy": pol, "condition": cond, "params": par, "reference": "always",
                         "tsr": 0.575, "tsr_se": 0.079, "p_tsr": 0.001, "el": 8.1, "el_se": 0.7,
                         "time_s": 6.3, "time_s_se": 0.5, "p_time_s": 0.03, "llm_time_s": 2.5,
                         "llm_time_s_se": 0.2, "p_llm_time_s": 0.001, "llm_wait_s": 0.0,
                         "llm_wait_s_se": 0.0, "tokens": 1214.0, "tokens_se": 109.0,
                         "p_tokens": 0.004, "ri": 1.6, "ri_se": 0.1, "rf": 0.261, "re": 0.572})
    summary = pd.DataFrame(rows)
    marks = sum(cell.count("*") for col in format_summary(summary).columns
                for cell in format_summary(summary)[col])
    buf = io.StringIO()
    Console(file=buf, width=100, color_system=None).print(console_table(summary))
    text = buf.getvalue()
    lines = text.splitlines()
    assert max(len(ln) for ln in lines) <= 100 and "…" not in text
    table_lines = [ln for ln in lines if ln.startswith(("never", "always", "fixed", "heuristic",
                                                        "constrained_ppo", "ppo"))]
    assert len(table_lines) == 12  # one line per row: nothing folded
    assert sum(ln.count("*") for ln in table_lines) == marks  # report.md's marks, all
    assert "Wait" not in text and "LLM (s)" in text  # zero in every row: dropped
    assert "tuned on validation seeds: fixed k=5; heuristic threshold=0.4" in " ".join(
        ln.strip() for ln in lines)


# ------------------------------------------------------------------------------------------
# Figures


def test_plot_tsr_vs_tokens(summary, tmp_path):
    out = plot_tsr_vs_tokens(summary, tmp_path / "tsr_vs_tokens.png")
    w, h = png_size(out)
    assert w >= 600 and h >= 400
    assert not list(tmp_path.glob(".*.tmp"))  # the temporary file was renamed away


def test_plot_metric_bars(summary, tmp_path):
    for metric, label in (
        ("tsr", "TSR (%)"),
        ("time_s", "time per episode (s)"),
        ("tokens", "tokens per episode"),
    ):
        png_size(plot_metric_bars(summary, metric, tmp_path / f"{metric}.png", label))


def test_plot_timeline(tmp_path):
    steps = {
        "never": make_steps(12, 0, seed=1),
        "always": make_steps(8, 1, seed=2),
        "ppo": make_steps(10, 3, seed=3),
    }
    out = plot_timeline(
        steps,
        tmp_path / "timeline.png",
        title="one episode",
        outcomes={"never": False, "always": True},
        shock_times={"ppo": 5.0},
    )
    w, h = png_size(out)
    assert w >= 1000
    # a fleet: one row per robot
    fleet = {"ppo": make_steps(5, 2, robot=0) + make_steps(5, 2, robot=1, seed=4)}
    png_size(plot_timeline(fleet, tmp_path / "fleet.png"))


def test_plot_lines_and_heatmap(tmp_path):
    rows = [
        {"inflation": f, "policy": p, "tsr": 90 - 10 * f * (i + 1), "se": 2.0, "concurrency": c}
        for f in (1.0, 1.5, 2.0)
        for i, p in enumerate(["heuristic", "ppo"])
        for c in (1, 2, 4)
    ]
    df = pd.DataFrame(rows)
    png_size(
        plot_lines(
            df,
            "inflation",
            "tsr",
            "policy",
            tmp_path / "lines.png",
            "latency inflation (x)",
            "TSR (%)",
            yerr="se",
        )
    )
    png_size(
        plot_lines(
            df.assign(level=df["inflation"].map(str)),
            "level",
            "tsr",
            None,
            tmp_path / "lines_cat.png",
            "level",
            "TSR (%)",
        )
    )
    grid = df[df["policy"] == "ppo"]
    grid = pd.concat([grid, pd.DataFrame([{"inflation": 3.0, "concurrency": 1, "tsr": 5.0}])])
    png_size(
        plot_heatmap(
            grid,
            "inflation",
            "concurrency",
            "tsr",
            tmp_path / "heat.png",
            "latency inflation (x)",
            "endpoint slots",
            "TSR (%) of ppo",
        )
    )


def test_policy_colors_stable_and_distinct():
    a = policy_colors(["ppo", "never", "mine", "yours"])
    b = policy_colors(["never", "ppo"])
    assert a["ppo"] == b["ppo"] and a["never"] == b["never"]
    assert len(set(a.values())) == 4


def test_figure_path_must_be_png(summary, tmp_path):
    with pytest.raises(ValueError, match="PNG"):
        plot_tsr_vs_tokens(summary, tmp_path / "x.pdf")


# ------------------------------------------------------------------------------------------
# report.md


def test_write_report(summary, tmp_path):
    fig = plot_tsr_vs_tokens(summary, tmp_path / "tsr_vs_tokens.png")
    path = write_report(
        tmp_path,
        "budget_shock",
        "Which strategy adapts when the budget is halved?",
        summary,
        [str(fig), "tokens.png"],
        ["PPO trained for 200k steps."],
        "rarrl-des run scenarios/budget_shock.yaml",
        "validation 0-9, test 100-129",
    )
    assert path == tmp_path / "report.md"
    text = path.read_text(encoding="utf-8")
    assert text.startswith("# budget_shock")
    assert "Which strategy adapts" in text
    assert "rarrl-des run scenarios/budget_shock.yaml" in text
    assert "validation 0-9, test 100-129" in text
    assert to_markdown(format_summary(summary)) in text
    assert "![TSR vs. tokens](tsr_vs_tokens.png)" in text and "](tokens.png)" in text
    assert "k=3" in text and "threshold=0.4" in text
    assert "`ppo` − `heuristic`: TSR +10.0 pp (p<0.001 **)" in text
    assert "Before and after the budget shock" in text
    assert "docs/metrics.md" in text
    assert "PPO trained for 200k steps." in text


def test_report_shows_the_training_seeds_of_learned_rows(summary, tmp_path):
    """Learned rows: TSR and return with their crossed intervals and the seeds' agreement."""
    learned = summary["policy"] == "ppo"
    s = summary.assign(n_train_seeds=np.where(learned, 5, np.nan), return_=0.0)
    s["return"] = np.where(learned, -0.25, 0.1)
    for m, lo, hi, mn, mx in (("tsr", 0.801, 0.9049, 0.79, 0.93), ("return", -0.4, -0.1, -0.5, 0.0)):
        s[f"{m}_ci_low"], s[f"{m}_ci_high"] = np.where(learned, lo, np.nan), np.where(learned, hi, np.nan)
        s[f"{m}_train_min"], s[f"{m}_train_max"] = np.where(learned, mn, np.nan), np.where(learned, mx, np.nan)
        s[f"{m}_train_spread"] = s[f"{m}_train_max"] - s[f"{m}_train_min"]
    text = write_report(tmp_path, "x", "", s, [], [], "cmd", "").read_text(encoding="utf-8")
    assert "### Training seeds" in text
    row = next(line for line in text.splitlines() if line.startswith("| ppo | " + CONDITIONS[0]))
    tsr = 100 * float(s.loc[learned, "tsr"].iloc[0])
    assert f"| 5 | {tsr:.1f} [80.1, 90.5] | 79.0 – 93.0 (14.0) | -0.250 [-0.400, -0.100] |" in row
    assert row.endswith("| -0.500 – 0.000 (0.500) |")
    assert sum(line.startswith("| ") and " | 5 | " in line for line in text.splitlines()) == 2
    # no learned rows: no section
    plain = write_report(tmp_path / "p", "x", "", summary, [], [], "cmd", "")
    assert "### Training seeds" not in plain.read_text(encoding="utf-8")


def test_the_console_trace_names_failed_and_retried_calls_the_shock_and_the_end():
    from rarrl_des.report.episode import trace_lines
    from rarrl_des.sim.records import EpisodeRecord, StepRecord

    steps = [StepRecord(0, 1, 0.0, 2.0, "THINK(verifier,1)", "inspect(0)", False, "inspect",
                        1.0, 300, -0.1, 1.0, calls=[("verifier", 0.0, 0.0, 0.8, False),
                                                    ("verifier", 0.8, 0.1, 0.7, True)]),
             StepRecord(0, 2, 2.0, 3.0, "ACT", "pick(0)", True, "pick", 0.7, 0, -0.1, 0.7)]
    rec = EpisodeRecord(steps=2, time_s=3.0, tokens=300, n_calls=2, n_failed_calls=1,
                        deadline_hit=True, truncated=True, shock_time_s=1.5)
    lines = trace_lines(steps, [rec], deadline_s=3.0)
    assert lines[0].split()[:4] == ["t", "start-end", "(s)", "step"]
    assert "verifier wait 0.00s latency 0.80s FAILED; verifier wait 0.10s latency 0.70s " \
           "retry ok" in lines[1]
    assert "budget shock at t=1.50s" in lines[2] and "pick(0)" in lines[3]
    assert lines[4].startswith("robot 0: deadline reached after 2 steps, 3.00 s, 300 tokens, "
                               "2 LLM calls (1 failed)")
    assert lines[-1] == "deadline: 3 s"


def test_heatmaps_share_a_colour_scale_and_colour_an_all_zero_map(tmp_path, monkeypatch):
    """vmin/vmax fix the scale (one per metric across policies): the same value has the same
    colour in two maps; a map of zeros is coloured (a colour of the map), not blank."""
    import matplotlib as mpl

    from rarrl_des.report.figures import charts

    cells = [(a, b) for a in (1, 2) for b in (1, 2)]
    low = pd.DataFrame([{"x": a, "y": b, "v": 0.5} for a, b in cells])
    high = pd.DataFrame([{"x": a, "y": b, "v": 0.5 if a == 1 else 1.0} for a, b in cells])
    seen = {}

    def spy(ax, z, cm, norm, fmt):
        seen.setdefault("norms", []).append((norm.vmin, norm.vmax))
        seen.setdefault("colours", []).append([cm(norm(v)) for v in z.ravel()])

    monkeypatch.setattr(charts, "_annotate_cells", spy)
    for name, df in (("low", low), ("high", high)):
        plot_heatmap(df, "x", "y", "v", tmp_path / f"{name}.png", "x", "y", name,
                     vmin=0.5, vmax=1.0)
    plot_heatmap(low.assign(v=0.0), "x", "y", "v", tmp_path / "zero.png", "x", "y", "zero")
    assert seen["norms"][:2] == [(0.5, 1.0), (0.5, 1.0)]
    assert seen["colours"][0][0] == seen["colours"][1][0]  # 0.5: the same colour in both
    lo, hi = seen["norms"][2]
    assert lo < 0.0 < hi  # a one-value range widened around it
    viridis = mpl.colormaps["viridis"]
    assert all(c == viridis(0.5) for c in seen["colours"][2])  # coloured, mid-scale


def test_the_learning_curve_draws_return_tokens_and_the_validation_evaluation(tmp_path,
                                                                            monkeypatch):
    from rarrl_des.report.figures import charts

    drawn = []
    real = charts.new_grid

    def spy(*a, **kw):
        fig, axes = real(*a, **kw)
        drawn.append(axes)
        return fig, axes

    monkeypatch.setattr(charts, "new_grid", spy)
    log = pd.DataFrame({"global_step": [2048, 4096, 6144], "return_mean": [-0.2, 0.1, 0.3],
                        "tsr": [0.5, 0.7, 0.8], "tokens_mean": [900.0, 700.0, 650.0],
                        "val_tsr": [0.45, float("nan"), 0.78]})
    charts.plot_learning_curve(log, tmp_path / "with.png", "t")
    charts.plot_learning_curve(log.drop(columns=["val_tsr"]), tmp_path / "without.png", "t")
    with_val, without = ([[ln.get_label() for ln in ax.get_lines()] for ax in axes[0]]
                         for axes in drawn)
    assert [ax.get_ylabel() for ax in drawn[0][0]] == ["episode return", "TSR (%)",
                                                       "tokens per episode"]
    assert with_val == [["training rollouts"], ["training rollouts", "validation seeds"],
                        ["training rollouts"]]
    assert without == [["training rollouts"]] * 3
    val_line = drawn[0][0][1].get_lines()[1]
    assert list(val_line.get_xdata()) == [2048, 6144]  # the NaN update is not drawn
    # what rl.train writes now: every validation column, each in its own panel
    drawn.clear()
    full = log.assign(val_return=[0.0, float("nan"), 0.2],
                      val_tokens=[800.0, float("nan"), 600.0])
    charts.plot_learning_curve(full, tmp_path / "full.png", "t")
    assert [[ln.get_label() for ln in ax.get_lines()] for ax in drawn[0][0]] == [
        ["training rollouts", "validation seeds"]] * 3
    tokens_val = drawn[0][0][2].get_lines()[1]
    assert (list(tokens_val.get_xdata()), list(tokens_val.get_ydata())) == ([2048, 6144],
                                                                           [800.0, 600.0])


def test_paired_changes_are_paired_means_with_t_intervals():
    from scipy import stats

    from rarrl_des.report.figures.change import paired_changes

    base = [1, 1, 0, 1, 0, 1, 1, 0]
    shock = [1, 0, 0, 1, 0, 0, 1, 1]
    rows = [{"policy": "p", "condition": c, "seed": 0, "episode": e, "robot": 0, "success": v}
            for c, vals in (("a", base), ("b", shock)) for e, v in enumerate(vals)]
    rows.append({"policy": "p", "condition": "b", "seed": 0, "episode": 99, "robot": 0,
                 "success": 1})  # unmatched: not paired, left out
    out = paired_changes(pd.DataFrame(rows), "a").iloc[0]
    d = np.array(shock, float) - np.array(base, float)
    half = stats.t.ppf(0.975, len(d) - 1) * d.std(ddof=1) / np.sqrt(len(d))
    assert out["n"] == 8 and out["change"] == pytest.approx(100 * d.mean())
    assert (out["ci_low"], out["ci_high"]) == pytest.approx((100 * (d.mean() - half),
                                                             100 * (d.mean() + half)))
