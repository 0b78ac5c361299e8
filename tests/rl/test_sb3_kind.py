"""``kind: sb3``: a saved Stable-Baselines3 model played inside ``rarrl-des run``.

A tiny MaskablePPO (and a plain PPO) trained for a few hundred steps on the adapter of
runtime_inspection: greedy play is ``model.predict(obs, action_masks=mask, deterministic=True)``
on the adapter's observations, a run plays the same episodes twice (greedy and sampled, the
sampled draws from the episode's stream, whatever torch's generator), a list of models pools
training seeds, a model of another observation is refused in one line, and without the extra
the kind is a one-line error (exit 2).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
import yaml

pytest.importorskip("sb3_contrib")

from sb3_contrib import MaskablePPO  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402

from rarrl_des.api import run_scenario  # noqa: E402
from rarrl_des.errors import CheckpointError  # noqa: E402
from rarrl_des.policies.learned import LearnedDecider  # noqa: E402
from rarrl_des.rl.env import make_env  # noqa: E402
from rarrl_des.rl.sb3_policy import load_sb3  # noqa: E402
from rarrl_des.scenario import load_scenario, scenario_from_dict  # noqa: E402
from rarrl_des.sim.rng import episode_seed_key, episode_seed_sequence  # noqa: E402
from rarrl_des.sim.world import World  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
INSPECTION = ROOT / "scenarios" / "runtime_inspection.yaml"
TINY = dict(n_steps=64, batch_size=64, n_epochs=2, policy_kwargs=dict(net_arch=[16]), verbose=0)


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> dict[str, Path]:
    """Two MaskablePPO seeds, a plain PPO and a MaskablePPO of another observation, saved."""
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("sb3")
    files = {}
    for name, algo, seed, variant in [("mask0", MaskablePPO, 0, "full"),
                                      ("mask1", MaskablePPO, 1, "full"),
                                      ("ppo", PPO, 0, "full"),
                                      ("other", MaskablePPO, 0, "no_history")]:
        env = make_env(INSPECTION, variant=variant, split="train", seed=seed)
        model = algo("MlpPolicy", env, seed=seed, device="cpu", **TINY)
        if name != "other":
            model.learn(128)
        files[name] = out / f"{name}.zip"
        model.save(files[name])
    return files


def _names() -> list[str]:
    return make_env(INSPECTION).feature_names


def test_greedy_is_model_predict_with_the_mask_on_the_adapters_observations(models):
    model = MaskablePPO.load(models["mask0"], device="cpu")
    policy = load_sb3(models["mask0"], _names())
    env = make_env(INSPECTION, split="test")
    compared = thinks = 0
    for e in range(4):
        obs, info = env.reset(options={"episode_seed": episode_seed_sequence("test", 0, e)})
        done = False
        while not done:
            mask = env.action_masks()
            want = int(model.predict(obs, action_masks=mask, deterministic=True)[0])
            assert policy.predict(obs, mask, deterministic=True) == want
            probs = policy.action_probs(obs, mask)
            assert probs[~mask].sum() == 0 and probs.sum() == pytest.approx(1.0)
            compared, thinks = compared + 1, thinks + (want != 0)
            obs, _, term, trunc, info = env.step(want)
            done = term or trunc
    assert compared > 10 and 0 < thinks < compared  # not a constant policy

    # the same decisions inside the world (DecisionContext.obs() is the adapter's observation)
    for e in range(4):
        env.reset(options={"episode_seed": episode_seed_sequence("test", 0, e)})
        ret, done = 0.0, False
        while not done:
            a = int(model.predict(env.agent.observation(), action_masks=env.action_masks(),
                                  deterministic=True)[0])
            _, r, term, trunc, info = env.step(a)
            ret, done = ret + r, term or trunc
        rec = World(env.cfg, episode_seed_key("test", 0, e), [LearnedDecider(policy, "m")]).run()[0]
        assert rec.return_ == pytest.approx(info["episode"]["return"])
        assert rec.ri == info["episode"]["ri"]


def test_a_plain_ppo_model_plays_its_likeliest_feasible_action(models):
    model = PPO.load(models["ppo"], device="cpu")
    policy = load_sb3(models["ppo"], _names())
    env = make_env(INSPECTION, split="test")
    obs, _ = env.reset(options={"episode_seed": episode_seed_sequence("test", 0, 0)})
    t, _ = model.policy.obs_to_tensor(obs)
    with torch.no_grad():
        raw = model.policy.get_distribution(t).distribution.probs.numpy()[0]
    mask = np.ones(7, dtype=bool)
    mask[int(np.argmax(raw))] = False  # the model's favourite made infeasible
    mask[0] = True
    probs = policy.action_probs(obs, mask)
    assert probs[~mask].sum() == 0
    assert probs == pytest.approx(np.where(mask, raw, 0) / raw[mask].sum())
    assert policy.predict(obs, mask) == int(np.argmax(np.where(mask, raw, -1)))


def _scenario(tmp_path: Path, policies: list[dict]) -> Path:
    d = load_scenario(INSPECTION).model_dump(mode="json")
    d["policies"] = [{"kind": "never"}, *policies]
    d["conditions"] = []
    d["evaluation"].update(seeds=1, episodes=6, reference="never", workers=1)
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return path


@pytest.mark.slow
def test_a_run_plays_sb3_models_reproducibly_greedy_and_sampled(models, tmp_path):
    path = _scenario(tmp_path, [
        {"kind": "sb3", "name": "greedy", "checkpoint": [str(models["mask0"]), str(models["mask1"])]},
        {"kind": "sb3", "name": "sampled", "checkpoint": str(models["mask0"]), "deterministic": False},
        {"kind": "sb3", "name": "ppo", "checkpoint": str(models["ppo"]), "train_seed": 5},
    ])
    scn = load_scenario(path)
    runs = []
    for torch_seed in (1, 2):  # sampled play must not read torch's generator
        torch.manual_seed(torch_seed)
        res = run_scenario(scn, tmp_path / f"run{torch_seed}", workers=1)
        runs.append(pd.read_parquet(res.out_dir / "episodes.parquet"))
    a, b = runs
    pd.testing.assert_frame_equal(a, b)
    seeds = a.groupby("policy")["train_seed"].unique().map(sorted).to_dict()
    assert seeds["greedy"] == [0, 1] and seeds["sampled"] == [0] and seeds["ppo"] == [5]
    assert (a.policy == "greedy").sum() == 12  # 6 episodes per training seed, pooled
    g0 = a[(a.policy == "greedy") & (a.train_seed == 0)].set_index("episode")
    s0 = a[a.policy == "sampled"].set_index("episode")
    assert not g0[["return_", "ri"]].equals(s0[["return_", "ri"]])  # sampling is in effect
    assert g0.ri.sum() > 0  # the tiny model thinks
    # greedy in the run = the model's own predict on the same episodes
    model = MaskablePPO.load(models["mask0"], device="cpu")
    env = make_env(INSPECTION, split="test")
    for e in range(6):
        obs, info = env.reset(options={"episode_seed": episode_seed_sequence("test", 0, e)})
        done = False
        while not done:
            a_ = int(model.predict(obs, action_masks=env.action_masks(), deterministic=True)[0])
            obs, _, term, trunc, info = env.step(a_)
            done = term or trunc
        assert g0.loc[e, "return_"] == pytest.approx(info["episode"]["return"])
    # a run's sampled sb3 episode replays exactly (rarrl-des trace), checked by the file's digest
    import json

    from rarrl_des.experiment.replay import replay_episode

    learned = json.loads((tmp_path / "run1" / "run.json").read_text())["learned"]
    assert all(r["sha256"] for r in learned)
    trace, _ = replay_episode(scn, "sampled", episode=3, learned=learned)
    assert trace.records[0].return_ == pytest.approx(s0.loc[3, "return_"])
    with pytest.raises(Exception, match="is gone"):
        replay_episode(scn, "sampled", learned=[dict(r, checkpoint=str(tmp_path / "no.zip"))
                                                for r in learned])


def test_a_model_of_another_observation_is_refused_naming_the_space(models):
    with pytest.raises(CheckpointError, match=r"observation space is Box\(0.0, 1.0, \(20,\)"):
        load_sb3(models["other"], _names())
    junk = models["other"].with_name("junk.zip")
    junk.write_text("not a zip")
    with pytest.raises(CheckpointError, match="not a saved Stable-Baselines3 model"):
        load_sb3(junk, _names())
    from stable_baselines3 import DQN

    dqn = junk.with_name("dqn.zip")
    DQN("MlpPolicy", make_env(INSPECTION), buffer_size=100, device="cpu").save(dqn)
    with pytest.raises(CheckpointError, match="plays MaskablePPO and PPO models; this one's "
                                              "policy comes from stable_baselines3.dqn"):
        load_sb3(dqn, _names())


def _cli(*args: str, block: bool = False) -> subprocess.CompletedProcess:
    """``rarrl-des`` in a subprocess; ``block``: as after the user install, without the extra."""
    pre = "sys.modules['sb3_contrib'] = None; sys.modules['stable_baselines3'] = None; " if block else ""
    code = (f"import sys; {pre}sys.argv = ['rarrl-des', *sys.argv[1:]]; "
            "from rarrl_des.cli import main; main()")
    env = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1"}
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          cwd=ROOT, env=env, timeout=300)


def _one_line_error(r: subprocess.CompletedProcess) -> str:
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr + r.stdout
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    while lines and lines[0].startswith("plan: "):  # the run's plan, said before any work
        lines = lines[1:]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    return lines[0]


@pytest.mark.slow
def test_cli_refuses_a_mismatched_model_and_the_kind_without_the_extra(models, tmp_path):
    bad = _scenario(tmp_path, [{"kind": "sb3", "checkpoint": str(models["other"])}])
    line = _one_line_error(_cli("run", str(bad), "--out", str(tmp_path / "r")))
    assert f"{bad}: policies[1].checkpoint (sb3)" in line and "observation space" in line
    good = _scenario(tmp_path, [{"kind": "sb3", "checkpoint": str(models["mask0"])}])
    line = _one_line_error(_cli("run", str(good), "--out", str(tmp_path / "r"), block=True))
    assert f"{good}: policies[1].checkpoint (sb3)" in line
    assert "pip install 'rarrl-des[sb3]'" in line
    assert not (tmp_path / "r").exists()


def test_schema_of_the_kind():
    base = load_scenario(INSPECTION).model_dump(mode="json")
    base["conditions"], base["evaluation"]["reference"] = [], "never"
    for bad, where in [({"kind": "sb3"}, "checkpoint"), ({"kind": "sb3", "checkpoint": []}, "checkpoint"),
                       ({"kind": "sb3", "checkpoint": "m.zip", "train_steps": 5}, "train_steps")]:
        d = dict(base, policies=[{"kind": "never"}, bad])
        with pytest.raises(Exception, match=where):
            scenario_from_dict(d)
    d = dict(base, policies=[{"kind": "never"}, {"kind": "sb3", "checkpoint": ["a.zip", "b.zip"]}])
    p = scenario_from_dict(d).policies[1]
    assert p.is_learned and p.checkpoint_files == ["a.zip", "b.zip"] and p.train_seeds == 2


# --- the reference learner (rl.sb3_reference) ---------------------------------------------


def test_the_reference_learners_our_settings_are_our_ppo_config():
    from rarrl_des.rl.ppo import PPOConfig
    from rarrl_des.rl.sb3_reference import algo_settings
    from rarrl_des.rl.spec import DEFAULT_PPO

    cfg = PPOConfig(**DEFAULT_PPO)
    assert algo_settings("sb3_defaults", 60_000) == (1, {})
    n_envs, kw = algo_settings("ours", 60_000)
    assert (n_envs, kw["n_steps"], kw["batch_size"], kw["n_epochs"], kw["ent_coef"]) == (
        cfg.num_envs, cfg.n_steps, cfg.minibatch_size, cfg.n_epochs, cfg.ent_coef)
    assert (kw["gamma"], kw["gae_lambda"], kw["clip_range"], kw["max_grad_norm"]) == (
        cfg.gamma, cfg.gae_lambda, cfg.clip, cfg.max_grad_norm)
    assert kw["policy_kwargs"]["net_arch"] == dict(pi=list(cfg.actor_hidden), vf=list(cfg.critic_hidden))
    assert kw["policy_kwargs"]["activation_fn"] is torch.nn.ReLU
    # the lr schedule is ours: SB3 asks at update u with progress_remaining 1 - u / N
    n = 60_000 // (cfg.num_envs * cfg.n_steps)
    lr = kw["learning_rate"]
    for u in (1, n // 2, n):
        assert lr(1 - u / n) == pytest.approx(cfg.lr * (1 - (1 - cfg.lr_floor) * (u - 1) / n))


@pytest.mark.slow
def test_the_reference_learner_trains_logs_its_curve_and_saves_a_playable_model(tmp_path):
    from rarrl_des.rl.sb3_reference import train_reference, validation_play
    from rarrl_des.scenario import world_config

    scn = load_scenario(INSPECTION)
    curve = train_reference(scn, "ours", 2048, 3, tmp_path, eval_every=1024, episodes=4)
    assert list(curve["global_step"]) == [0.0, 2048.0]  # before, and after the one update
    assert {"val_return", "val_tsr", "val_tokens", "val_thinks", "settings", "seed"} <= set(curve)
    assert pd.read_csv(tmp_path / "curve.csv")["val_return"].tolist() == pytest.approx(
        curve["val_return"].tolist())
    model = MaskablePPO.load(tmp_path / "model.zip", device="cpu")
    assert model.num_timesteps == 2048 and model.n_envs == 8 and model.ent_coef == 0.01
    again = validation_play(model, world_config(scn), scn.evaluation.base_seed, 4)
    assert again["val_return"] == pytest.approx(curve["val_return"].iloc[-1])
    assert load_sb3(tmp_path / "model.zip", _names()).maskable


def test_the_reference_scripts_scenario_pools_each_settings_seeds_beside_our_ppo(tmp_path):
    import argparse
    import importlib.util

    spec = importlib.util.spec_from_file_location("reference_sb3", ROOT / "benchmarks" / "reference_sb3.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    args = argparse.Namespace(keep=["never", "stage_rule"], settings=["sb3_defaults", "ours"],
                              seeds=[3, 4], steps=12_288, with_ours=True)
    scn = load_scenario(script.scenario_path("rarrl-des/Inspection-v0"))
    got = load_scenario(script.reference_scenario(scn, tmp_path, args))
    assert [p.kind for p in got.policies] == ["never", "stage_rule", "sb3", "sb3", "ppo"]
    for p, settings in zip(got.policies[2:4], args.settings, strict=True):
        assert p.train_seed == 3 and p.checkpoint_files == [
            str((tmp_path / settings / f"seed{k}" / "model.zip").resolve()) for k in (3, 4)]
    ours = got.policies[4]
    assert (ours.train_steps, ours.train_seed, ours.train_seeds) == (12_288, 3, 2)
    assert got.evaluation.reference == "never" and got.world_hash() == scn.world_hash()
