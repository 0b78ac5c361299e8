"""The headline questions about learning when to think, answered from run directories.

A run with learned policies trained with several seeds (``rarrl-des run ... --train-seeds 5``)
holds, in ``episodes.parquet``, every policy on the same test episodes (common random
numbers). The questions of docs/results-learning.md ("Headline questions") compare two cells
of such a run, *per training seed*, so that the training seeds are the units of the test:

- ``learned - baseline`` in one condition (does RARRL beat the tuned stage rule?);
- ``learned(a) - learned(b)`` in one condition, paired by training seed (greedy vs sampled);
- ``metric(cond2) - metric(cond1)`` of one policy (does it think less at 3x?);
- a difference of differences: a learned policy's change minus a baseline's change between
  two conditions (does it lose less under the shock than the rule does?).

Each comparison gives the per-seed differences, their mean and a one-sample t-test over the
seeds (two-sided; NaN below two seeds or with no spread). ``holm_family`` adjusts a family of
them together (Holm-Bonferroni). Pure functions of DataFrames: no simulation here.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import stats

from ..metrics import holm, mcnemar_exact

__all__ = ["Comparison", "cell_means", "condition_change", "difference_of_changes",
           "holm_family", "independent_difference", "inflation_curve", "policy_difference",
           "selected_points", "selection_family"]

KEY = ["seed", "episode", "robot"]


@dataclass
class Comparison:
    """One question: per-training-seed differences and a t-test over the seeds."""

    question: str
    diffs: list[float]
    p: float = math.nan
    p_holm: float = math.nan
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def mean(self) -> float:
        return float(np.mean(self.diffs)) if self.diffs else math.nan

    def row(self) -> dict[str, object]:
        return {"question": self.question, "mean_diff": self.mean,
                "per_seed": ", ".join(f"{d:+.3g}" for d in self.diffs),
                "n_train_seeds": len(self.diffs), "p": self.p, "p_holm": self.p_holm,
                **self.extra}


def _ttest(d: list[float]) -> float:
    a = np.asarray(d, dtype=float)
    if len(a) < 2 or np.ptp(a) == 0:
        return math.nan
    return float(stats.ttest_1samp(a, 0.0).pvalue)


def _cell(ep: pd.DataFrame, policy: str, condition: str) -> pd.DataFrame:
    g = ep[(ep["policy"] == policy) & (ep["condition"] == condition)]
    if g.empty:
        raise KeyError(f"no episodes of policy {policy!r} in condition {condition!r}")
    return g


def cell_means(ep: pd.DataFrame, policy: str, condition: str, metric: str) -> pd.Series:
    """``metric`` of one cell, averaged over the same test episodes, per training seed
    (index ``train_seed``; a baseline has the one seed ``-1``)."""
    return _cell(ep, policy, condition).groupby("train_seed")[metric].mean()


def _paired(a: pd.DataFrame, b: pd.DataFrame, metric: str) -> float:
    """Mean of ``a - b`` over the episodes both played."""
    x, y = a.set_index(KEY)[metric], b.set_index(KEY)[metric]
    common = x.index.intersection(y.index)
    return float(x.loc[common].astype(float).mean() - y.loc[common].astype(float).mean())


def _per_seed(ep_a: pd.DataFrame, ep_b: pd.DataFrame, metric: str) -> list[float]:
    """Paired differences per training seed; a side with one seed (a baseline) pairs with
    every seed of the other."""
    seeds_a, seeds_b = sorted(ep_a["train_seed"].unique()), sorted(ep_b["train_seed"].unique())
    seeds = seeds_a if len(seeds_a) >= len(seeds_b) else seeds_b
    out = []
    for ts in seeds:
        a = ep_a[ep_a["train_seed"] == (ts if len(seeds_a) > 1 else seeds_a[0])]
        b = ep_b[ep_b["train_seed"] == (ts if len(seeds_b) > 1 else seeds_b[0])]
        out.append(_paired(a, b, metric))
    return out


def _mcnemar_max(ep_a: pd.DataFrame, ep_b: pd.DataFrame) -> float:
    """The largest per-training-seed exact McNemar p of paired successes (every seed must
    differ for it to be small)."""
    ps = []
    for ts in sorted(ep_a["train_seed"].unique()):
        a = ep_a[ep_a["train_seed"] == ts].set_index(KEY)["success"].astype(bool)
        b = ep_b.drop_duplicates(KEY).set_index(KEY)["success"].astype(bool) \
            if ep_b["train_seed"].nunique() == 1 else \
            ep_b[ep_b["train_seed"] == ts].set_index(KEY)["success"].astype(bool)
        common = a.index.intersection(b.index)
        ps.append(mcnemar_exact(a.loc[common].to_numpy(), b.loc[common].to_numpy()))
    return float(max(ps)) if ps else math.nan


def policy_difference(ep: pd.DataFrame, a: str, b: str, condition: str,
                      metric: str = "success", question: str = "") -> Comparison:
    """``a - b`` in one condition, per training seed (``b`` may be a baseline). Where the
    seeds do not differ at all (every seed learned the same policy), a t-test over them is
    undefined: for successes the test is then the exact McNemar test of each seed's paired
    episodes, and ``p`` the largest of them (``extra['test']`` says which)."""
    ca, cb = _cell(ep, a, condition), _cell(ep, b, condition)
    d = _per_seed(ca, cb, metric)
    p, test = _ttest(d), "t over training seeds"
    if math.isnan(p) and metric == "success" and len(d) > 1:
        p, test = _mcnemar_max(ca, cb), "McNemar, largest over seeds"
    return Comparison(question or f"{a} - {b}, {metric}, {condition}", d, p,
                      extra={"test": test})


def independent_difference(ep: pd.DataFrame, a: str, b: str, condition: str,
                           metric: str = "success", question: str = "") -> Comparison:
    """``a - b`` of two learned policies trained independently (training seed ``i`` of one has
    nothing to do with seed ``i`` of the other): Welch's t-test over their per-seed means;
    ``diffs`` are the per-seed means of ``a`` minus the mean of ``b``."""
    xa = cell_means(ep, a, condition, metric).to_numpy(dtype=float)
    xb = cell_means(ep, b, condition, metric).to_numpy(dtype=float)
    p = math.nan
    if min(len(xa), len(xb)) > 1 and (np.ptp(xa) > 0 or np.ptp(xb) > 0):
        with warnings.catch_warnings():  # one constant side is fine for Welch's test
            warnings.simplefilter("ignore", RuntimeWarning)
            p = float(stats.ttest_ind(xa, xb, equal_var=False).pvalue)
    return Comparison(question or f"{a} - {b} (independent trainings), {metric}, {condition}",
                      list(xa - xb.mean()), p)


def condition_change(ep: pd.DataFrame, policy: str, cond1: str, cond2: str,
                     metric: str = "ri", question: str = "") -> Comparison:
    """``metric(cond2) - metric(cond1)`` of one policy on the same episodes, per seed."""
    d = _per_seed(_cell(ep, policy, cond2), _cell(ep, policy, cond1), metric)
    return Comparison(question or f"{policy}: {metric} {cond2} - {cond1}", d, _ttest(d))


def difference_of_changes(ep: pd.DataFrame, learned: str, baseline: str, cond1: str,
                          cond2: str, metric: str = "success",
                          question: str = "") -> Comparison:
    """``[learned(cond2) - learned(cond1)] - [baseline(cond2) - baseline(cond1)]`` per seed:
    positive when the learned policy loses less (or gains more) than the baseline."""
    ch_l = _per_seed(_cell(ep, learned, cond2), _cell(ep, learned, cond1), metric)
    (ch_b,) = _per_seed(_cell(ep, baseline, cond2), _cell(ep, baseline, cond1), metric)
    d = [x - ch_b for x in ch_l]
    return Comparison(question or f"{learned} - {baseline}: change of {metric}, "
                      f"{cond2} - {cond1}", d, _ttest(d),
                      extra={"baseline_change": ch_b})


def holm_family(comparisons: list[Comparison]) -> pd.DataFrame:
    """Holm-adjust the family's p-values in place; one row per comparison."""
    for c, p in zip(comparisons, holm([c.p for c in comparisons]), strict=True):
        c.p_holm = p
    return pd.DataFrame([c.row() for c in comparisons])


