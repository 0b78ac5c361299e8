"""Latency calibration: parameter recovery, model choice, the scenario block, bad files, plot."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from rich.console import Console
from scipy.optimize import brentq
from scipy.special import gamma as gamma_fn

from rarrl_des.calibrate import (
    CHECKED_QUANTILES,
    FIT_DISTS,
    QUANTILES,
    fit_latency,
    latency_block,
    load_latency_samples,
    plot_fit,
    quantile_table,
    run_calibrate,
)
from rarrl_des.errors import DataFileError, UserError

DATA = Path(__file__).parent / "data" / "latencies_sample.csv"
MEAN, P95, STD = 0.82, 1.34, 0.28
Z95 = 1.6448536269514722
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def lognormal_params(mean: float, p95: float) -> tuple[float, float]:
    """(mu, sigma) of the lognormal with this mean and 95th percentile (the smaller root)."""
    sigma = Z95 - math.sqrt(Z95**2 - 2 * math.log(p95 / mean))
    return math.log(mean) - sigma**2 / 2, sigma


def weibull_params(mean: float, std: float) -> tuple[float, float]:
    """(k, lambda) of the Weibull with this mean and std."""
    cv = std / mean
    k = brentq(
        lambda c: math.sqrt(gamma_fn(1 + 2 / c) / gamma_fn(1 + 1 / c) ** 2 - 1) - cv, 0.5, 50
    )
    return k, mean / gamma_fn(1 + 1 / k)


def draw(dist: str, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if dist == "lognormal":
        mu, sigma = lognormal_params(MEAN, P95)
        return rng.lognormal(mu, sigma, n)
    if dist == "gamma":
        k = (MEAN / STD) ** 2
        return rng.gamma(k, MEAN / k, n)
    k, lam = weibull_params(MEAN, STD)
    return lam * rng.weibull(k, n)


def write(tmp_path: Path, text: str, name: str = "trace.csv") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def test_lognormal_params_helper_matches_design():
    mu, sigma = lognormal_params(0.82, 1.34)
    assert sigma == pytest.approx(0.332, abs=1e-3)
    assert mu == pytest.approx(-0.254, abs=1e-3)


# --- parameter recovery and model choice --------------------------------------------------


@pytest.mark.slow
def test_recovers_lognormal_and_picks_it():
    rep = fit_latency(draw("lognormal", 5000, seed=1))
    assert rep.best == "lognormal"
    f = rep.fit("lognormal")
    assert f.mean == pytest.approx(MEAN, rel=0.02)
    assert f.p95 == pytest.approx(P95, rel=0.03)
    mu, sigma = lognormal_params(MEAN, P95)
    assert f.params["sigma"] == pytest.approx(sigma, rel=0.03)
    assert f.params["mu"] == pytest.approx(mu, abs=0.02)
    # The lognormal MLE with loc=0 is closed form: mean and std of log(x).
    logx = np.log(rep.samples)
    assert f.params["mu"] == pytest.approx(logx.mean(), rel=1e-6)
    assert f.params["sigma"] == pytest.approx(logx.std(ddof=0), rel=1e-4)
    assert f.ks_pvalue > 0.05


@pytest.mark.slow
@pytest.mark.parametrize("dist", ["gamma", "weibull"])
def test_recovers_mean_std_and_picks_right_family(dist):
    rep = fit_latency(draw(dist, 5000, seed=2))
    assert rep.best == dist
    f = rep.fit(dist)
    assert f.mean == pytest.approx(MEAN, rel=0.02)
    assert f.std == pytest.approx(STD, rel=0.04)
    assert f.ks_pvalue > 0.05


@pytest.mark.slow
@pytest.mark.parametrize("dist", ["lognormal", "gamma", "weibull"])
def test_pick_is_reliable_across_seeds(dist):
    # Among the families with location 0 the true one wins; overall, a shifted family (which
    # contains it) or the mixture may fit as well, and whichever wins is not rejected.
    reps = [fit_latency(draw(dist, 3000, seed=100 + s)) for s in range(5)]
    assert [min((r.fit(d) for d in ("lognormal", "gamma", "weibull")), key=lambda f: f.bic).dist
            for r in reps] == [dist] * 5
    assert all(r.recommended == r.best and r.warning is None for r in reps)
    assert all(r.best_fit.max_q_error < 0.03 for r in reps)


def test_scores_are_consistent():
    rep = fit_latency(draw("gamma", 1000, seed=3))
    for f in rep.fits:
        assert f.n_params == {"mixture": 5}.get(f.dist, 3 if f.dist.startswith("shifted_") else 2)
        assert f.aic == pytest.approx(2 * f.n_params - 2 * f.loglik)
        assert f.bic == pytest.approx(f.n_params * math.log(1000) - 2 * f.loglik)
        assert f.loglik == pytest.approx(float(np.sum(f.frozen().logpdf(rep.samples))))
        assert 0 <= f.ks_stat <= 1 and 0 <= f.ks_pvalue <= 1
        assert f.p50 < f.p95 < f.p99
        data_q = np.quantile(rep.samples, CHECKED_QUANTILES)
        np.testing.assert_allclose(f.q_errors, f.frozen().ppf(CHECKED_QUANTILES) / data_q - 1)
    assert rep.best == min(rep.fits, key=lambda f: f.bic).dist
    table = rep.fit_table()
    assert list(table["dist"]) == list(FIT_DISTS)
    assert table["best"].sum() == 1 and table.loc[table["best"], "delta_bic"].item() == 0


@pytest.mark.slow
def test_quantile_table():
    rep = fit_latency(draw("lognormal", 4000, seed=4))
    qt = quantile_table(rep)
    assert list(qt.columns) == ["q", "data", *FIT_DISTS]
    assert list(qt["q"]) == list(QUANTILES)
    np.testing.assert_allclose(qt["data"], np.quantile(rep.samples, QUANTILES))
    np.testing.assert_allclose(qt["lognormal"], rep.fit("lognormal").frozen().ppf(QUANTILES))
    # The true model tracks the data quantiles closely.
    np.testing.assert_allclose(qt["lognormal"], qt["data"], rtol=0.04)
    assert qt.loc[qt["q"] == 0.95, "lognormal"].item() == pytest.approx(rep.fit("lognormal").p95)


def test_fit_needs_twenty_samples():
    with pytest.raises(DataFileError, match=r"trace\.csv: only 19 .*at least 20"):
        fit_latency(draw("gamma", 19, seed=5), source="trace.csv")
    fit_latency(draw("gamma", 20, seed=5))
    with pytest.raises(DataFileError, match="> 0"):
        fit_latency(np.r_[draw("gamma", 30, seed=5), -1.0])
    with pytest.raises(DataFileError, match="all 25 latency samples are equal"):
        fit_latency(np.full(25, 0.5))


# --- scenario block ------------------------------------------------------------------------


@pytest.mark.slow
def test_latency_block_lognormal_schema_and_values():
    rep = fit_latency(draw("lognormal", 5000, seed=6))
    text = latency_block(rep)
    doc = yaml.safe_load(text)
    assert list(doc) == ["latency"]
    block = doc["latency"]
    assert set(block) == {"dist", "mean_s", "p95_s", "inflation", "cv_scale"}
    assert block["dist"] == "lognormal"
    f = rep.fit("lognormal")
    assert block["mean_s"] == pytest.approx(f.mean, rel=1e-3)
    assert block["p95_s"] == pytest.approx(f.p95, rel=1e-3)
    assert block["inflation"] == 1.0 and block["cv_scale"] == 1.0


@pytest.mark.parametrize("dist", ["gamma", "weibull"])
def test_latency_block_mean_std(dist):
    rep = fit_latency(draw("lognormal", 2000, seed=7))  # the block follows --dist, not the best fit
    block = yaml.safe_load(latency_block(rep, dist))["latency"]
    assert set(block) == {"dist", "mean_s", "std_s", "inflation", "cv_scale"}
    assert block["dist"] == dist
    assert block["mean_s"] == pytest.approx(rep.fit(dist).mean, rel=1e-3)
    assert block["std_s"] == pytest.approx(rep.fit(dist).std, rel=1e-3)


def test_latency_block_empirical_and_indent():
    rep = fit_latency(draw("gamma", 100, seed=8), source="data/trace.csv")
    block = yaml.safe_load(latency_block(rep, "empirical", column="latency_s"))["latency"]
    assert block == {
        "dist": "empirical",
        "path": "data/trace.csv",
        "column": "latency_s",
        "inflation": 1.0,
        "cv_scale": 1.0,
    }
    block = yaml.safe_load(latency_block(rep, "empirical", path="yes"))["latency"]
    assert block["path"] == "yes" and "column" not in block  # quoted, not read as a boolean
    pasted = "llm:\n  concurrency: 2\n" + latency_block(rep, indent=2)
    llm = yaml.safe_load(pasted)["llm"]
    assert llm["concurrency"] == 2 and llm["latency"]["dist"] == rep.best
    with pytest.raises(UserError, match="unknown latency dist"):
        latency_block(rep, "pareto")
    with pytest.raises(UserError, match="path"):
        latency_block(fit_latency(draw("gamma", 30, seed=8)), "empirical")


# --- loading -------------------------------------------------------------------------------


def test_load_committed_sample():
    x = load_latency_samples(DATA)
    assert x.shape == (300,) and x.dtype == float
    assert x.mean() == pytest.approx(0.82, abs=0.01)
    assert np.quantile(x, 0.95) == pytest.approx(1.34, abs=0.02)
    assert np.all(x > 0)


def test_load_formats(tmp_path):
    plain = write(tmp_path, "0.5\n0.7\n\n# a comment\n0.9\n", "plain.txt")
    np.testing.assert_allclose(load_latency_samples(plain), [0.5, 0.7, 0.9])
    only_numeric = write(tmp_path, "call,model,t\nx1,a,0.4\nx2,b,0.6\n")
    np.testing.assert_allclose(load_latency_samples(only_numeric), [0.4, 0.6])
    named = write(tmp_path, "call_id,latency_s,tokens\n1,0.4,300\n2,0.6,380\n")
    np.testing.assert_allclose(load_latency_samples(named), [0.4, 0.6])
    chosen = load_latency_samples(named, column="tokens")
    np.testing.assert_allclose(chosen, [300, 380])
    tsv = write(tmp_path, "latency\tmodel\n0.4\tx\n0.6\ty\n", "t.tsv")
    np.testing.assert_allclose(load_latency_samples(tsv), [0.4, 0.6])
    bom = tmp_path / "bom.csv"
    bom.write_bytes("\ufefflatency_s\n0.4\n0.6\n".encode())
    np.testing.assert_allclose(load_latency_samples(bom), [0.4, 0.6])
    zero = write(tmp_path, "latency_s\n0\n0.6\n")
    np.testing.assert_allclose(load_latency_samples(zero, allow_zero=True), [0.0, 0.6])


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ("model,region\na,eu\nb,us\n", "no numeric column"),
        ("latency_s\n0.4\n-0.2\n0.6\n", r"line 3: negative latency '-0.2'"),
        ("latency_s\n0.4\n0.5\nnan\n", r"line 4: missing or NaN"),
        (
            "id,latency_s\n1,0.4\n\n2,\n3,0.5\n",
            r"line 4: missing or NaN value '' in column 'latency_s'",
        ),
        ("latency_s\n0.4\n\n0.5\n0.6,0.7\n", r"not a readable CSV \(.*line 5"),
        ("latency_s\n0.4\ninf\n0.6\n", r"line 3: infinite value"),
        ("latency_s\n0.4\n0\n0.6\n", r"line 3: zero latency"),
        ("latency_s\n0.4\nslow\n0.6\n", r"line 3: non-numeric value 'slow' in column 'latency_s'"),
        ("0.4\n0.5\nabc\n", r"line 3: non-numeric value 'abc'"),
        ("latency_s\n0.4\n", r"only 1 latency sample\(s\); need at least 2"),
        ("", "empty"),
        ("\n# only comments\n\n", "empty"),
        ("latency_s\n", "no data rows"),
        ("start,end\n0.1,0.5\n0.2,0.9\n", r"several numeric columns \(start, end\).*--column"),
        ("0.1,0.5\n0.2,0.9\n", "no header row"),
        (
            "Dear reviewer,\nthis is a letter, not a trace,\nof, latencies, at, all\n",
            "not a readable CSV",
        ),
        ("This file holds notes.\nNothing numeric here.\n", "no numeric column"),
    ],
)
def test_bad_files_raise_named_errors(tmp_path, text, pattern):
    p = write(tmp_path, text, "bad_trace.csv")
    with pytest.raises(DataFileError, match=pattern) as exc:
        load_latency_samples(p)
    msg = str(exc.value)
    assert msg.startswith(str(p)) and "\n" not in msg


def test_more_bad_inputs(tmp_path):
    with pytest.raises(DataFileError, match=r"missing\.csv: latency file not found"):
        load_latency_samples(tmp_path / "missing.csv")
    with pytest.raises(DataFileError, match="not a file"):
        load_latency_samples(tmp_path)
    garbage = tmp_path / "garbage.bin"
    garbage.write_bytes(bytes(np.random.default_rng(0).integers(0, 256, 2000, dtype=np.uint8)))
    with pytest.raises(DataFileError, match=r"garbage\.bin: not a (UTF-8 )?text file"):
        load_latency_samples(garbage)
    p = write(tmp_path, "latency_s\n" + "0.5\n" * 5, "few.csv")
    with pytest.raises(DataFileError, match=r"few\.csv: only 5 .*at least 20"):
        load_latency_samples(p, min_samples=20)
    with pytest.raises(DataFileError, match=r"few\.csv: no column 'lat' \(columns: latency_s\)"):
        load_latency_samples(p, column="lat")
    # A column picked by name is checked like any other.
    q = write(tmp_path, "id,latency\n1,0.4\n2,-1\n", "neg.csv")
    with pytest.raises(
        DataFileError, match=r"neg\.csv: line 3: negative latency '-1' in column 'latency'"
    ):
        load_latency_samples(q)


# --- plot and the CLI body -----------------------------------------------------------------


@pytest.mark.slow
def test_plot_fit_writes_png(tmp_path):
    x = draw("weibull", 400, seed=9)
    rep = fit_latency(x, source="w.csv")
    out = plot_fit(rep, x, tmp_path / "sub" / "fit.png")
    assert out == tmp_path / "sub" / "fit.png"
    data = out.read_bytes()
    assert data[:8] == PNG_MAGIC and len(data) > 10_000
    assert [p.name for p in out.parent.iterdir()] == ["fit.png"]  # no temporary left behind
    plot_fit(rep, None, out)  # overwrites in place, samples taken from the report
    assert out.read_bytes()[:8] == PNG_MAGIC


@pytest.mark.slow
def test_run_calibrate_outputs(tmp_path):
    trace = tmp_path / "trace.csv"
    trace.write_bytes(DATA.read_bytes())
    buf = io.StringIO()
    rep = run_calibrate(trace, console=Console(file=buf, width=60))  # narrow: must not wrap YAML
    out = tmp_path / "trace_calibration"
    names = {
        "calibration_fit.png",
        "latency_block.yaml",
        "calibration.csv",
        "calibration_quantiles.csv",
        ".rarrl-des.json",  # the marker: a calibration folder this tool wrote (issue 30)
    }
    assert {p.name for p in out.iterdir()} == names
    assert set(rep.outputs) == {"plot", "block", "fits", "quantiles"}
    assert (out / "calibration_fit.png").read_bytes()[:8] == PNG_MAGIC
    assert rep.best == "lognormal"  # the trace was drawn from a lognormal
    block = yaml.safe_load((out / "latency_block.yaml").read_text())["latency"]
    assert block["dist"] == "lognormal"
    assert block["mean_s"] == pytest.approx(0.82, abs=0.02)
    assert block["p95_s"] == pytest.approx(1.34, abs=0.04)
    import pandas as pd

    fits = pd.read_csv(out / "calibration.csv")
    assert list(fits["dist"]) == list(FIT_DISTS)
    assert fits.loc[fits["best"], "dist"].item() == "lognormal"
    wide = io.StringIO()
    run_calibrate(trace, out_dir=tmp_path / "wide", console=Console(file=wide, width=200))
    text = wide.getvalue()
    for needle in (
        "lognormal",
        "gamma",
        "weibull",
        "best",
        "AIC",
        "BIC",
        "p99 err",
        "Quantiles",
        "latency:",
        "p95_s",
    ):
        assert needle in text
    # The block printed on the console is the file's text, unwrapped, ready to copy.
    printed = buf.getvalue().split("Paste under llm: in a scenario:\n", 1)[1].split("wrote ", 1)[0]
    assert printed == (out / "latency_block.yaml").read_text()

    custom = tmp_path / "custom"
    rep2 = run_calibrate(
        trace, out_dir=custom, dist="empirical", console=Console(file=io.StringIO())
    )
    block = yaml.safe_load((custom / "latency_block.yaml").read_text())["latency"]
    assert block["dist"] == "empirical" and Path(block["path"]) == trace
    assert rep2.best == rep.best

    with pytest.raises(UserError, match="unknown --dist"):
        run_calibrate(trace, dist="normal", console=Console(file=io.StringIO()))
    small = write(
        tmp_path, "latency_s\n" + "".join(f"{0.5 + i / 100}\n" for i in range(10)), "small.csv"
    )
    with pytest.raises(DataFileError, match=r"small\.csv: only 10 .*at least 20"):
        run_calibrate(small, console=Console(file=io.StringIO()))
