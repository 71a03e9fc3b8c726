"""Error tree of :mod:`phenorig.daemon` (CONVENTIONS.md 7). Messages name the thing and the fix.

::

    DaemonError
     ├── ConfigError            a config key is missing, unknown or invalid (also ValueError); names the key
     ├── ControlError           the control socket cannot be reached or answered with an error
     ├── DiskSpaceError         free space on the data root is below the configured minimum (also OSError)
     ├── SessionError           a session cannot start or was aborted; ``reason`` says why
     │    └── InvalidNameError  a plant or campaign name is not a safe path component (also ValueError)
     └── DaemonRunningError     another daemon already listens on the control socket
"""

from __future__ import annotations


class DaemonError(Exception):
    """Base of every error :mod:`phenorig.daemon` raises."""


class ConfigError(DaemonError, ValueError):
    """A config value is missing, unknown or invalid; ``key`` is its dotted name (``turntable.stops``)."""

    def __init__(self, msg: str, *, key: str = "") -> None:
        super().__init__(msg)
        self.key = key


class ControlError(DaemonError):
    """The control socket could not be reached, or the daemon answered a request with an error."""


class DiskSpaceError(DaemonError, OSError):
    """Free space under the data root is below ``daemon.min_free_gb``."""


class SessionError(DaemonError):
    """A session could not start, or was aborted; ``reason`` is the short machine-readable cause."""

    def __init__(self, msg: str, *, reason: str = "") -> None:
        super().__init__(msg)
        self.reason = reason or msg


class InvalidNameError(SessionError, ValueError):
    """A plant id or campaign name would not be a single safe path component."""


class DaemonRunningError(DaemonError):
    """Another daemon already answers on the control socket."""
