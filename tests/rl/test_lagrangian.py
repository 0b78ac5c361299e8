"""Lagrangian constrained PPO: the dual update as arithmetic, and a run that must cut cost."""

from __future__ import annotations

import numpy as np
import pytest

from rarrl_des.rl.ppo import compute_gae, lagrange_update
from rarrl_des.rl.trainer import PPOTrainer

from .probe_envs import CostlyThinkingEnv, TruncatedEnv, small_config


def test_dual_update_arithmetic():
    assert lagrange_update(0.0, 5.0, 1.0, 0.01) == pytest.approx(0.04)
    assert lagrange_update(0.3, 0.5, 1.0, 0.1) == pytest.approx(0.25)
    assert lagrange_update(0.02, 0.0, 1.0, 0.05) == 0.0  # projected onto lambda >= 0
    assert lagrange_update(0.7, 2.0, 2.0, 0.01) == 0.7  # at the limit: unchanged
    assert lagrange_update(0.0, 0.0, 1.0, 0.01) == 0.0


def test_shaped_reward_is_r_minus_lambda_cost():
    cfg = small_config(constrained=True, lagrange_init=2.0, lagrange_lr=0.0, cost_limit=1.0)
    trainer = PPOTrainer(lambda i: CostlyThinkingEnv(), cfg)
    trainer.collect_rollout()
    trainer.compute_advantages()
    buf = trainer.buf
    assert buf.costs.sum() > 0
    _, ret = compute_gae(
        buf.rewards - 2.0 * buf.costs,
        buf.values,
        buf.last_values,
        buf.terminated,
        buf.truncated,
        buf.final_values,
        cfg.gamma,
        cfg.gae_lambda,
    )
    np.testing.assert_allclose(buf.returns, ret, rtol=1e-5, atol=1e-6)


def test_multiplier_follows_the_mean_episode_cost_of_each_rollout():
    """Episodes of TruncatedEnv last 3 steps; with n_steps=2 some rollouts finish none, and then
    the previous E[C] estimate is used again."""

    class Costly(TruncatedEnv):
        def _transition(self, action):
            reward, term, trunc, dt, _ = super()._transition(action)
            return reward, term, trunc, dt, 2.0  # every step costs 2: episode cost 6

    cfg = small_config(
        num_envs=1,
        n_steps=2,
        minibatch_size=2,
        total_steps=8,
        constrained=True,
        cost_limit=1.0,
        lagrange_lr=0.1,
        lagrange_init=0.5,
    )
    diags = []
    PPOTrainer(lambda i: Costly(), cfg, callback=diags.append).train()
    # rollout 1: steps 1-2, no episode ends: no estimate yet, lambda unchanged
    # rollout 2: steps 3-4, one episode (cost 6) ends: lambda = 0.5 + 0.1 * (6 - 1)
    # rollout 3: steps 5-6, one ends; rollout 4: steps 7-8, none ends (keeps E[C] = 6)
    lam = [0.5, 0.5 + 0.5, 1.0 + 0.5, 1.5 + 0.5]
    np.testing.assert_allclose([d["lagrange_lambda"] for d in diags], lam)
    assert np.isnan(diags[0]["ep_cost_mean"]) and diags[3]["ep_cost_mean"] == 6.0
    assert list(diags[0])[-2:] == ["lagrange_lambda", "ep_cost_mean"]
    assert np.isnan(diags[3]["cost_mean"])  # no episode finished in that rollout


@pytest.mark.slow
def test_constrained_run_cuts_cost_below_the_unconstrained_optimum():
    def last_costs(**kw):
        diags = []
        cfg = small_config(**kw)
        PPOTrainer(lambda i: CostlyThinkingEnv(), cfg, callback=diags.append).train()
        return diags, np.nanmean([d["cost_mean"] for d in diags[-10:]])

    _, free_cost = last_costs(total_steps=4 * 32 * 30)
    # a slow dual step (PPOConfig's default before D66), so lambda is still positive at the end
    # (with 0.1 it overshoots to cost 0 and has fallen back to 0 by then)
    diags, cons_cost = last_costs(total_steps=4 * 32 * 50, constrained=True, cost_limit=1.0,
                                  lagrange_lr=0.01)
    assert free_cost > 4.0  # the unconstrained optimum thinks at (almost) every step: cost 5
    assert diags[-1]["lagrange_lambda"] > 0.0
    assert cons_cost < 2.0  # down to about the limit (1.0); the dual dynamics overshoot a bit
    assert max(d["lagrange_lambda"] for d in diags) > 0.2  # past the reward of a THINK
