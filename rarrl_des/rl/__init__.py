"""Reinforcement learning: gymnasium adapter, policy network, PPO / Lagrangian PPO, checkpoints.

Submodules are imported explicitly (``rarrl_des.rl.ppo``, ``.networks``, ``.checkpoint``,
``.actions``) so that ``rl.actions`` stays usable without importing torch.
"""