# --- the family of docs/results-learning.md ("Headline questions") --------------------------

#: Run directories the family reads (``analysis/headline.py`` names each one).
RUNS = ("delivery", "delivery_sampled", "delivery_rand", "delivery_retuned", "shock",
        "inspection", "inspection_retuned")


def merged_episodes(frames: dict[str, pd.DataFrame]) -> dict[str, pd.DataFrame]:
    """One table per world: the delivery runs (nominal-trained, sampled, randomised training,
    the rule retuned at 3x) share their test episodes, and so do the inspection runs; a
    retuned rule is renamed ``stage_rule_retuned``. Policies already present are not added
    twice (a second run's copy of a cached policy must equal the first: checked)."""
    def combine(base: str, extra: list[str]) -> pd.DataFrame | None:
        if base not in frames:
            return None
        out = frames[base]
        for name in extra:
            if name not in frames:
                continue
            e = frames[name]
            if name.endswith("_retuned"):
                e = e.assign(policy=e["policy"].where(e["policy"] != "stage_rule",
                                                      "stage_rule_retuned"))
            have = set(out["policy"])
            for pol in dict.fromkeys(e["policy"]):
                if pol in have and pol != "always":
                    _check_same(out, e, pol, name)
            out = pd.concat([out, e[~e["policy"].isin(have)]], ignore_index=True)
        return out

    merged = {"delivery": combine("delivery", ["delivery_sampled", "delivery_rand",
                                               "delivery_retuned"]),
              "shock": frames.get("shock"),
              "inspection": combine("inspection", ["inspection_retuned"])}
    return {k: v for k, v in merged.items() if v is not None}


