"""The project's one exception hierarchy.

Every error raised on bad input names what is wrong: the file, the field, the shape or
the value. Bad input is rejected at the edge (loaders, config constructors, the CLI),
never deep inside a JAX trace.
"""

from __future__ import annotations


class MjxAsyncError(Exception):
    """Base class of every error this project raises on purpose."""


class ConfigError(MjxAsyncError, ValueError):
    """An invalid configuration value (names the field and the value)."""


class RobotModelError(MjxAsyncError):
    """The robot model or its assets are missing or do not match expectations."""


class VersionMismatchError(MjxAsyncError):
    """Installed mujoco / mujoco-mjx versions do not match the pins."""


class FileFormatError(MjxAsyncError, ValueError):
    """A file that cannot be read: missing, truncated, corrupt, over a size cap, or holding
    what the project refuses (object arrays, unsafe pickles). The message names the file
    and, inside an archive, the member (``mjx_async.readers``)."""


class MotionError(MjxAsyncError, ValueError):
    """Invalid motion data (names the clip or file, the field and what is wrong)."""


class MotionFormatError(MotionError, FileFormatError):
    """A motion file that cannot be parsed (wrong columns, wrong keys, unsafe pickle, ...)."""


class McapError(MjxAsyncError):
    """A malformed or truncated MCAP stream."""


class OutputError(MjxAsyncError):
    """An output path a command cannot write (names the folder or file and why), found
    before the command starts its work, or an output that would replace files the command
    did not write."""


class RunFolderError(MjxAsyncError, ValueError):
    """A file of a training run folder (``train.json``, ``metrics.csv``, ...) that cannot
    be read (names the file and what to do)."""


class DeployError(MjxAsyncError, ValueError):
    """A robot-side runner problem: a policy file for another robot or observation layout,
    a bad runner setting, a plan source or robot interface that cannot start (names the
    file, field or value)."""
