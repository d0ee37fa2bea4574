"""mjx-async: asynchronous sparse upper-body task-space tracking for the Unitree G1 in MJX.

Importing the package has no side effects: no environment variables, no XLA flags,
no model loading. Sub-packages: ``mjx_async.envs``, ``mjx_async.mpc``,
``mjx_async.train``, ``mjx_async.eval``, ``mjx_async.bench`` (top-level folders envs/,
mpc/, train/, eval/, bench/).
"""

__version__ = "0.1.0"
