"""A Zarr LocalStore that can make what it wrote durable.

Zarr's LocalStore already writes every key atomically (temporary file + rename), so a reader never
sees half a chunk or half a ``zarr.json``. What it does not do is fsync: :class:`DurableStore`
remembers the files written since the last :meth:`sync` and fsyncs them and their directories
there, before the writer advances a committed length (docs/store-format.md, "Crash safety").
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

from zarr.core.buffer import Buffer
from zarr.storage import LocalStore

#: suffix of zarr's temporary files; a kill -9 mid-write can leave them behind, readers ignore them
PARTIAL_SUFFIX = ".partial"


class DurableStore(LocalStore):
    """LocalStore that records written keys so :meth:`sync` can fsync them."""

    def __init__(self, root: Path | str, *, read_only: bool = False, fsync: bool = True) -> None:
        super().__init__(root, read_only=read_only)
        self.fsync = fsync
        self._written: set[str] = set()
        self._lock = threading.Lock()
        # held for a whole sync: a commit's sync returns only after every earlier sync has finished,
        # so no key taken by a concurrent (background) sync is still unsynced when a commit lands
        self._sync_lock = threading.Lock()

    async def set(self, key: str, value: Buffer) -> None:
        await super().set(key, value)
        if self.fsync:
            with self._lock:
                self._written.add(key)

    def sync(self) -> None:
        """fsync every file written since the last call, then their directories."""
        if not self.fsync:
            return
        with self._sync_lock:
            self._sync()

    def _sync(self) -> None:
        with self._lock:
            keys, self._written = self._written, set()
        dirs: set[Path] = set()
        for key in keys:
            path = self.root / key
            try:
                fd = os.open(path, os.O_RDONLY)
            except FileNotFoundError:
                continue  # replaced or deleted since; its successor is in the set too
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
            dirs.add(path.parent)
        for d in dirs:
            fd = os.open(d, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)


def dir_bytes(path: Path) -> int:
    """Bytes on disk below ``path`` (file sizes, temporary files excluded)."""
    total = 0
    for root, _dirs, files in os.walk(path):
        for name in files:
            if not name.endswith(PARTIAL_SUFFIX):
                try:
                    total += os.stat(os.path.join(root, name)).st_size
                except FileNotFoundError:
                    continue
    return total
