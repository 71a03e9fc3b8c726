"""Error tree of :mod:`phenorig.store` (CONVENTIONS.md 7).

Every message names the store (and the array and sample index where there is one) and says what
to do.
"""

from __future__ import annotations


class StoreError(Exception):
    """Base of every error the session store raises."""


class StoreExistsError(StoreError, FileExistsError):
    """The output path exists; a writer never clobbers (CONVENTIONS.md 8)."""


class NotAStoreError(StoreError, ValueError):
    """The path is not a phenorig session store."""


class SchemaVersionError(StoreError):
    """The store was written by a newer schema than this reader understands."""


class StoreWriteError(StoreError, OSError):
    """A flush failed (disk full, unwritable directory); data up to the last flush is intact."""


class StoreDamagedError(StoreError):
    """A committed sample cannot be read back: names the array and the sample index."""

    def __init__(self, msg: str, *, array: str | None = None, index: int | None = None) -> None:
        super().__init__(msg)
        self.array = array
        self.index = index


class StreamError(StoreError, ValueError):
    """A stream was declared or fed inconsistently (unknown field, wrong shape or dtype)."""
