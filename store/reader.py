"""Reading a session store for analysis: lazy arrays of committed samples only.

A :class:`SessionReader` validates the store once on open (it is a phenorig store, its schema is
not newer than this reader, every ``zarr.json`` parses, and every committed chunk file exists) so
that damage is named precisely up front instead of surfacing as zeros or a traceback later.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from phenorig.store import codecs as _codecs  # noqa: F401  (registers the JPEG codec)
from phenorig.store import schema
from phenorig.store.errors import NotAStoreError, SchemaVersionError, StoreDamagedError, StoreError


def read_json(path: Path, store: Path) -> dict[str, Any]:
    """Parse one ``zarr.json``; damage is reported naming the file."""
    try:
        text = path.read_text(encoding="utf-8")
        doc = json.loads(text)
    except FileNotFoundError:
        raise
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        rel = path.relative_to(store)
        msg = f"{store}: metadata file {rel} is damaged ({exc}); restore it from a backup or re-record the session"
        raise StoreDamagedError(msg, array=str(rel.parent)) from None
    if not isinstance(doc, dict):
        msg = f"{store}: metadata file {path.relative_to(store)} is not a JSON object"
        raise StoreDamagedError(msg, array=str(path.relative_to(store).parent))
    return doc


def open_root(path: str | os.PathLike[str]) -> tuple[Path, dict[str, Any]]:
    """Check that ``path`` is a phenorig session store this version can read; return its root attrs.

    Raises:
        NotAStoreError: no such directory, not Zarr, or Zarr but not a phenorig session.
        SchemaVersionError: written by a newer schema.
        StoreDamagedError: the root ``zarr.json`` does not parse.
    """
    root = Path(path)
    if not root.is_dir():
        msg = f"{root} is not a directory; a session store is a directory ending in .zarr"
        raise NotAStoreError(msg)
    meta = root / "zarr.json"
    if not meta.exists():
        msg = f"{root} is not a phenorig session store (no zarr.json in it)"
        raise NotAStoreError(msg)
    doc = read_json(meta, root)
    attrs = doc.get("attributes") or {}
    marker = attrs.get(schema.ROOT_KEY)
    if doc.get("zarr_format") != 3 or doc.get("node_type") != "group" or not isinstance(marker, dict):
        msg = f"{root} is a Zarr store but not a phenorig session store (no '{schema.ROOT_KEY}' root attribute)"
        raise NotAStoreError(msg)
    version = marker.get("schema_version")
    if not isinstance(version, int):
        msg = f"{root}: root attribute {schema.ROOT_KEY}.schema_version is missing or not an integer"
        raise StoreDamagedError(msg)
    if version > schema.SCHEMA_VERSION:
        msg = (
            f"{root} was written with store schema_version {version}, newer than this phenorig's "
            f"schema_version {schema.SCHEMA_VERSION}; upgrade phenorig to read it"
        )
        raise SchemaVersionError(msg)
    return root, attrs


def find_streams(root: Path) -> dict[str, dict[str, Any]]:
    """Every stream group below ``root``: stream path -> its group attributes."""
    found: dict[str, dict[str, Any]] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames.sort()
        if "zarr.json" not in filenames:
            dirnames[:] = []  # chunk directories and strays: nothing of the hierarchy below
            continue
        if Path(dirpath) == root:
            continue
        doc = read_json(Path(dirpath) / "zarr.json", root)
        if doc.get("node_type") == "array":
            dirnames[:] = []
        elif schema.STREAM_KEY in (doc.get("attributes") or {}):
            found[Path(dirpath).relative_to(root).as_posix()] = doc["attributes"]
    return found


def expected_chunk_files(array_dir: Path, doc: dict[str, Any], committed: int) -> Iterator[tuple[int, Path]]:
    """(first sample index, chunk file path) of every chunk holding committed samples."""
    chunk_len = int(doc["chunk_grid"]["configuration"]["chunk_shape"][0])
    ndim = len(doc["shape"])
    enc = doc.get("chunk_key_encoding", {"name": "default", "configuration": {"separator": "/"}})
    sep = (enc.get("configuration") or {}).get("separator", "/")
    for i in range(-(-committed // chunk_len)):
        parts = [str(i)] + ["0"] * (ndim - 1)
        if enc.get("name", "default") == "default":
            key = "c" + sep + sep.join(parts)
        else:
            key = sep.join(parts)
        yield i * chunk_len, array_dir / key


class LazyArray:
    """A read-only view of the committed samples of one stream field; indexing reads from disk."""

    def __init__(self, array: zarr.Array, length: int, name: str) -> None:
        self._array = array
        self._length = length
        self.name = name

    @property
    def shape(self) -> tuple[int, ...]:
        return (self._length, *self._array.shape[1:])

    @property
    def dtype(self) -> np.dtype:
        return self._array.dtype

    def __len__(self) -> int:
        return self._length

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        out = self[:]
        return out.astype(dtype) if dtype is not None else out

    def __getitem__(self, key: Any) -> np.ndarray:
        first, rest = (key[0], key[1:]) if isinstance(key, tuple) else (key, ())
        if isinstance(first, (int, np.integer)):
            i = int(first)
            if i < 0:
                i += self._length
            if not 0 <= i < self._length:
                msg = f"index {first} out of range for {self.name} with {self._length} committed samples"
                raise IndexError(msg)
            return self._read((i, *rest))
        if isinstance(first, slice):
            start, stop, step = first.indices(self._length)
            if step == 1:
                if stop <= start:
                    return np.empty((0, *self._array.shape[1:]), dtype=self.dtype)[(slice(None), *rest)]
                return self._read((slice(start, stop), *rest))
            return self[(np.arange(start, stop, step), *rest)]
        idx = np.asarray(first)
        if idx.dtype == bool:
            idx = np.flatnonzero(idx)
        idx = np.where(idx < 0, idx + self._length, idx).astype(np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= self._length):
            msg = f"index out of range for {self.name} with {self._length} committed samples"
            raise IndexError(msg)
        if idx.size == 0:
            return np.empty((0, *self._array.shape[1:]), dtype=self.dtype)
        return np.stack([self._read((int(i), *rest)) for i in idx])

    def _read(self, key: tuple[Any, ...]) -> np.ndarray:
        try:
            return np.asarray(self._array[key])
        except Exception as exc:  # a codec error on damaged bytes: name the array and sample
            first = key[0]
            index = first.start if isinstance(first, slice) else first
            msg = f"{self.name}: cannot decode samples from index {index}: {exc}; run `phenorig store check` on the store"
            raise StoreDamagedError(msg, array=self.name, index=int(index)) from exc


class StreamReader:
    """One stream's committed samples: ``stream["depth"][i]``, time slicing, nearest lookup."""

    def __init__(self, session: SessionReader, path: str, attrs: dict[str, Any]) -> None:
        self.path = path
        self.attrs = attrs
        self._session = session
        desc = attrs[schema.STREAM_KEY]
        self.role: str = desc.get("role", "data")
        self.fields: dict[str, tuple[str, tuple[int, ...]]] = {
            name: (f["dtype"], tuple(f["shape"])) for name, f in desc["fields"].items()
        }
        self._length = int(attrs.get("committed", 0))

    def __len__(self) -> int:
        return self._length

    @property
    def dropped(self) -> dict[str, int]:
        return dict(self.attrs.get("dropped") or {})

    def __getitem__(self, field: str) -> LazyArray:
        if field not in self.fields:
            msg = f"stream {self.path} has no field {field!r}; fields: {', '.join(self.fields)}"
            raise KeyError(msg)
        array = self._session._group[f"{self.path}/{field}"]
        return LazyArray(array, self._length, f"{self.path}/{field}")

    @cached_property
    def t_host_ns(self) -> np.ndarray:
        """Host monotonic arrival times of all committed samples (loaded once)."""
        return self[schema.TIME_FIELD][:].astype(np.int64)

    def time_slice(self, t0_ns: int, t1_ns: int) -> slice:
        """Samples with t0 <= t_host_ns < t1 (timestamps are non-decreasing within a stream)."""
        t = self.t_host_ns
        return slice(int(np.searchsorted(t, t0_ns, "left")), int(np.searchsorted(t, t1_ns, "left")))

    def nearest(self, t_ns: int | np.ndarray) -> np.ndarray | int:
        """Index of the sample nearest in host time to each of ``t_ns``."""
        t = self.t_host_ns
        if len(t) == 0:
            msg = f"stream {self.path} has no samples"
            raise StoreError(msg)
        q = np.asarray(t_ns, dtype=np.int64)
        right = np.clip(np.searchsorted(t, q, "left"), 0, len(t) - 1)
        left = np.clip(right - 1, 0, len(t) - 1)
        pick = np.where(np.abs(t[left] - q) <= np.abs(t[right] - q), left, right)
        return int(pick) if pick.ndim == 0 else pick

    def read(self, index: int) -> dict[str, Any]:
        """All fields of one sample as a dict."""
        return {name: self[name][index] for name in self.fields}


