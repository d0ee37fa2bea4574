"""The planner's timing: its three quantities, their one name each and their defaults.

A planner command (``mjx_async.planner``) is ``H`` waypoints spaced ``tau`` apart, sent
anew at the planner's update rate. Every module names these three quantities the same way:

* ``update_rate_hz``: plans per second, the rate of the planning times ``t_k`` (the env's
  ``PlannerConfig.update_rate_hz``, the guidance grid ``t_k = k / update_rate_hz`` of
  ``mpc complete --update-rate``, the robot-side planner simulator's rate);
* ``waypoint_rate_hz``: waypoints per second of a plan, ``nu`` (paper Appendix B); its
  inverse, the waypoint spacing ``tau_s = 1 / nu`` in seconds, is the name wherever a
  formula needs the spacing (``t_{k,i} = t_k + (i - 1) tau``);
* ``horizon``: waypoints per plan, ``H``.

The constants below are the defaults of every config, function and command-line flag that
takes one of them (paper defaults: 20 waypoints at 20 Hz, a 0.95 s horizon, updated at
1 Hz). This module needs only the standard library, so the command line, the robot-side
runner and the MPC worker processes import it without JAX; ``mjx_async.planner``
re-exports it.
"""

from __future__ import annotations

#: Waypoints per plan ``H``.
HORIZON: int = 20
#: Waypoints per second of a plan ``nu`` (Hz).
WAYPOINT_RATE_HZ: float = 20.0
#: Plan updates per second (Hz).
UPDATE_RATE_HZ: float = 1.0


def tau_s_from_waypoint_rate(waypoint_rate_hz: float) -> float:
    """The waypoint spacing ``tau = 1 / nu`` (s) of a waypoint rate ``nu`` (Hz)."""
    return 1.0 / waypoint_rate_hz


def waypoint_rate_from_tau_s(tau_s: float) -> float:
    """The waypoint rate ``nu = 1 / tau`` (Hz) of a waypoint spacing ``tau`` (s)."""
    return 1.0 / tau_s


#: The default waypoint spacing ``tau`` (s), ``1 / WAYPOINT_RATE_HZ``.
TAU_S: float = tau_s_from_waypoint_rate(WAYPOINT_RATE_HZ)