def _check_same(a: pd.DataFrame, b: pd.DataFrame, policy: str, name: str) -> None:
    cols = ["condition", "train_seed", *KEY, "success", "tokens"]
    x = a[a["policy"] == policy][cols].sort_values(cols[:5]).reset_index(drop=True)
    y = b[b["policy"] == policy][cols].sort_values(cols[:5]).reset_index(drop=True)
    common = x.merge(y, on=cols[:5], suffixes=("", "_b"))
    if not (common["success"].eq(common["success_b"]).all()
            and common["tokens"].eq(common["tokens_b"]).all()):
        raise ValueError(f"{name}: policy {policy!r} differs from the first run's on the same "
                         "episodes (not the same checkpoint?)")


def _has(ep: pd.DataFrame, *policies: str) -> bool:
    return set(policies) <= set(ep["policy"])


def _runtime(ep: pd.DataFrame, task: str, sampled_in: tuple[str, ...]) -> list[Comparison]:
    """RARRL against the stage rule (tuned at 1x, and retuned at 3x if present), its RI at 3x,
    and sampled against greedy in the conditions ``sampled_in``."""
    q = [policy_difference(ep, "ppo", "stage_rule", cond,
                           question=f"{task} {cond}: RARRL - stage rule, TSR")
         for cond in ("nominal", "slow_3x")]
    q.append(condition_change(ep, "ppo", "nominal", "slow_3x", "ri",
                              question=f"{task}: RARRL RI slow_3x - nominal"))
    if _has(ep, "stage_rule_retuned"):
        q.append(policy_difference(ep, "ppo", "stage_rule_retuned", "slow_3x",
                                   question=f"{task} slow_3x: RARRL - stage rule retuned at 3x, TSR"))
    if _has(ep, "ppo_sampled"):
        q += [policy_difference(ep, "ppo_sampled", "ppo", cond,
                                question=f"{task} {cond}: sampled - greedy RARRL, TSR")
              for cond in sampled_in]
    return q


