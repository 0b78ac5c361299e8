"""Reinforcement learning: gymnasium adapter, policy network, PPO / Lagrangian PPO, checkpoints.

Submodules are imported explicitly (``rarrl_des.rl.ppo``, ``.networks``, ``.checkpoint``,
``.env``, ``.fleet``); the action encoding they share is ``rarrl_des.sim.actions``.
"""
