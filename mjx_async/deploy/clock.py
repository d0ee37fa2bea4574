"""The runner's clock, shared with the plan-source threads.

* ``RealClock``: wall time (``time.monotonic`` from its start). ``wait_until`` sleeps;
  ``settle`` does nothing: plans arrive whenever their thread delivers them.
* ``SimClock``: simulated time, advanced by the runner one control step at a time (fast
  mode, as fast as the CPU allows). A plan-source thread registers and waits on the
  clock; after each ``advance`` the runner calls ``settle``, which returns once every
  registered thread is again waiting for a later time. So the sources still run in their
  own threads, but a fast-mode run is deterministic: a plan due at ``t`` is in the queue
  when the runner reads it at ``t``.
"""

from __future__ import annotations

import threading
import time

from mjx_async.errors import DeployError

_EPS = 1e-9
_RUNNING = None


class Clock:
    """Interface of the two clocks."""

    realtime: bool = False

    def now(self) -> float:
        raise NotImplementedError

    def register(self) -> int:
        """A token for a thread that will ``wait_until`` on this clock."""
        raise NotImplementedError

    def unregister(self, token: int) -> None:
        raise NotImplementedError

    def wait_until(self, t_s: float, token: int) -> bool:
        """Block until ``now() >= t_s``; ``False`` if the clock was stopped first."""
        raise NotImplementedError

    def settle(self) -> None:
        """Return once the registered threads have done everything due by ``now()``."""

    def stop(self) -> None:
        raise NotImplementedError

    @property
    def stopped(self) -> bool:
        raise NotImplementedError


class RealClock(Clock):
    realtime = True

    def __init__(self) -> None:
        self._t0 = time.monotonic()
        self._stop = threading.Event()
        self._next = 0

    def now(self) -> float:
        return time.monotonic() - self._t0

    def register(self) -> int:
        self._next += 1
        return self._next

    def unregister(self, token: int) -> None:
        pass

    def wait_until(self, t_s: float, token: int) -> bool:
        while not self._stop.is_set():
            dt = t_s - self.now()
            if dt <= 0:
                return True
            self._stop.wait(min(dt, 0.05))
        return False

    def stop(self) -> None:
        self._stop.set()

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()


class SimClock(Clock):
    """Simulated time (see the module docstring).

    Args:
      settle_timeout_s: how long ``settle`` waits for a thread before it raises.
    """

    def __init__(self, start_s: float = 0.0, settle_timeout_s: float = 10.0) -> None:
        self._t = float(start_s)
        self._cv = threading.Condition()
        self._waiting: dict[int, float | None] = {}
        self._next = 0
        self._stopped = False
        self.settle_timeout_s = settle_timeout_s

    def now(self) -> float:
        with self._cv:
            return self._t

    def register(self) -> int:
        with self._cv:
            self._next += 1
            self._waiting[self._next] = _RUNNING
            return self._next

    def unregister(self, token: int) -> None:
        with self._cv:
            self._waiting.pop(token, None)
            self._cv.notify_all()

    def wait_until(self, t_s: float, token: int) -> bool:
        with self._cv:
            self._waiting[token] = float(t_s)
            self._cv.notify_all()
            while self._t < t_s - _EPS and not self._stopped:
                self._cv.wait()
            self._waiting[token] = _RUNNING
            return not self._stopped

    def advance(self, t_s: float) -> None:
        with self._cv:
            self._t = float(t_s)
            self._cv.notify_all()

    def _idle(self) -> bool:
        return all(w is not _RUNNING and w > self._t + _EPS for w in self._waiting.values())

    def settle(self) -> None:
        with self._cv:
            if not self._cv.wait_for(lambda: self._stopped or self._idle(), self.settle_timeout_s):
                raise DeployError(
                    f"a plan source thread did not finish its work due by t={self._t:.3f} s "
                    f"within {self.settle_timeout_s} s"
                )

    def stop(self) -> None:
        with self._cv:
            self._stopped = True
            self._cv.notify_all()

    @property
    def stopped(self) -> bool:
        return self._stopped
