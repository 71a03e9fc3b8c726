"""Free-space guard of the data root (issue 6, Disk).

A session is refused when free space is below ``daemon.min_free_gb``; a running session is
stopped cleanly (store ``interrupted``, reason ``disk full``) when it falls below, so the store is
closed with its last flush intact instead of dying on ENOSPC half-way through a chunk.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path

from phenorig.daemon.errors import DiskSpaceError

UsageFn = Callable[[str], int]


def free_bytes(path: str | os.PathLike[str]) -> int:
    """Bytes available to unprivileged writers on the filesystem holding ``path`` (or its nearest parent)."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return shutil.disk_usage(p).free


def require_free(path: str | os.PathLike[str], min_bytes: int, usage: UsageFn = free_bytes) -> int:
    """Return the free bytes; raise :class:`DiskSpaceError` when below ``min_bytes``."""
    free = usage(str(path))
    if free < min_bytes:
        msg = (
            f"only {free / 1e9:.2f} GB free under {path}, below daemon.min_free_gb = {min_bytes / 1e9:.2f} GB; "
            "free some space (move finished campaigns off the rig) or lower daemon.min_free_gb"
        )
        raise DiskSpaceError(msg)
    return free


class DiskMonitor:
    """Rate-limited free-space check for the recording loop."""

    def __init__(self, path: str, min_bytes: int, *, interval_s: float = 2.0, usage: UsageFn = free_bytes) -> None:
        self.path = path
        self.min_bytes = min_bytes
        self.interval_s = interval_s
        self.usage = usage
        self.last_free: int | None = None
        self._next = 0.0

    def low(self, now: float | None = None) -> bool:
        """True when the last check (at most ``interval_s`` old) found free space below the minimum."""
        now = time.monotonic() if now is None else now
        if now >= self._next:
            self._next = now + self.interval_s
            self.last_free = self.usage(self.path)
        return self.last_free is not None and self.last_free < self.min_bytes
