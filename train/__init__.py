"""Optax-free PPO, distillation and checkpoints (installed as ``mjx_async.train``)."""
