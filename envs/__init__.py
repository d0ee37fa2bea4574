"""MJX environments (installed as ``mjx_async.envs``)."""
