"""Golden outputs: every shipped scenario's summary, byte for byte.

Each shipped scenario runs small (1 test seed x 30 episodes, tuning on 1 validation seed x 20
episodes) with its own baselines and conditions; the summary CSV must equal the committed
file in ``tests/golden/``. Any change of the model's behaviour (or of the statistics) fails
here first. A deliberate change regenerates the files:

    RARRL_DES_REGEN_GOLDEN=1 python -m pytest tests/test_golden.py

and says in its commit message why the numbers moved.

Learned policies depend on floating-point kernels that differ between CPU kinds, so their
golden hashes (``golden/learned.json``) are compared only on the CPU model that wrote them.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
from pathlib import Path

import pytest
from conftest import SCENARIOS

from rarrl_des.experiment import run_scenario
from rarrl_des.scenario import LEARNED_KINDS, load_scenario, scenario_from_dict

GOLDEN = Path(__file__).resolve().parent / "golden"
REGEN = os.environ.get("RARRL_DES_REGEN_GOLDEN") == "1"
SHIPPED = sorted(SCENARIOS.glob("*.yaml")) + sorted((SCENARIOS / "studies").glob("*.yaml"))
SIZE = {"seeds": 1, "episodes": 30, "validation_seeds": 1, "validation_episodes": 20}
LEARNED = LEARNED_KINDS


def _small(path: Path, keep_learned: bool = False, train_steps: int = 6144):
    """The shipped scenario at golden size; learned policies dropped (or trained briefly)."""
    scn = load_scenario(path)
    d = scn.model_dump(mode="json")
    pols = []
    for p in d["policies"]:
        if p["kind"] in LEARNED:
            if not keep_learned:
                continue
            p["train_steps"] = train_steps
        pols.append(p)
    d["policies"] = pols
    labels = [p.get("name") or p["kind"] for p in pols]
    if d["evaluation"].get("reference") not in labels:
        d["evaluation"]["reference"] = None
    d["evaluation"].update(SIZE)
    d["evaluation"]["workers"] = 1
    return scenario_from_dict(d, source=path)


def _compare(name: str, text: str) -> None:
    path = GOLDEN / name
    if REGEN:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        return
    assert path.exists(), f"no golden file {path}: regenerate with RARRL_DES_REGEN_GOLDEN=1"
    assert text == path.read_text(), f"{name} differs from the golden file"


#: Shipped scenarios whose small run takes over ~5 s (four robots): in the slow set.
SLOW_GOLDEN = {"fleet_contention"}


@pytest.mark.parametrize("path", [pytest.param(p, id=p.stem, marks=[pytest.mark.slow]
                                               if p.stem in SLOW_GOLDEN else [])
                                  for p in SHIPPED])
def test_shipped_scenario_summary_matches_golden(path):
    res = run_scenario(_small(path))
    _compare(f"summaries/{path.stem}.csv", res.summary.to_csv(index=False))


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:  # pragma: no cover
        pass
    return platform.processor() or platform.machine()


def _state_hash(path: Path) -> str:
    import torch

    sd = torch.load(path, weights_only=True)
    h = hashlib.sha256()
    for k in sorted(sd):
        h.update(k.encode())
        h.update(sd[k].detach().cpu().numpy().tobytes())
    return h.hexdigest()[:16]


@pytest.mark.slow
def test_learned_policies_match_golden_on_the_cpu_that_wrote_them(tmp_path, monkeypatch):
    """Trained weights (state_dict hashes) and the learned rows of a small run."""
    from rarrl_des.rl.train import cached_checkpoint, spec_for

    monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path / "cache"))
    golden = GOLDEN / "learned.json"
    if not REGEN:
        recorded = json.loads(golden.read_text())
        if recorded["cpu"] != _cpu_model():
            pytest.skip(f"learned golden written on {recorded['cpu']!r}, this is {_cpu_model()!r}")
    out = {"cpu": _cpu_model(), "scenarios": {}}
    for stem in ("runtime_delivery", "budget_shock"):
        scn = _small(SCENARIOS / f"{stem}.yaml", keep_learned=True)
        res = run_scenario(scn)
        learned = [p for p in scn.policies if p.is_learned]
        out["scenarios"][stem] = {
            "weights": {p.label: _state_hash(cached_checkpoint(scn, spec_for(p, scn)))
                        for p in learned},
            "summary": res.summary[res.summary["policy"].isin([p.label for p in learned])]
            .to_csv(index=False),
        }
    if REGEN:
        golden.write_text(json.dumps(out, indent=1) + "\n")
        return
    assert out == recorded
