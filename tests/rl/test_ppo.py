"""PPO trainer mechanics: first-minibatch ratio, rollout bookkeeping, diagnostics, options."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from rarrl_des.rl.networks import HistorySpec, OrchestrationPolicy
from rarrl_des.rl.ppo import DIAGNOSTICS, PPOConfig, compute_gae, ppo_loss
from rarrl_des.rl.rollout import env_history_spec
from rarrl_des.rl.trainer import PPOTrainer

from .probe_envs import (
    ActionDependentRewardEnv,
    ConstantRewardEnv,
    CostlyThinkingEnv,
    ObsDependentRewardEnv,
    TruncatedEnv,
    TwoStepEnv,
    small_config,
)


def minibatch(trainer: PPOTrainer, idx: torch.Tensor):
    b = trainer.buf.t
    keys = ("obs", "masks", "actions", "logp", "values", "advantages", "returns")
    return [b[k][idx] for k in keys]


@pytest.mark.parametrize("hidden", [(64, 64), (256, 256, 256)])
def test_ratio_is_one_on_the_first_minibatch(hidden):
    cfg = small_config(actor_hidden=hidden, critic_hidden=hidden, n_steps=64, minibatch_size=128)
    trainer = PPOTrainer(lambda i: ActionDependentRewardEnv(), cfg)
    trainer.collect_rollout()
    trainer.compute_advantages()
    idx = torch.randperm(cfg.batch_size, generator=torch.Generator().manual_seed(0))[:128]
    terms = ppo_loss(trainer.policy, *minibatch(trainer, idx), cfg)
    # The rollout's log-probs were computed on batches of num_envs rows, the minibatch's on 128
    # rows: equal up to float32 rounding (bit-identical with MKL).
    torch.testing.assert_close(terms.ratio, torch.ones(128), atol=1e-6, rtol=0)
    assert abs(terms.approx_kl.item()) < 1e-10
    assert terms.clipfrac.item() == 0.0
    # and through the trainer: one epoch of one minibatch reports the pre-step KL
    cfg1 = small_config(n_epochs=1, minibatch_size=small_config().batch_size, total_steps=128)
    diags = []
    PPOTrainer(lambda i: ActionDependentRewardEnv(), cfg1, callback=diags.append).train()
    assert abs(diags[0]["approx_kl"]) < 1e-10 and diags[0]["clipfrac"] == 0.0


def test_rollout_bootstraps_truncation_with_the_final_observation():
    trainer = PPOTrainer(lambda i: TruncatedEnv(), small_config())
    trainer.collect_rollout()
    buf = trainer.buf
    trunc = buf.truncated
    cfg = trainer.config
    assert trunc.sum() == (cfg.n_steps // 3) * cfg.num_envs and not buf.terminated.any()
    final_obs = torch.zeros(1, 4)
    final_obs[0, -1] = 1.0
    with torch.no_grad():
        v_final = trainer.policy.value(final_obs).item()
    np.testing.assert_allclose(buf.final_values[trunc], v_final, rtol=1e-6)
    assert (buf.final_values[~trunc] == 0).all()
    trainer.compute_advantages()
    adv, ret = compute_gae(
        buf.rewards,
        buf.values,
        buf.last_values,
        buf.terminated,
        buf.truncated,
        buf.final_values,
        trainer.config.gamma,
        0.95,
    )
    np.testing.assert_allclose(buf.returns, ret, rtol=1e-5)


def test_rollout_resets_after_termination():
    trainer = PPOTrainer(lambda i: TwoStepEnv(), small_config(n_steps=6, minibatch_size=24))
    trainer.collect_rollout()
    buf = trainer.buf
    np.testing.assert_array_equal(buf.obs[:, :, 0], np.array([[0, 1, 0, 1, 0, 1]] * 4).T)
    np.testing.assert_array_equal(buf.terminated[:, 0], [0, 1, 0, 1, 0, 1])
    np.testing.assert_array_equal(buf.dts[:, 0], [2.0, 0.5] * 3)
    assert trainer.global_step == 24 and trainer.episodes == 12


def test_every_episode_gets_its_own_seed():
    trainer = PPOTrainer(lambda i: ObsDependentRewardEnv(), small_config())
    trainer.collect_rollout()
    signs = trainer.buf.obs[:, :, 0]
    assert 0.3 < (signs > 0).mean() < 0.7  # not one repeated seed
    assert not (signs == signs[:, :1]).all()  # envs differ from each other


def test_diagnostics_and_callback():
    cfg = small_config(total_steps=small_config().batch_size * 5)
    diags = []
    trainer = PPOTrainer(lambda i: ConstantRewardEnv(), cfg, callback=diags.append)
    policy = trainer.train()
    assert policy is trainer.policy and not policy.training
    assert [d["update"] for d in diags] == [1, 2, 3, 4, 5]
    assert list(diags[0]) == list(trainer.diag_keys)
    assert set(trainer.diag_keys) <= set(DIAGNOSTICS)  # every key is documented
    assert "lagrange_lambda" not in trainer.diag_keys
    d = diags[-1]
    assert d["global_step"] == 5 * cfg.batch_size and d["episodes"] == 5 * cfg.batch_size
    assert d["tsr"] == 1.0 and d["return_mean"] == 1.0 and d["ep_len_mean"] == 1.0
    assert d["cost_mean"] == 0.0 and d["tokens_mean"] == 0.0 and d["sps"] > 0
    for k in ("policy_loss", "value_loss", "entropy", "approx_kl", "clipfrac"):
        assert math.isfinite(d[k]), k
    assert math.isnan(d["explained_variance"])  # every return is 1: Var[returns] = 0
    # lr annealed linearly from lr towards lr_floor x lr (0.1: never to 0)
    assert cfg.lr_floor == 0.1
    np.testing.assert_allclose([x["lr"] for x in diags], cfg.lr * (1 - 0.9 * np.arange(5) / 5))


def test_callback_returning_false_stops_training():
    trainer = PPOTrainer(lambda i: ConstantRewardEnv(), small_config(), callback=lambda d: False)
    trainer.train()
    assert trainer.update_idx == 1


def test_target_kl_stops_the_epochs_early():
    cfg = small_config(target_kl=1e-12, total_steps=small_config().batch_size, lr=1e-2)
    trainer = PPOTrainer(lambda i: ActionDependentRewardEnv(), cfg)
    trainer.train()
    steps = {int(s["step"]) for s in trainer.optimizer.state.values()}
    assert steps == {cfg.batch_size // cfg.minibatch_size}  # one epoch, not n_epochs = 4


def test_no_annealing_keeps_the_lr():
    cfg = small_config(anneal_lr=False, total_steps=small_config().batch_size * 2)
    diags = []
    PPOTrainer(lambda i: ConstantRewardEnv(), cfg, callback=diags.append).train()
    assert [d["lr"] for d in diags] == [cfg.lr, cfg.lr]


@pytest.mark.slow
def test_learns_with_a_gru_history_encoder():
    cfg = small_config(history_encoder="gru", gru_hidden=16)
    trainer = PPOTrainer(lambda i: ObsDependentRewardEnv(), cfg, history=HistorySpec(0, 3, 1))
    assert trainer.policy.actor_encoder.gru is not None
    trainer.train()
    o = torch.tensor([[1.0, 0, 0, 1], [-1.0, 0, 0, 1]])
    with torch.no_grad():
        np.testing.assert_allclose(trainer.policy.value(o).numpy(), [1, -1], atol=0.05)


def test_history_spec_is_read_from_the_env():
    class WithHistory(CostlyThinkingEnv):
        history_slice = (1, 2, 1)  # as the adapter exposes it: (offset, k, pair_dim)

    assert env_history_spec(WithHistory()) == HistorySpec(1, 2, 1)
    assert env_history_spec(CostlyThinkingEnv()) is None
    trainer = PPOTrainer(lambda i: WithHistory(), small_config())
    assert trainer.policy.config.history == HistorySpec(1, 2, 1)


def test_invalid_configs_and_envs_are_refused():
    with pytest.raises(ValueError):
        PPOConfig(num_envs=2, n_steps=8, minibatch_size=32)
    with pytest.raises(ValueError):
        PPOConfig(history_encoder="lstm")
    with pytest.raises(ValueError):
        PPOConfig(gamma=0.0)
    with pytest.raises(ValueError, match="update_dtype"):
        PPOConfig(update_dtype="float16")
    with pytest.raises(ValueError):
        PPOTrainer(lambda i: ConstantRewardEnv(), small_config(), policy=OrchestrationPolicy(5))

    class WrongActions(ConstantRewardEnv):
        def __init__(self):
            super().__init__()
            self.action_space = gym.spaces.Discrete(3)

    with pytest.raises(ValueError, match="Discrete"):
        PPOTrainer(lambda i: WrongActions(), small_config())

    class ActInfeasible(ConstantRewardEnv):
        def _start(self):
            self._mask[0] = False

    with pytest.raises(RuntimeError, match="ACT"):
        PPOTrainer(lambda i: ActInfeasible(), small_config()).collect_rollout()
