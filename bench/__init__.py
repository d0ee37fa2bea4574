"""Benchmarks and studies (installed as ``mjx_async.bench``).

This wing sits above ``mjx_async.train`` and ``mjx_async.eval``: it may import them, and
nothing in envs/, mpc/, train/ or eval/ imports it. Modules:

* ``env``: env-step throughput of the MJX envs (``mjx-async bench env``);
* ``physics``: rollouts compiled up front and timed (``PreparedBench``);
* ``physics_study``: the physics-variant study table over ``env`` and ``physics``;
* ``physics_fidelity``: physics variants against a reference simulation;
* ``repeat_check``: is one evaluation row the same from run to run (bit for bit)?;
* ``ppo``: PPO iteration timing, ours against brax's (``mjx-async bench ppo``);
* ``scaling``: device-scaling of training (``mjx-async bench scaling``);
* ``mpc``: per-plan timing of the MPC completion (``mjx-async bench mpc``).
"""
