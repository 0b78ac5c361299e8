"""Checkpoints: round trip, atomic writes, mismatches, corrupt files, and refused pickles."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
import torch

from rarrl_des.errors import CheckpointError, UserError
from rarrl_des.rl import checkpoint as ckpt
from rarrl_des.rl.checkpoint import (
    CheckpointMeta,
    checkpoint_paths,
    load_checkpoint,
    read_checkpoint_meta,
    save_checkpoint,
)
from rarrl_des.rl.networks import HistorySpec, OrchestrationPolicy

OBS_DIM = 9
FEATURES = [f"f{i}" for i in range(OBS_DIM)]
HIST = HistorySpec(offset=3, k=2, pair_dim=2)


def make_policy(encoder: str = "gru") -> OrchestrationPolicy:
    torch.manual_seed(0)
    p = OrchestrationPolicy(
        OBS_DIM,
        history=HIST,
        encoder=encoder,
        actor_hidden=(32, 32),
        critic_hidden=(16,),
        gru_hidden=8,
    )
    with torch.no_grad():
        for prm in p.parameters():
            prm.add_(torch.randn_like(prm) * 0.1)  # not just the initialisation
    return p


def save(tmp_path, policy=None, **meta_fields):
    policy = policy or make_policy()
    fields = dict(
        obs_features=FEATURES,
        policy_kind="ppo",
        scenario_hash="abc123",
        training_steps=4096,
        seed=3,
    )
    fields.update(meta_fields)
    meta = CheckpointMeta.for_policy(policy, **fields)
    return policy, save_checkpoint(tmp_path / "ckpt", policy, meta)


@pytest.mark.parametrize("encoder", ["pool", "gru", "flat"])
def test_round_trip_gives_identical_outputs(tmp_path, encoder):
    policy, (pt, js) = save(tmp_path, make_policy(encoder), ppo_config={"lr": 3e-4})
    assert pt == tmp_path / "ckpt" / "policy.pt" and js == tmp_path / "ckpt" / "policy.json"
    loaded, meta = load_checkpoint(
        tmp_path / "ckpt",
        expected_obs_dim=OBS_DIM,
        expected_scenario_hash="abc123",
        expected_obs_features=FEATURES,
        expected_history=(3, 2, 2),
    )
    assert not loaded.training and loaded.config == policy.config
    obs = torch.randn(64, OBS_DIM)
    mask = torch.rand(64, 7) < 0.6
    mask[:, 0] = True
    with torch.no_grad():
        assert torch.equal(loaded.joint_logits(obs, mask), policy.joint_logits(obs, mask))
        assert torch.equal(loaded.value(obs), policy.value(obs))
    assert meta.obs_features == FEATURES and meta.scenario_hash == "abc123"
    assert meta.training_steps == 4096 and meta.seed == 3 and meta.ppo_config == {"lr": 3e-4}
    assert meta.action_n == 7 and meta.action_names[0] == "ACT"
    assert set(meta.versions) == {"python", "torch", "numpy", "rarrl_des"} and meta.created_at
    assert meta.weights_sha256 and len(meta.weights_sha256) == 64
    assert json.loads(js.read_text())["history"] == {"offset": 3, "k": 2, "pair_dim": 2}
    # the same files through the .pt / .json paths
    assert load_checkpoint(pt)[1] == meta and read_checkpoint_meta(js) == meta


def test_paths():
    pair = (Path("runs/a/model.pt"), Path("runs/a/model.json"))
    assert checkpoint_paths("runs/a/model.pt") == pair == checkpoint_paths("runs/a/model.json")
    assert checkpoint_paths("runs/a") == (Path("runs/a/policy.pt"), Path("runs/a/policy.json"))


def test_writes_are_atomic(tmp_path, monkeypatch):
    _, (pt, js) = save(tmp_path)
    before = pt.read_bytes(), js.read_text()

    def failing_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(ckpt.os, "replace", failing_replace)
    with pytest.raises(OSError):
        save(tmp_path, training_steps=99)
    assert (pt.read_bytes(), js.read_text()) == before  # the old checkpoint is intact
    assert sorted(p.name for p in pt.parent.iterdir()) == ["policy.json", "policy.pt"]  # no temps


def test_meta_must_describe_the_policy(tmp_path):
    meta = CheckpointMeta.for_policy(make_policy("pool"))
    with pytest.raises(ValueError):
        save_checkpoint(tmp_path, make_policy("gru"), meta)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        (dict(expected_obs_dim=12), "observations of 9 features"),
        (dict(expected_scenario_hash="zzz"), "scenario hash abc123"),
        (dict(expected_obs_features=FEATURES[:4] + ["other"] + FEATURES[5:]), "feature 4"),
        (dict(expected_history=HistorySpec(3, 3, 2)), "history layout"),
    ],
)
def test_spec_mismatch_is_a_clear_error(tmp_path, kwargs, words):
    save(tmp_path)
    with pytest.raises(CheckpointError, match=words) as e:
        load_checkpoint(tmp_path / "ckpt", **kwargs)
    msg = str(e.value)
    assert "\n" not in msg and "policy.pt" in msg
    assert isinstance(e.value, UserError) and e.value.exit_code == 2


def test_missing_files(tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "nothing")
    save(tmp_path)
    (tmp_path / "ckpt" / "policy.json").unlink()
    with pytest.raises(CheckpointError, match="policy.json: file not found"):
        load_checkpoint(tmp_path / "ckpt")


def test_truncated_or_garbage_weights(tmp_path):
    _, (pt, js) = save(tmp_path)
    data = pt.read_bytes()
    pt.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="SHA-256"):
        load_checkpoint(pt)
    # without a recorded hash, torch.load itself must fail cleanly
    meta = json.loads(js.read_text())
    meta["weights_sha256"] = None
    js.write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="not a readable weights-only state_dict") as e:
        load_checkpoint(pt)
    assert "\n" not in str(e.value)
    pt.write_bytes(b"\x00garbage" * 100)
    with pytest.raises(CheckpointError, match="not a readable"):
        load_checkpoint(pt)


def test_weights_that_do_not_fit_the_sidecar(tmp_path):
    _, (pt, js) = save(tmp_path)
    other = make_policy("pool")  # no GRU: missing keys
    meta = json.loads(js.read_text())
    meta["weights_sha256"] = None
    js.write_text(json.dumps(meta))
    torch.save(other.state_dict(), pt)
    with pytest.raises(CheckpointError, match="do not fit the network"):
        load_checkpoint(pt)
    torch.save([1, 2, 3], pt)
    with pytest.raises(CheckpointError, match="state_dict"):
        load_checkpoint(pt)


@pytest.mark.parametrize(
    "edit, words",
    [
        (lambda m: m.pop("network"), "network"),
        (lambda m: m.update(obs_dim="nine"), "obs_dim"),
        (lambda m: m.update(unknown_field=1), "unknown_field"),
        (lambda m: m.update(obs_features=["a"]), "obs_features"),
        (lambda m: m.update(format_version=99), "format_version 99"),
        (lambda m: m.update(action_n=5, action_names=["a"] * 5), "actions"),
    ],
)
def test_invalid_sidecar(tmp_path, edit, words):
    _, (pt, js) = save(tmp_path)
    meta = json.loads(js.read_text())
    edit(meta)
    js.write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match=words) as e:
        load_checkpoint(pt)
    assert "\n" not in str(e.value) and "policy." in str(e.value)


def test_sidecar_that_is_not_json(tmp_path):
    _, (pt, js) = save(tmp_path)
    js.write_text("{not json")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        load_checkpoint(pt)


class _Payload:
    """Unpickling this creates ``marker`` (by calling ``open(marker, "w")``)."""

    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_a_pickle_that_carries_code_is_refused_and_never_run(tmp_path):
    _, (pt, js) = save(tmp_path)
    marker = tmp_path / "payload_ran"
    evil = make_policy().state_dict()
    evil["actor.0.weight"] = _Payload(str(marker))
    torch.save(evil, pt)
    meta = json.loads(js.read_text())
    meta["weights_sha256"] = hashlib.sha256(pt.read_bytes()).hexdigest()
    js.write_text(json.dumps(meta))  # the sidecar vouches for the file: only weights_only helps
    with pytest.raises(CheckpointError, match="not a readable weights-only state_dict"):
        load_checkpoint(pt)
    assert not marker.exists()
    # The file is a working exploit: an unrestricted unpickler does run it.
    probe = tmp_path / "payload_ran_unsafe"
    evil["actor.0.weight"] = _Payload(str(probe))
    unsafe = tmp_path / "unsafe.pt"
    torch.save(evil, unsafe)
    torch.load(unsafe, weights_only=False)
    assert probe.exists()