def _delivery(ep: pd.DataFrame) -> list[Comparison]:
    q = _runtime(ep, "delivery", ("nominal", "slow_3x"))
    if _has(ep, "ppo_rand"):
        q += [policy_difference(ep, "ppo_rand", "stage_rule", cond,
                                question=f"delivery {cond}: RARRL trained at 1-3x - stage rule, TSR")
              for cond in ("nominal", "slow_3x")]
        q.append(condition_change(ep, "ppo_rand", "nominal", "slow_3x", "ri",
                                  question="delivery: RARRL trained at 1-3x, RI slow_3x - nominal"))
        q.append(independent_difference(ep, "ppo_rand", "ppo", "slow_3x",
                                        question="delivery slow_3x: trained at 1-3x - trained at 1x, TSR"))
    return q


def _shock(ep: pd.DataFrame) -> list[Comparison]:
    q = [policy_difference(ep, "ppo", b, "shock", question=f"shock: RARRL - {b}, TSR")
         for b in ("heuristic", "stage_rule")]
    q += [difference_of_changes(ep, "ppo", b, "no_shock", "shock",
                                question=f"shock: RARRL's TSR change - {b}'s") for b in
          ("heuristic", "stage_rule")]
    q.append(condition_change(ep, "ppo", "sham_shock", "shock", "ri_after_shock",
                              question="shock: RARRL THINKs after the shock time, shock - sham"))
    if _has(ep, "ppo_sampled"):
        q.append(policy_difference(ep, "ppo_sampled", "ppo", "no_shock",
                                   question="shock world, no shock: sampled - greedy RARRL, TSR"))
    return q


def _inspection(ep: pd.DataFrame) -> list[Comparison]:
    return _runtime(ep, "inspection", ("nominal",))


def inflation_curve(ep: pd.DataFrame) -> pd.DataFrame:
    """TSR, THINKs and deadline misses (means and SEs over episodes, training seeds pooled)
    per policy and ``inflation`` (a column the caller adds from the run's conditions)."""
    g = ep.assign(deadline=ep["deadline_hit"].astype(float), tsr=ep["success"].astype(float))
    rows = []
    for (pol, x), sub in g.groupby(["policy", "inflation"], sort=False):
        row = {"policy": pol, "inflation": x}
        for m in ("tsr", "ri", "deadline"):
            row[m] = float(sub[m].mean())
            row[f"{m}_se"] = float(sub[m].std(ddof=1) / math.sqrt(len(sub))) if len(sub) > 1 else 0.0
        rows.append(row)
    return pd.DataFrame(rows)


def family(worlds: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """Every headline question the given worlds can answer, Holm-adjusted together."""
    build = {"delivery": _delivery, "shock": _shock, "inspection": _inspection}
    qs = [c for name, ep in worlds.items() for c in build[name](ep)]
    return holm_family(qs)


def selection_family(ep: pd.DataFrame, best: str, last: str, baseline: str) -> pd.DataFrame:
    """Best-validation weights against the last ones of the same trainings (paired by training
    seed, on the same test episodes) in TSR, tokens and return, and each against ``baseline``
    in TSR, in every condition of the run; Holm-adjusted together."""
    qs = []
    for cond in ep["condition"].unique():
        qs += [policy_difference(ep, best, last, cond, m,
                                 question=f"{cond}: {best} - {last}, {label}")
               for m, label in (("success", "TSR"), ("tokens", "tokens"), ("return_", "return"))]
        qs += [policy_difference(ep, pol, baseline, cond,
                                 question=f"{cond}: {pol} - {baseline}, TSR")
               for pol in (last, best)]
    return holm_family(qs)


def selected_points(logs: dict[int, pd.DataFrame]) -> pd.DataFrame:
    """Per training seed (``logs``: its ``train_log.csv``), the selected row (best validation
    return) against the last one: step, validation return, TSR and tokens of each."""
    rows = []
    for ts, log in sorted(logs.items()):
        sel = log[log["selected"].astype(str).str.lower() == "true"].iloc[0]
        end = log.iloc[-1]
        rows.append({"train_seed": ts, "best_step": int(sel["global_step"]),
                     "last_step": int(end["global_step"]),
                     **{f"{k}_{m}": float(r[f"val_{m}"]) for k, r in (("best", sel), ("last", end))
                        for m in ("return", "tsr", "tokens")},
                     "last_train_tsr": float(end["tsr"]), "last_train_tokens": float(end["tokens_mean"])})
    return pd.DataFrame(rows)