class SessionReader:
    """Opens a session store read-only; see :func:`open_root` for what it refuses."""

    def __init__(self, path: str | os.PathLike[str], *, verify: bool = True) -> None:
        self.path, self.attrs = open_root(path)
        self._stream_attrs = find_streams(self.path)
        if verify:
            self._verify_chunks()
        self._group = zarr.open_group(str(self.path), mode="r")

    def _verify_chunks(self) -> None:
        for stream, attrs in self._stream_attrs.items():
            committed = int(attrs.get("committed", 0))
            for field in attrs[schema.STREAM_KEY]["fields"]:
                array_dir = self.path / stream / field
                meta = array_dir / "zarr.json"
                if not meta.exists():
                    msg = f"{self.path}: array {stream}/{field} is missing (no {stream}/{field}/zarr.json)"
                    raise StoreDamagedError(msg, array=f"{stream}/{field}")
                doc = read_json(meta, self.path)
                if int(doc["shape"][0]) < committed:
                    msg = f"{self.path}: array {stream}/{field} holds {doc['shape'][0]} samples but {committed} are committed"
                    raise StoreDamagedError(msg, array=f"{stream}/{field}", index=int(doc["shape"][0]))
                for first, chunk in expected_chunk_files(array_dir, doc, committed):
                    if not chunk.exists():
                        msg = (
                            f"{self.path}: chunk file {chunk.relative_to(self.path)} is missing: "
                            f"array {stream}/{field} samples from index {first} are lost"
                        )
                        raise StoreDamagedError(msg, array=f"{stream}/{field}", index=first)

    # -- root attributes ----------------------------------------------------------------------
    @property
    def session_id(self) -> str:
        return str(self.attrs.get("session_id", ""))

    @property
    def kind(self) -> str:
        return str(self.attrs.get("kind", ""))

    @property
    def status(self) -> str:
        return str(self.attrs.get("status", ""))

    @property
    def metadata(self) -> dict[str, Any]:
        return dict(self.attrs.get("metadata") or {})

    @property
    def config(self) -> dict[str, Any]:
        return dict(self.attrs.get("config") or {})

    @property
    def clock(self) -> dict[str, int]:
        return dict(self.attrs.get("clock") or {})

    def monotonic_to_utc_ns(self, t_host_ns: int | np.ndarray) -> int | np.ndarray:
        """Convert host monotonic ns to UTC ns with the session's clock correlation."""
        c = self.clock
        return np.asarray(t_host_ns, dtype=np.int64) - c["monotonic_ns"] + c["utc_ns"]

    # -- streams ------------------------------------------------------------------------------
    @property
    def streams(self) -> list[str]:
        return sorted(self._stream_attrs)

    def cameras(self) -> list[str]:
        """Names of the camera streams (``cameras/<name>``)."""
        return [s.split("/", 1)[1] for s in self.streams if self._stream_attrs[s][schema.STREAM_KEY].get("role") == "camera"]

    def stream(self, path: str) -> StreamReader:
        if path not in self._stream_attrs:
            msg = f"{self.path} has no stream {path!r}; streams: {', '.join(self.streams) or 'none'}"
            raise KeyError(msg)
        return StreamReader(self, path, self._stream_attrs[path])

    def nearest(self, stream: str, t_ns: int | np.ndarray) -> np.ndarray | int:
        """Nearest-sample lookup in ``stream`` by host time (e.g. the IMU sample of each frame)."""
        return self.stream(stream).nearest(t_ns)

    def events(self) -> list[dict[str, Any]]:
        """The events stream as dicts (empty when the session recorded none)."""
        if "events" not in self._stream_attrs:
            return []
        ev = self.stream("events")
        n = len(ev)
        if n == 0:
            return []
        cols = {name: ev[name][:] for name in ev.fields}
        out = []
        for i in range(n):
            row = {name: (cols[name][i].item() if hasattr(cols[name][i], "item") else cols[name][i]) for name in cols}
            row["data"] = json.loads(row["data"]) if row.get("data") else {}
            out.append(row)
        return out
