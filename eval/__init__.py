"""Metrics, experiment suites, tables and plots (installed as ``mjx_async.eval``)."""
