"""Fleet PPO with parameter sharing (rarrl_des.rl.fleet): per-robot credit, batched decisions,
determinism, the one-robot reduction to PPOTrainer, learning, and the train_policy dispatch."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rarrl_des.policies.baselines import NeverDecider
from rarrl_des.policies.learned import LearnedDecider
from rarrl_des.rl import fleet as fleet_mod
from rarrl_des.rl.env import make_env
from rarrl_des.rl.fleet import FleetPPOTrainer
from rarrl_des.rl.fleet_batch import fleet_gae
from rarrl_des.rl.ppo import DIAGNOSTICS, PPOConfig, compute_gae
from rarrl_des.rl.trainer import PPOTrainer
from rarrl_des.scenario import scenario_from_dict, world_config
from rarrl_des.sim.actions import ACTION_NAMES
from rarrl_des.sim.rng import episode_seed_sequence
from rarrl_des.sim.world import World

SMALL = dict(actor_hidden=(64, 64), critic_hidden=(64, 64))


def fleet_scenario(robots: int = 3, concurrency: int = 1, **extra):
    data = {
        "task": {"kind": "delivery", "horizon": 50, "deadline_s": 30},
        "budget": {"tokens": 8000},
        "llm": {"concurrency": concurrency},
        "fleet": {"robots": robots},
        "reward": {"lam_tokens": 0.5, "t_ref_s": 30.0},
        "policies": [{"kind": "never"}],
        **extra,
    }
    return scenario_from_dict(data)


def config(**kw) -> PPOConfig:
    base = dict(total_steps=256, num_envs=2, n_steps=64, n_epochs=2, minibatch_size=64, seed=0,
                **SMALL)
    base.update(kw)
    return PPOConfig(**base)


def params(policy: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in policy.state_dict().values()]


# -- per-robot GAE ------------------------------------------------------------------------------


def test_fleet_gae_by_hand_two_interleaved_robots():
    # Robot 0 decides at batch positions 0, 2, 3; robot 1 at 1, 4. Robot 1 terminates at its
    # second step; robot 0 is cut mid-episode and bootstrapped with last_values[0] = 10.
    robot = np.array([0, 1, 0, 0, 1])
    rewards = np.array([1.0, 100.0, 2.0, 3.0, 200.0])
    values = np.array([0.5, 50.0, 0.25, 0.125, 25.0])
    term = np.array([False, False, False, False, True])
    trunc = np.zeros(5, dtype=bool)
    final = np.zeros(5)
    last = np.array([10.0, 999.0])  # robot 1's is ignored: its last step terminated
    g, lam = 0.5, 1.0
    adv, ret = fleet_gae(robot, rewards, values, term, trunc, final, last, g, lam)
    # lambda = 1: returns are discounted sums of each robot's OWN rewards (+ bootstrap).
    r0 = [1 + g * 2 + g**2 * 3 + g**3 * 10, 2 + g * 3 + g**2 * 10, 3 + g * 10]
    r1 = [100 + g * 200, 200]
    np.testing.assert_allclose(ret[[0, 2, 3]], r0)
    np.testing.assert_allclose(ret[[1, 4]], r1)
    np.testing.assert_allclose(adv, ret - values)
    # lambda = 0: one-step TD errors, each with the robot's own next value.
    adv0, _ = fleet_gae(robot, rewards, values, term, trunc, final, last, g, 0.0)
    np.testing.assert_allclose(adv0, [1 + g * 0.25 - 0.5, 100 + g * 25 - 50, 2 + g * 0.125 - 0.25,
                                      3 + g * 10 - 0.125, 200 - 25])
    # per-second discounting: gamma ** dt per transition
    dts = np.array([1.0, 2.0, 3.0, 1.0, 1.0])
    gam = 0.9 ** dts
    adv_s, _ = fleet_gae(robot, rewards, values, term, trunc, final, last, gam, 0.0)
    assert adv_s[2] == pytest.approx(2 + 0.9**3 * 0.125 - 0.25)
    assert adv_s[1] == pytest.approx(100 + 0.9**2 * 25 - 50)
    # truncation: bootstrapped with the final value, and the recursion stops there
    trunc2 = np.array([False, False, True, False, False])
    final2 = np.array([0.0, 0.0, 7.0, 0.0, 0.0])
    adv_t, _ = fleet_gae(robot, rewards, values, term, trunc2, final2, last, g, 1.0)
    assert adv_t[2] == pytest.approx(2 + g * 7 - 0.25)
    assert adv_t[0] == pytest.approx(1 + g * 2 + g**2 * 7 - 0.5)


@pytest.fixture
def recorded_drivers(monkeypatch):
    """Every world the trainer builds, as (world index, driver), in creation order."""
    made: list = []
    orig = fleet_mod._FleetWorld.reset

    def reset(self):
        orig(self)
        made.append((self.index, self.driver))

    monkeypatch.setattr(fleet_mod._FleetWorld, "reset", reset)
    return made


def test_each_robots_rewards_go_to_its_own_decisions(recorded_drivers):
    wc = world_config(fleet_scenario(robots=3))
    tr = FleetPPOTrainer(wc, config(num_envs=2, n_steps=41), record_steps=True)
    batches = []
    for _ in range(3):
        tr.collect_rollout()
        tr.compute_advantages()
        batches.append(tr.batch)
    assert tr.robots == 3
    seen_open = False
    for g in range(2 * 3):
        w, r = divmod(g, 3)
        steps, ends = [], []  # the robot's steps over its episodes, and where episodes ended
        for i, drv in recorded_drivers:
            if i == w:
                agent = drv.agents[r]
                steps += agent.steps
                if agent.finished.triggered:
                    ends.append(len(steps) - 1)
        got_r = np.concatenate([b.rewards[b.robot == g] for b in batches])
        got_a = np.concatenate([b.actions[b.robot == g] for b in batches])
        got_end = np.concatenate([(b.terminated | b.truncated)[b.robot == g] for b in batches])
        assert len(got_r) >= 5
        # the robot's completed transitions are exactly its first steps, in order
        np.testing.assert_allclose(got_r, [s.reward for s in steps[: len(got_r)]], rtol=1e-6)
        assert [ACTION_NAMES[a] for a in got_a] == [s.action for s in steps[: len(got_a)]]
        assert list(np.flatnonzero(got_end)) == [k for k in ends if k < len(got_r)]
        assert len(steps) == len(got_r)  # (a step is recorded when it completes)
        seen_open |= tr.worlds[w].slots[r].open is not None
        # and its advantages are GAE over its own transitions alone
        b = batches[0]
        idx = np.flatnonzero(b.robot == g)
        adv, _ = compute_gae(b.rewards[idx, None], b.values[idx, None], b.last_values[g : g + 1],
                             b.terminated[idx, None], b.truncated[idx, None],
                             b.final_values[idx, None], tr.config.gamma, tr.config.gae_lambda)
        np.testing.assert_allclose(b.advantages[idx], adv[:, 0].astype(np.float32), rtol=1e-6)
    assert seen_open  # some robot was in the middle of a step at the last cut
    # every completed transition was counted once, the quota per world is met
    assert all(len(b) >= 2 * 40 for b in batches)
    assert tr.global_step == sum(len(b) for b in batches)


def test_a_mixture_of_worlds_keeps_every_robot_apart():
    two, three = world_config(fleet_scenario(robots=2)), world_config(fleet_scenario(robots=3))
    tr = FleetPPOTrainer([two, three], config(num_envs=3, n_steps=32, minibatch_size=32))
    assert [w.R for w in tr.worlds] == [2, 3, 2] and [w.offset for w in tr.worlds] == [0, 2, 5]
    tr.collect_rollout()
    tr.compute_advantages()
    b = tr.batch
    assert len(b.last_values) == 7 and set(np.unique(b.robot)) == set(range(7))
    with pytest.raises(ValueError, match="same observation features"):
        FleetPPOTrainer([two, world_config(fleet_scenario(observation={"include_latency": True}))],
                        config())


# -- batched decisions --------------------------------------------------------------------------


def _rollouts(wc, cfg, batched: bool, n: int = 2):
    tr = FleetPPOTrainer(wc, cfg, batch_decisions=batched)
    out = []
    for _ in range(n):
        tr.collect_rollout()
        out.append(tr.batch)
    return tr, out


@pytest.mark.parametrize("robots,deterministic", [(8, False), (16, True)])
def test_batched_decisions_equal_sequential_ones(robots, deterministic, monkeypatch):
    # All robots start at the same instant (and meet again at the endpoint). A wave holds the
    # waiting robots of every world: the batched trainer answers it with one forward, the
    # reference with one forward per decision, in the same order (the same sampling noise).
    wc = world_config(fleet_scenario(robots=robots, concurrency=2))
    cfg = config(num_envs=3, n_steps=3 * robots, minibatch_size=32)
    if deterministic:  # no Gumbel noise: the mode of the masked joint
        monkeypatch.setattr(fleet_mod.RolloutSampler, "noise", lambda self, shape: np.zeros(shape))
    ta, ba = _rollouts(wc, cfg, True)
    tb, bb = _rollouts(wc, cfg, False)
    assert ta.forwards < ta.decisions and tb.forwards == tb.decisions
    assert ta.decisions == tb.decisions
    for x, y in zip(ba, bb, strict=True):
        for k in ("robot", "actions", "obs", "masks", "rewards", "dts", "terminated", "truncated"):
            np.testing.assert_array_equal(getattr(x, k), getattr(y, k), err_msg=k)
        np.testing.assert_allclose(x.logp, y.logp, atol=1e-5)
        np.testing.assert_allclose(x.values, y.values, atol=1e-5)
        np.testing.assert_allclose(x.last_values, y.last_values, atol=1e-5)


# -- determinism and the one-robot reduction ----------------------------------------------------


def test_same_seed_gives_identical_training():
    wc = world_config(fleet_scenario(robots=3))
    runs = []
    for seed in (4, 4, 5):
        diags = []
        tr = FleetPPOTrainer(wc, config(seed=seed, constrained=True, cost_limit=0.5), callback=diags.append)
        runs.append((params(tr.train()), diags))
    (p1, d1), (p2, d2), (p3, _) = runs
    assert all(torch.equal(a, b) for a, b in zip(p1, p2, strict=True))
    for x, y in zip(d1, d2, strict=True):
        for k in x:
            if k != "sps":
                assert x[k] == y[k] or (np.isnan(x[k]) and np.isnan(y[k])), k
    assert not all(torch.equal(a, b) for a, b in zip(p1, p3, strict=True))
    assert set(d1[0]) == set(DIAGNOSTICS) and d1[-1]["lagrange_lambda"] >= 0


@pytest.mark.parametrize("per_second", [False, True])
def test_one_robot_fleet_training_equals_ppo_trainer(per_second):
    scn = fleet_scenario(robots=1)
    cfg = config(total_steps=3 * 2 * 64, seed=3, per_second_discount=per_second)
    da, db = [], []
    pa = FleetPPOTrainer(world_config(scn), cfg, callback=da.append).train()
    pb = PPOTrainer(lambda i: make_env(scn, seed=i), cfg, callback=db.append).train()
    for a, b in zip(params(pa), params(pb), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)  # bit-identical in practice
    for x, y in zip(da, db, strict=True):
        for k in x:
            if k != "sps":
                assert x[k] == pytest.approx(y[k], rel=1e-5, abs=1e-7, nan_ok=True), k


# -- learning -----------------------------------------------------------------------------------


def _mean_return(wc, make_decider, episodes: int = 30) -> float:
    rets = []
    for e in range(episodes):
        world = World(wc, episode_seed_sequence("test", 0, e), [make_decider() for _ in range(wc.robots)])
        rets += [r.return_ for r in world.run()]
    return float(np.mean(rets))


@pytest.mark.slow
def test_short_fleet_training_beats_never():
    wc = world_config(fleet_scenario(robots=3, concurrency=1))
    cfg = config(total_steps=6144, num_envs=4, n_steps=128, n_epochs=4, minibatch_size=128,
                 lr=3e-3, seed=0)
    tr = FleetPPOTrainer(wc, cfg)
    untrained = _mean_return(wc, lambda: LearnedDecider(tr.policy, "ppo", deterministic=False))
    policy = tr.train()
    never = _mean_return(wc, NeverDecider)
    trained = _mean_return(wc, lambda: LearnedDecider(policy, "ppo"))  # deterministic, as in runs
    assert trained > never + 0.2, (trained, never)
    assert trained > untrained, (trained, untrained)


# -- integration ------------------------------------------------------------------------------


def test_train_policy_and_run_on_a_fleet_scenario(tmp_path, monkeypatch):
    from rarrl_des.experiment import run_scenario
    from rarrl_des.rl.cache import checkpoint_for
    from rarrl_des.rl.train import load_policy

    monkeypatch.setenv("RARRL_DES_CACHE", str(tmp_path / "cache"))
    scn = fleet_scenario(robots=2, policies=[{"kind": "never"}, {"kind": "ppo", "train_steps": 512}],
                         evaluation={"seeds": 1, "episodes": 2, "validation_seeds": 1,
                                     "validation_episodes": 2})
    res = run_scenario(scn)  # trains the ppo entry in the fleet (cached), then evaluates
    assert set(res.summary["policy"]) == {"never", "ppo"}
    assert (res.episodes.groupby("policy")["robot"].nunique() == 2).all()
    path = checkpoint_for(scn.policies[1], scn)
    assert path.exists() and (path.parent / "train_log.csv").exists()
    policy, meta = load_policy(path, scn)
    assert meta.training_steps >= 512
    assert meta.obs_features == world_config(scn).feature_names()
