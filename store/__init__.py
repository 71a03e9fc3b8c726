"""phenorig.store — the session store, the one contract between acquisition and analysis.

One Zarr v3 directory store per session (docs/store-format.md). Import cost is small and no
hardware SDK is imported.
"""

from phenorig.store.check import CheckReport, check_store
from phenorig.store.clockfit import fitted_host_times
from phenorig.store.codecs import JpegCodec
from phenorig.store.errors import (
    NotAStoreError,
    SchemaVersionError,
    StoreDamagedError,
    StoreError,
    StoreExistsError,
    StoreWriteError,
    StreamError,
)
from phenorig.store.info import store_info
from phenorig.store.reader import LazyArray, SessionReader, StreamReader
from phenorig.store.schema import SCHEMA_VERSION
from phenorig.store.writer import SessionWriter, StreamWriter

__all__ = [
    "SCHEMA_VERSION",
    "CheckReport",
    "JpegCodec",
    "LazyArray",
    "NotAStoreError",
    "SchemaVersionError",
    "SessionReader",
    "SessionWriter",
    "StoreDamagedError",
    "StoreError",
    "StoreExistsError",
    "StoreWriteError",
    "StreamError",
    "StreamReader",
    "check_store",
    "fitted_host_times",
    "store_info",
]
