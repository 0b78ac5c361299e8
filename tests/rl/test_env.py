"""The step-level gymnasium adapter (rarrl_des.rl.env, DESIGN.md 3.8)."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest

from rarrl_des.policies.baselines import AlwaysDecider, NeverDecider
from rarrl_des.rl.env import OrchestrationEnv, episode_stats, make_env
from rarrl_des.scenario import scenario_from_dict, world_config
from rarrl_des.sim.actions import ACT, N_ACTIONS, action_index
from rarrl_des.sim.rng import episode_seed_sequence
from rarrl_des.sim.world import World

BOTH2 = action_index(2, 2)
PLANNER1 = action_index(0, 1)
POLICIES = [{"kind": "never"}]


def scenario(task: dict, **extra):
    return scenario_from_dict({"task": task, "policies": POLICIES, **extra})


DELIVERY = scenario({"kind": "delivery"})
DECOMPOSITION = scenario({"kind": "decomposition"},
                         llm={"tokens": {"model": "units", "tokens_per_unit": 40}},
                         budget={"tokens": [2000, 4000]})
SHOCK_DEADLINE = scenario({"kind": "delivery", "deadline_s": 25.0},
                          budget={"tokens": 3000, "shocks": [{"fraction": 0.5, "window_s": [2, 10]}]},
                          llm={"faults": {"p_transient": 0.2}})
CASES = {"delivery": DELIVERY, "decomposition": DECOMPOSITION, "shock_deadline": SHOCK_DEADLINE}


def random_valid(rng: np.random.Generator, mask: np.ndarray) -> int:
    return int(rng.choice(np.flatnonzero(mask)))


def run_episode(env, policy, *, seed=None, options=None):
    """Play one episode; ``policy(mask, t) -> action``. Returns obs, rewards, infos, flags."""
    obs, info = env.reset(seed=seed, options=options)
    out = {"obs": [obs], "rewards": [], "infos": [info], "terminated": False, "truncated": False}
    t = 0
    while True:
        obs, r, term, trunc, info = env.step(policy(info["action_mask"], t))
        out["obs"].append(obs)
        out["rewards"].append(r)
        out["infos"].append(info)
        t += 1
        if term or trunc:
            out["terminated"], out["truncated"] = term, trunc
            return out


# -- checkers -------------------------------------------------------------------------------


@pytest.mark.parametrize("case,variant", [
    ("delivery", "full"), ("decomposition", "full"),
    ("delivery", "no_history"), ("delivery", "no_budget"), ("decomposition", "no_history"),
])
def test_gymnasium_and_sb3_env_checkers(case, variant):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = make_env(CASES[case], variant=variant)
    with warnings.catch_warnings():
        # any warning of either checker fails the test (the env carries its spec, D44, so
        # gymnasium's render-mode warning is gone too)
        warnings.simplefilter("error")
        check_env(env)
        sb3_check_env(env, warn=True)
    assert env.observation_space.shape == (len(env.feature_names),)
    assert env.action_space == gym.spaces.Discrete(N_ACTIONS)


def test_variants_change_observation():
    full = make_env(DELIVERY)
    nh = make_env(DELIVERY, variant="no_history")
    nb = make_env(DELIVERY, variant="no_budget")
    lat = make_env(DELIVERY, include_latency=True)
    assert full.history_slice is not None and nh.history_slice is None
    assert "budget_left" in full.feature_names and "budget_left" not in nb.feature_names
    assert not any(n.startswith("h0_") for n in nh.feature_names)
    assert lat.feature_names[-2:] == ["recent_llm_latency", "recent_llm_wait"]
    for env in (full, nh, nb, lat):
        obs, _ = env.reset(seed=0)
        assert obs.shape == env.observation_space.shape and obs.dtype == np.float32
    off, k, d = full.history_slice
    assert full.feature_names[off] == "h0_think" and full.feature_names[off + k * d - 1] == f"h{k - 1}_failed"
    assert full.scenario_hash == DELIVERY.world_hash()


@pytest.mark.parametrize("task", [
    {"kind": "delivery"}, {"kind": "navigation"}, {"kind": "inspection"},
    {"kind": "decomposition"}, {"kind": "structured_navigation"},
])
def test_observations_stay_in_declared_bounds(task):
    env = make_env(scenario(task, budget={"tokens": [1500, 6000]}), include_latency=True)
    rng = np.random.default_rng(0)
    lo, hi = env.observation_space.low, env.observation_space.high
    n = 0
    for ep in range(25):
        res = run_episode(env, lambda m, t: random_valid(rng, m), seed=ep)
        for o in res["obs"]:
            assert o.dtype == np.float32 and o.shape == lo.shape
            assert np.all(o >= lo) and np.all(o <= hi), dict(zip(env.feature_names, o, strict=True))
            n += 1
    assert n > 100


def test_history_slice_holds_the_history_pairs():
    env = make_env(DELIVERY)
    off, k, d = env.history_slice
    obs, info = env.reset(seed=3)
    for a in (BOTH2, ACT, PLANNER1, ACT):
        obs, *_ = env.step(a)
        pairs = obs[off:off + k * d].reshape(k, d)
        np.testing.assert_array_equal(pairs, np.asarray(list(env.agent.history), np.float32))
    # the newest pair is last: ACT -> no think, no roles
    assert pairs[-1, :4].tolist() == [0, 0, 0, 0] and pairs[-2, :4].tolist() == [1, 1, 0, 0]


# -- determinism and common random numbers --------------------------------------------------


def test_same_seed_same_actions_same_everything():
    def play(env, seed):
        rng = np.random.default_rng(7)
        return run_episode(env, lambda m, t: random_valid(rng, m), seed=seed)

    e1, e2 = make_env(DELIVERY), make_env(DELIVERY, seed=99)
    a, b, c = play(e1, 5), play(e2, 5), play(e1, 5)
    for other in (b, c):
        assert len(a["rewards"]) == len(other["rewards"])
        for x, y in zip(a["obs"], other["obs"], strict=True):
            np.testing.assert_array_equal(x, y)
        assert a["rewards"] == other["rewards"]
        for ia, ib in zip(a["infos"], other["infos"], strict=True):
            assert ia.keys() == ib.keys()
            for key in ia:
                if key == "action_mask":
                    np.testing.assert_array_equal(ia[key], ib[key])
                else:
                    assert ia[key] == ib[key], key
    d = play(e1, 6)
    assert d["rewards"] != a["rewards"] or not all(np.array_equal(x, y) for x, y in zip(a["obs"], d["obs"], strict=False))


def test_reset_without_seed_continues_the_seeded_stream():
    env = make_env(DELIVERY)
    o1, o2 = env.reset(seed=123)[0], env.reset()[0]
    o3, o4 = env.reset(seed=123)[0], env.reset()[0]
    np.testing.assert_array_equal(o1, o3)
    np.testing.assert_array_equal(o2, o4)
    env.reset(seed=123)
    first = env.episode_seed.entropy
    env.reset()
    assert env.episode_seed.entropy != first


def test_unseeded_resets_follow_the_constructor_seed():
    def first_obs(env, n=5):
        return [env.reset()[0] for _ in range(n)] + [env.episode_seed.entropy]

    x, y, z = first_obs(make_env(DELIVERY, seed=1)), first_obs(make_env(DELIVERY, seed=1)), first_obs(make_env(DELIVERY, seed=2))
    assert all(np.array_equal(p, q) for p, q in zip(x, y, strict=True))
    assert x[-1] != z[-1]


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("which", ["never", "always"])
def test_adapter_replays_the_inline_world_exactly(case, which):
    """Same episode seed: adapter + constant action == World.run() with the inline decider,
    step by step (rewards and tokens of each step) and in the episode record."""
    scn = CASES[case]
    cfg = world_config(scn)
    env = make_env(scn)
    action, decider = (ACT, NeverDecider) if which == "never" else (BOTH2, AlwaysDecider)
    outcomes = set()
    for ep in range(12):
        ss = episode_seed_sequence("test", 0, ep)
        world = World(cfg, ss, [decider()], record_steps=True)
        ref = world.run()[0]
        ref_steps = world.agents[0].steps
        res = run_episode(env, lambda m, t: action, options={"episode_seed": ss})
        rec = env.agent.rec
        assert rec.as_dict() == pytest.approx(ref.as_dict(), nan_ok=True)
        assert (rec.success, rec.steps, rec.return_, rec.tokens) == (ref.success, ref.steps, ref.return_, ref.tokens)
        assert res["rewards"] == [s.reward for s in ref_steps]
        assert [i["tokens"] for i in res["infos"][1:]] == [float(s.tokens) for s in ref_steps]
        assert (res["terminated"], res["truncated"]) == (ref.terminated, ref.truncated)
        ep_info = res["infos"][-1]["episode"]
        assert ep_info["return"] == ref.return_ and ep_info["length"] == ref.steps
        assert ep_info["tokens"] == ref.tokens and ep_info["success"] == float(ref.success)
        assert ep_info["time_s"] == ref.time_s and ep_info["llm_time_s"] == ref.llm_time_s
        assert ep_info["cost"] == pytest.approx(ref.tokens / 1000)
        outcomes.add((ref.success, ref.truncated))
    assert len(outcomes) > 1 or case == "decomposition"  # the episodes are not all alike


def test_episode_seed_option_replays_and_skips_np_random():
    env = make_env(DELIVERY)
    ss = episode_seed_sequence("validation", 3, 11)
    rng = np.random.default_rng(1)
    env.reset(seed=0)
    state = env.np_random.bit_generator.state
    a = run_episode(env, lambda m, t: random_valid(rng, m), options={"episode_seed": ss})
    assert env.np_random.bit_generator.state == state
    rng = np.random.default_rng(1)
    b = run_episode(env, lambda m, t: random_valid(rng, m),
                    options={"episode_seed": episode_seed_sequence("validation", 3, 11)})
    assert a["rewards"] == b["rewards"]
    assert env.episode_seed.entropy == ss.entropy


@pytest.mark.parametrize("case", list(CASES))
def test_step_rewards_sum_to_the_episode_return(case):
    env = make_env(CASES[case])
    rng = np.random.default_rng(2)
    for ep in range(15):
        res = run_episode(env, lambda m, t: random_valid(rng, m), seed=ep)
        rec = env.agent.rec
        assert math.fsum(res["rewards"]) == pytest.approx(rec.return_, abs=1e-9)
        assert len(res["rewards"]) == rec.steps
        assert sum(i["tokens"] for i in res["infos"][1:]) == rec.tokens
        assert sum(i["think"] for i in res["infos"][1:]) == rec.ri
        assert sum(i["dt"] for i in res["infos"][1:]) == pytest.approx(rec.time_s)
        assert res["terminated"] == rec.terminated and res["truncated"] == rec.truncated
        assert res["terminated"] != res["truncated"]


def test_step_info_contents():
    env = make_env(DELIVERY)
    obs, info = env.reset(seed=4)
    assert set(info) == {"action_mask"} and info["action_mask"].dtype == bool
    obs, r, term, trunc, info = env.step(BOTH2)
    assert {"action_mask", "dt", "tokens", "llm_time_s", "cost", "think", "failed"} <= set(info)
    assert info["think"] == 1.0 and info["tokens"] > 0 and info["llm_time_s"] > 0
    assert info["cost"] == info["tokens"] / 1000 and info["dt"] > info["llm_time_s"]
    assert np.array_equal(env.action_masks(), info["action_mask"])
    assert "episode" not in info
    stats = episode_stats(env)
    assert stats["length"] == 1 and stats["tokens"] == info["tokens"]


# -- horizon, deadline, terminal step -------------------------------------------------------


def test_horizon_is_terminal_when_the_observation_shows_the_time():
    """The horizon is the task's real end and ``time_used`` shows it: terminal, no bootstrap
    (the world's record still says the task did not end)."""
    env = make_env(scenario({"kind": "delivery", "horizon": 2}))
    seen = set()
    for ep in range(20):
        res = run_episode(env, lambda m, t: ACT, seed=ep)
        last = res["infos"][-1]
        assert last["action_mask"].tolist() == [True] + [False] * 6
        assert np.array_equal(env.action_masks(), last["action_mask"])
        assert np.array_equal(res["obs"][-1], env.agent.observation())
        assert res["terminated"] and not res["truncated"]
        at_horizon = not env.agent.rec.terminated
        if at_horizon:
            assert len(res["rewards"]) == 2 and last["episode"]["truncated"] == 1.0
            assert res["obs"][-1][env.feature_names.index("time_used")] == 1.0
            assert last["episode"]["success"] == 0.0 and last["is_success"] is False
        seen.add(at_horizon)
    assert True in seen
    with pytest.raises(RuntimeError):
        env.step(ACT)


def test_horizon_is_a_bootstrapped_truncation_when_the_time_is_not_observed():
    env = make_env(scenario({"kind": "delivery", "horizon": 2}), variant="no_budget")
    assert "time_used" not in env.feature_names
    seen = set()
    for ep in range(20):
        res = run_episode(env, lambda m, t: ACT, seed=ep)
        at_horizon = not env.agent.rec.terminated
        assert res["truncated"] == at_horizon and res["terminated"] == (not at_horizon)
        seen.add(at_horizon)
    assert True in seen


def test_deadline_is_terminal_when_the_time_is_observed():
    env = make_env(scenario({"kind": "delivery", "deadline_s": 3.0}))
    res = run_episode(env, lambda m, t: BOTH2, seed=0)
    assert res["terminated"] and not res["truncated"]
    assert env.agent.rec.deadline_hit and res["infos"][-1]["episode"]["time_s"] > 3.0
    assert not env.agent.rec.terminated  # the task itself did not end


# -- masks ----------------------------------------------------------------------------------


def test_masks_follow_the_budget_and_act_is_never_masked():
    env = make_env(scenario({"kind": "delivery"}, budget={"tokens": 800}))
    obs, info = env.reset(seed=0)
    # worst case of THINK(both, 2) = 2 * (120 + 512) > 800 from the start
    assert info["action_mask"][ACT] and not info["action_mask"][BOTH2]
    assert info["action_mask"][PLANNER1]
    masks = [info["action_mask"]]
    while info["action_mask"][PLANNER1]:
        obs, r, term, trunc, info = env.step(PLANNER1)
        assert not (term or trunc)
        masks.append(info["action_mask"])
    # budget nearly exhausted: every THINK is now masked, ACT is not
    assert info["action_mask"].tolist() == [True] + [False] * 6
    assert all(m[ACT] and not m[BOTH2] for m in masks)
    left = env.agent.budget.remaining
    assert left < env.agent.worst_case[PLANNER1]
    # an infeasible action is downgraded to ACT by the world: no tokens, no think
    obs, r, term, trunc, info = env.step(BOTH2)
    assert info["think"] == 0.0 and info["tokens"] == 0.0 and env.agent.rec.downgraded == 1
    assert env.agent.budget.remaining == left


def test_mask_turns_off_after_spending_and_matches_the_budget():
    env = make_env(scenario({"kind": "delivery"}, budget={"tokens": 1500}))
    obs, info = env.reset(seed=1)
    assert info["action_mask"].all()
    obs, r, term, trunc, info = env.step(BOTH2)
    assert not info["action_mask"][BOTH2] and info["action_mask"][ACT]
    rng = np.random.default_rng(0)
    for ep in range(10):
        mask = env.reset(seed=ep)[1]["action_mask"]
        while True:
            ag = env.agent
            expect = [True] + [ag.worst_case[a] <= ag.budget.remaining for a in range(1, N_ACTIONS)]
            assert mask.tolist() == expect and env.action_masks() is mask
            obs, r, term, trunc, info = env.step(random_valid(rng, mask))
            mask = info["action_mask"]
            if term or trunc:
                break


def test_variant_masks_disallowed_actions():
    env = make_env(DELIVERY, variant="planner_only")
    _, info = env.reset(seed=0)
    assert info["action_mask"].tolist() == [True, True, True, False, False, False, False]
    env = make_env(scenario({"kind": "delivery"}, reasoning={"actions": "paper"}))
    _, info = env.reset(seed=0)
    assert np.flatnonzero(info["action_mask"]).tolist() == [0, 1, 6]


# -- vector envs and learners ---------------------------------------------------------------


def _mask_sample(rng, masks):
    return np.array([random_valid(rng, m) for m in masks])


def test_sync_vector_env():
    venv = gym.vector.SyncVectorEnv([lambda i=i: make_env(DELIVERY, seed=i) for i in range(4)])
    obs, infos = venv.reset(seed=0)
    rng = np.random.default_rng(0)
    episodes = 0
    for _ in range(300):
        obs, r, term, trunc, infos = venv.step(_mask_sample(rng, infos["action_mask"]))
        assert obs.shape == (4, len(venv.envs[0].feature_names)) and infos["action_mask"][:, ACT].all()
        episodes += int(np.sum(term | trunc))
    assert episodes > 10
    venv.close()


def test_async_vector_env():
    venv = gym.vector.AsyncVectorEnv([lambda i=i: make_env(DELIVERY, seed=i) for i in range(2)])
    try:
        obs, infos = venv.reset(seed=0)
        rng = np.random.default_rng(0)
        done = 0
        for _ in range(200):
            obs, r, term, trunc, infos = venv.step(_mask_sample(rng, infos["action_mask"]))
            done += int(np.sum(term | trunc))
        assert done > 5 and np.all((obs >= 0) & (obs <= 1))
    finally:
        venv.close()


@pytest.mark.slow
def test_sb3_ppo_trains_unmodified():
    import torch
    from stable_baselines3 import PPO

    env = make_env(DELIVERY)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny networks: threads only add contention
    try:
        model = PPO("MlpPolicy", env, n_steps=256, batch_size=64, seed=0, device="cpu", verbose=0)
        model.learn(total_timesteps=2048)
    finally:
        torch.set_num_threads(threads)
    assert model.num_timesteps >= 2048
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert env.action_space.contains(int(action))


def test_sb3_dummy_vec_env_logging_keys():
    """A VecEnv without Monitor: SB3 reads info["episode"]["r"/"l"] and info["is_success"]."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    venv = DummyVecEnv([lambda: make_env(DELIVERY)])
    model = PPO("MlpPolicy", venv, n_steps=128, batch_size=64, n_epochs=1, seed=0, verbose=0)
    model.learn(total_timesteps=128)
    assert len(model.ep_info_buffer) > 0 and {"r", "l"} <= set(model.ep_info_buffer[0])


# -- construction and errors ----------------------------------------------------------------


def test_make_env_from_path_config_and_errors(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("task: {kind: delivery, horizon: 7}\npolicies: [{kind: never}]\n")
    env = make_env(str(p), split="test")
    assert env.cfg.horizon == 7 and env.split == "test" and env.scenario_hash
    cfg = world_config(DELIVERY)
    env2 = OrchestrationEnv(cfg)
    assert env2.scenario_hash is None and make_env(cfg).feature_names == cfg.feature_names()
    with pytest.raises(RuntimeError):
        env2.step(ACT)
    env2.reset(seed=0)
    with pytest.raises(ValueError):
        env2.step(N_ACTIONS)
    env2.step(np.int64(0))  # numpy integers are accepted
    with pytest.raises(ValueError, match="one robot"):
        make_env(scenario({"kind": "delivery"}, fleet={"robots": 2}))
    with pytest.raises(ValueError, match="split"):
        make_env(DELIVERY, split="holdout")
    with pytest.raises(ValueError, match="render_mode"):
        make_env(DELIVERY, render_mode="human")
    env3 = make_env(DELIVERY, episode_key="episode_stats")
    res = run_episode(env3, lambda m, t: ACT, seed=0)
    assert "episode_stats" in res["infos"][-1] and "episode" not in res["infos"][-1]
