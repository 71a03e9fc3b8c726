"""Writing a session store: crash-safe appends into Zarr v3 (docs/store-format.md).

The commit protocol, per stream, at every flush (default at most 1 s apart):

1. grow each array's shape if needed (zarr.json replaced atomically);
2. write the pending samples' chunks (each chunk file replaced atomically by zarr's LocalStore);
3. fsync the files written since the last commit and their directories;
4. advance the stream group's ``committed`` attribute (its zarr.json replaced atomically).

Readers use only ``committed``; everything past it is invisible. A ``kill -9`` at any point
therefore leaves every committed sample intact and loses at most one flush interval. The trailing
partial chunk of each array is kept raw in memory until it fills, so rewriting it never re-encodes
already-compressed JPEG frames (no generation loss) and never reads the chunk back.
"""

from __future__ import annotations

import json
import math
import os
import re
import socket
import threading
import time
import uuid
from collections import Counter, deque
from concurrent.futures import Future, ThreadPoolExecutor
from collections.abc import Mapping
from datetime import UTC, datetime
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from phenorig.store import schema
from phenorig.store._fs import DurableStore
from phenorig.store.codecs import (
    COLOR_CODECS,
    JpegCodec,
    depth_compressors,
    jpeg_compressors,
    lossless_compressors,
    scalar_compressors,
    string_compressors,
)
from phenorig.store.errors import StoreError, StoreExistsError, StoreWriteError, StreamError

FieldSpec = tuple[str, tuple[int, ...]]
_NAME = re.compile(r"^[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*$")


def software_version() -> str:
    """The installed phenorig version (the store must not import the CLI layer for it)."""
    try:
        return importlib_metadata.version("phenorig")
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


def jsonable(value: Any) -> Any:
    """``value`` as plain JSON types; numpy scalars and arrays, paths and tuples converted.

    Raises:
        StreamError: something that has no JSON form.
    """
    try:
        return json.loads(json.dumps(value, default=_json_default))
    except (TypeError, ValueError) as exc:
        msg = f"attribute value {value!r} cannot be stored as JSON: {exc}"
        raise StreamError(msg) from None


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    msg = f"{type(obj).__name__} is not JSON serialisable"
    raise TypeError(msg)


def clock_correlation() -> dict[str, int]:
    """One monotonic<->UTC correlation: the UTC reading bracketed by two monotonic readings.

    The midpoint of the bracket is paired with UTC and half the bracket is the uncertainty, so a
    later wall-clock step (NTP) changes nothing already stamped (all samples carry monotonic time).
    """
    best: tuple[int, int, int] | None = None
    for _ in range(5):
        m0 = time.monotonic_ns()
        utc = time.time_ns()
        m1 = time.monotonic_ns()
        if best is None or m1 - m0 < best[2]:
            best = ((m0 + m1) // 2, utc, m1 - m0)
    assert best is not None
    return {"monotonic_ns": best[0], "utc_ns": best[1], "uncertainty_ns": max(1, best[2] // 2)}


class _Tail:
    """The samples of one field since the start of its current chunk, in a one-chunk numpy buffer.

    A full buffer is handed to the chunk writer whole (no copy) and a fresh one started, so memory
    per field is about one chunk plus the chunks in flight, whatever the sample rate.
    """

    def __init__(self, dtype: str, shape: tuple[int, ...], chunk: int) -> None:
        self.dtype, self.shape, self.chunk = dtype, shape, chunk
        self.start = 0  # index of the first sample in the buffer
        self.n = 0
        self._buf: Any = None

    def _fresh(self) -> Any:
        if self.dtype == "str":
            return []
        return np.empty((self.chunk, *self.shape), dtype=self.dtype)

    def push(self, values: Any, offset: int, count: int) -> int:
        """Copy up to ``count`` samples of ``values`` from ``offset``; returns how many fit."""
        if self._buf is None:
            self._buf = self._fresh()
        take = min(count, self.chunk - self.n)
        if self.dtype == "str":
            self._buf.extend(values[offset : offset + take])
        else:
            self._buf[self.n : self.n + take] = values[offset : offset + take]
        self.n += take
        return take

    @property
    def full(self) -> bool:
        return self.n == self.chunk

    def take_full(self) -> Any:
        """The full buffer, handed over; the tail moves on to the next chunk."""
        data, self._buf = self._buf, None
        self.start += self.chunk
        self.n = 0
        return np.asarray(data, dtype=str) if self.dtype == "str" else data

    def partial(self) -> Any:
        """A copy of the samples so far (the buffer stays, to be completed)."""
        if self.dtype == "str":
            return np.asarray(self._buf[: self.n], dtype=str)
        return self._buf[: self.n].copy()


class StreamWriter:
    """Appends samples to one stream; feed it from one thread (it is locked, so a flusher may join).

    Every sample has every field of the stream, plus ``t_host_ns``.
    """

    def __init__(
        self,
        session: SessionWriter,
        path: str,
        group: zarr.Group,
        fields: Mapping[str, FieldSpec],
        chunks: Mapping[str, int],
        compressors: Mapping[str, Any],
        serializers: Mapping[str, Any],
    ) -> None:
        self.path = path
        self._session = session
        self._group = group
        self._fields = dict(fields)
        self._chunk = dict(chunks)
        self._arrays: dict[str, zarr.Array] = {}
        for name, (dtype, shape) in self._fields.items():
            kwargs: dict[str, Any] = {}
            if name in serializers:
                kwargs["serializer"] = serializers[name]
            kwargs["compressors"] = compressors[name]
            if dtype != "str":
                kwargs["fill_value"] = 0
            self._arrays[name] = group.create_array(
                name,
                shape=(0, *shape),
                chunks=(self._chunk[name], *shape),
                dtype=str if dtype == "str" else np.dtype(dtype),
                config={"write_empty_chunks": True},
                **kwargs,
            )
        self._tail = {name: _Tail(dtype, shape, self._chunk[name]) for name, (dtype, shape) in self._fields.items()}
        self._capacity: dict[str, int] = dict.fromkeys(self._fields, 0)
        self._n = 0
        self._committed = 0
        self._dropped: Counter[str] = Counter()
        self._dirty_attrs = False
        self._last_commit = time.monotonic()
        self._lock = threading.RLock()
        #: chunk writes being encoded on the session's pool; waited for before any commit
        self._inflight: deque[Future[None]] = deque()

    # -- feeding -------------------------------------------------------------------------------
    @property
    def fields(self) -> dict[str, FieldSpec]:
        return dict(self._fields)

    def __len__(self) -> int:
        return self._n

    @property
    def committed(self) -> int:
        return self._committed

    def append(self, **values: Any) -> None:
        """Append one sample; every field (and ``t_host_ns``) must be given."""
        self._check_names(values)
        converted = {name: self._convert(name, values[name], ()) for name in self._fields}
        with self._lock:
            self._push(converted, 1)

    def extend(self, **values: Any) -> None:
        """Append many samples at once: each field an array with a leading sample axis."""
        self._check_names(values)
        lengths = {name: len(values[name]) for name in self._fields}
        if len(set(lengths.values())) != 1:
            msg = f"stream {self.path}: extend() got fields of different lengths {lengths}"
            raise StreamError(msg)
        count = next(iter(lengths.values()))
        converted = {name: self._convert(name, values[name], (count,)) for name in self._fields}
        with self._lock:
            self._push(converted, count)

    def _push(self, converted: dict[str, Any], count: int) -> None:
        """Move ``count`` converted samples per field into the tails, writing each chunk that fills."""
        for name, values in converted.items():
            tail = self._tail[name]
            offset = 0
            while offset < count:
                offset += tail.push(values, offset, count - offset)
                if tail.full:
                    self._write(name, full_chunks_only=True)
        self._n += count
        if time.monotonic() - self._last_commit >= self._session.flush_interval_s:
            self._flush_locked()

    def count_drop(self, n: int = 1, reason: str = "dropped") -> None:
        """Count samples that never reached the store (stored in the stream's ``dropped`` attribute)."""
        with self._lock:
            self._dropped[reason] += int(n)
            self._dirty_attrs = True

    @property
    def dropped(self) -> dict[str, int]:
        return dict(self._dropped)

    def set_attrs(self, **attrs: Any) -> None:
        """Set stream attributes (e.g. a fitted device->host clock model)."""
        clean = jsonable(attrs)
        with self._lock:
            self._group.attrs.update(clean)

    def _check_names(self, values: Mapping[str, Any]) -> None:
        self._session._raise_background_error()
        given, wanted = set(values), set(self._fields)
        if given != wanted:
            missing, extra = sorted(wanted - given), sorted(given - wanted)
            msg = f"stream {self.path}: missing fields {missing}, unknown fields {extra}; fields are {sorted(wanted)}"
            raise StreamError(msg)

    def _convert(self, name: str, value: Any, lead: tuple[int, ...]) -> Any:
        """``value`` as an array of shape ``lead + field shape`` (a list of str for text fields)."""
        dtype, shape = self._fields[name]
        if dtype == "str":
            return [str(v) for v in value] if lead else [str(value)]
        arr = np.asarray(value, dtype=dtype)
        if arr.shape != (*lead, *shape):
            got = arr.shape[len(lead):] if lead else arr.shape
            msg = f"stream {self.path}: field {name!r} has shape {got}, expected {shape}"
            raise StreamError(msg)
        return arr.reshape((1, *shape)) if not lead else arr

    # -- writing -------------------------------------------------------------------------------
    def _write(self, name: str, *, full_chunks_only: bool) -> None:
        """Write the tail of ``name`` (whole chunks only, or all of it) on the session's pool.

        Whole chunks are encoded in the background so the feeding thread never waits for a codec;
        the array is grown here first, in this thread, so writes never race a resize.
        """
        tail = self._tail[name]
        chunk = self._chunk[name]
        if full_chunks_only and not tail.full or tail.n == 0:
            return
        start = tail.start
        end = start + tail.n
        arr = self._arrays[name]
        if end > self._capacity[name]:
            grow = max(end, 2 * self._capacity[name])
            grow = math.ceil(grow / chunk) * chunk
            self._drain()  # a resize replaces zarr.json: no write of this stream may be in flight
            self._guard(lambda: arr.resize((grow, *arr.shape[1:])), name, start, end)
            self._capacity[name] = grow
        data = tail.take_full() if tail.full else tail.partial()
        store = self._session._store

        def write_and_sync() -> None:
            arr[start:end] = data
            store.sync()  # fsync in the background, so the commit under the lock has little left to do

        job = self._session._pool.submit(self._guard, write_and_sync, name, start, end)
        self._inflight.append(job)
        while len(self._inflight) > self._session.max_inflight:
            self._inflight.popleft().result()

    def _guard(self, op: Any, name: str, start: int, end: int) -> None:
        try:
            op()
        except OSError as exc:
            msg = (
                f"writing {self.path}/{name} samples {start}..{end - 1} to {self._session.path} failed: {exc}; "
                f"the store is consistent up to sample {self._committed} (the last flush)"
            )
            raise StoreWriteError(msg) from exc

    def _drain(self) -> None:
        """Wait for every chunk write in flight; re-raise the first failure."""
        while self._inflight:
            self._inflight.popleft().result()

    def flush(self) -> None:
        """Write everything pending and commit it (durable once this returns)."""
        with self._lock:
            self._flush_locked()

    def _flush_locked(self) -> None:
        self._last_commit = time.monotonic()
        if self._n == self._committed and not self._dirty_attrs:
            return
        for name in self._fields:
            self._write(name, full_chunks_only=False)
        self._drain()
        try:
            self._session._store.sync()
            self._group.attrs.update({"committed": self._n, "dropped": dict(self._dropped)})
            self._session._store.sync()
        except OSError as exc:
            msg = f"committing {self.path} in {self._session.path} failed: {exc}; committed samples: {self._committed}"
            raise StoreWriteError(msg) from exc
        self._committed = self._n
        self._dirty_attrs = False

    def _finish(self) -> None:
        """Flush, then trim arrays to the committed length so a finished store has no slack."""
        with self._lock:
            self._flush_locked()
            for name, arr in self._arrays.items():
                if arr.shape[0] != self._committed:
                    arr.resize((self._committed, *arr.shape[1:]))
                    self._capacity[name] = self._committed

    def pending_age_s(self) -> float:
        """Seconds since the last commit if samples are pending, else 0."""
        if self._n == self._committed and not self._dirty_attrs:
            return 0.0
        return time.monotonic() - self._last_commit


def _scalar_chunk(dtype: str, shape: tuple[int, ...]) -> int:
    itemsize = 64 if dtype == "str" else np.dtype(dtype).itemsize * int(np.prod(shape, dtype=np.int64))
    return int(min(1 << 20, max(1024, schema.SCALAR_CHUNK_BYTES // max(1, itemsize))))


class SessionWriter:
    """Creates one session store and its streams; a context manager that refuses existing paths.

    Leaving the ``with`` block normally marks the session ``complete``; by an exception,
    ``interrupted`` with the exception as the reason. A background thread commits streams that
    have had pending samples for longer than ``flush_interval_s``.

    Raises:
        StoreExistsError: ``path`` exists.
        StoreWriteError: the directory cannot be created or written.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        kind: str,
        metadata: Mapping[str, Any] | None = None,
        config: Mapping[str, Any] | None = None,
        session_id: str | None = None,
        flush_interval_s: float = 1.0,
        fsync: bool = True,
        autoflush: bool = True,
    ) -> None:
        if kind not in schema.SESSION_KINDS:
            msg = f"session kind {kind!r} is not one of {', '.join(schema.SESSION_KINDS)}"
            raise StreamError(msg)
        if not 0 < flush_interval_s <= 60:
            msg = f"flush_interval_s must be in (0, 60] s, got {flush_interval_s}"
            raise StreamError(msg)
        self.path = Path(path)
        if self.path.exists():
            msg = f"{self.path} exists; a session store is never overwritten — choose a new path or remove it"
            raise StoreExistsError(msg)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.mkdir()
        except OSError as exc:
            msg = f"cannot create session store {self.path}: {exc.strerror or exc}; check the directory's permissions and free space"
            raise StoreWriteError(msg) from exc
        self.flush_interval_s = float(flush_interval_s)
        #: chunk writes queued per stream before append() waits (bounds memory: ~4 chunks each)
        self.max_inflight = 4
        self._pool = ThreadPoolExecutor(max_workers=max(2, os.cpu_count() or 2), thread_name_prefix="zarr-write")
        self._store = DurableStore(self.path, fsync=fsync)
        self.session_id = session_id or uuid.uuid4().hex
        self.clock = clock_correlation()
        start = datetime.fromtimestamp(self.clock["utc_ns"] / 1e9, tz=UTC)
        self._attrs: dict[str, Any] = {
            schema.ROOT_KEY: {"schema_version": schema.SCHEMA_VERSION, "format": "phenorig-session"},
            "session_id": self.session_id,
            "kind": kind,
            "status": "open",
            "reason": "",
            "start_utc": start.isoformat(),
            "start_monotonic_ns": self.clock["monotonic_ns"],
            "stop_utc": None,
            "stop_monotonic_ns": None,
            "host": socket.gethostname(),
            "software_version": software_version(),
            "config": jsonable(dict(config or {})),
            "metadata": jsonable(dict(metadata or {})),
            "clock": self.clock,
        }
        self._lock = threading.RLock()
        try:
            self._root = zarr.open_group(store=self._store, mode="w-", attributes=self._attrs)
            self._store.sync()
        except OSError as exc:
            msg = f"cannot write session store {self.path}: {exc}"
            raise StoreWriteError(msg) from exc
        self._streams: dict[str, StreamWriter] = {}
        self._events: StreamWriter | None = None
        self._closed = False
        self._bg_error: BaseException | None = None
        self._stop = threading.Event()
        self._flusher: threading.Thread | None = None
        if autoflush:
            self._flusher = threading.Thread(target=self._flush_loop, name=f"flush-{self.path.name}", daemon=True)
            self._flusher.start()

    # -- streams -------------------------------------------------------------------------------
    @property
    def streams(self) -> dict[str, StreamWriter]:
        return dict(self._streams)

    def add_stream(
        self,
        name: str,
        fields: Mapping[str, FieldSpec],
        *,
        attrs: Mapping[str, Any] | None = None,
        chunks: Mapping[str, int] | None = None,
        compressors: Mapping[str, Any] | None = None,
        serializers: Mapping[str, Any] | None = None,
        role: str = "data",
    ) -> StreamWriter:
        """Declare a stream: ``fields`` maps names to (numpy dtype or ``"str"``, per-sample shape)."""
        self._check_open()
        if not _NAME.match(name) or any(seg in (".", "..") for seg in name.split("/")):
            msg = f"stream name {name!r} must be path segments of letters, digits, '_', '.', '-'"
            raise StreamError(msg)
        if name in self._streams:
            msg = f"stream {name!r} was already added to {self.path}"
            raise StreamError(msg)
        all_fields: dict[str, FieldSpec] = {schema.TIME_FIELD: ("i8", ())}
        for fname, (dtype, shape) in fields.items():
            if fname == schema.TIME_FIELD:
                continue
            if not re.match(r"^[A-Za-z_][A-Za-z0-9_]*$", fname):
                msg = f"stream {name!r}: field name {fname!r} must be an identifier"
                raise StreamError(msg)
            if dtype != "str":
                np.dtype(dtype)  # raises TypeError for nonsense, before anything is written
            all_fields[fname] = (dtype, tuple(int(s) for s in shape))
        chunk_map = {f: _scalar_chunk(d, s) for f, (d, s) in all_fields.items()}
        chunk_map.update(chunks or {})
        comp = {
            f: string_compressors() if d == "str" else scalar_compressors(np.dtype(d).itemsize)
            for f, (d, s) in all_fields.items()
        }
        comp.update(compressors or {})
        description = {
            "role": role,
            "fields": {f: {"dtype": d, "shape": list(s)} for f, (d, s) in all_fields.items()},
        }
        with self._lock:
            group = self._root.require_group(name)
            group.attrs.update({schema.STREAM_KEY: description, "committed": 0, "dropped": {}, **jsonable(dict(attrs or {}))})
            writer = StreamWriter(self, name, group, all_fields, chunk_map, comp, serializers or {})
            self._streams[name] = writer
        return writer

    def add_camera(
        self,
        name: str,
        *,
        color_shape: tuple[int, int, int] | None,
        depth_shape: tuple[int, int] | None,
        ir_shape: tuple[int, int] | None = None,
        calibration: Mapping[str, Any] | None = None,
        info: Mapping[str, Any] | None = None,
        color_codec: str = "jpeg",
        jpeg_quality: int = 90,
        frames_per_chunk: int = schema.FRAMES_PER_CHUNK,
        extra_fields: Mapping[str, FieldSpec] | None = None,
        attrs: Mapping[str, Any] | None = None,
    ) -> StreamWriter:
        """Declare ``cameras/<name>``: colour (RGB uint8), depth (uint16 raw units), optional IR (uint16).

        Depth is lossless (blosc lz4 + bitshuffle); colour is JPEG (``jpeg_quality``) or lossless.
        """
        if color_codec not in COLOR_CODECS:
            msg = f"camera {name!r}: colour codec {color_codec!r} is not one of {', '.join(COLOR_CODECS)}"
            raise StreamError(msg)
        fields: dict[str, FieldSpec] = dict(schema.CAMERA_FIELDS)
        chunks: dict[str, int] = {}
        compressors: dict[str, Any] = {}
        serializers: dict[str, Any] = {}
        if color_shape is not None:
            fields["color"] = ("u1", tuple(color_shape))
            chunks["color"] = frames_per_chunk
            if color_codec == "jpeg":
                serializers["color"] = JpegCodec(quality=jpeg_quality)
                compressors["color"] = jpeg_compressors()
            else:
                compressors["color"] = lossless_compressors(1)
        if depth_shape is not None:
            fields["depth"] = ("u2", tuple(depth_shape))
            chunks["depth"] = frames_per_chunk
            compressors["depth"] = depth_compressors()
        if ir_shape is not None:
            fields["ir"] = ("u2", tuple(ir_shape))
            chunks["ir"] = frames_per_chunk
            compressors["ir"] = depth_compressors()
        fields.update(extra_fields or {})
        cam_attrs = {
            "calibration": dict(calibration or {}),
            "info": dict(info or {}),
            "color_codec": color_codec if color_shape is not None else None,
            "jpeg_quality": jpeg_quality if color_codec == "jpeg" else None,
            **dict(attrs or {}),
        }
        return self.add_stream(
            f"cameras/{name}",
            fields,
            attrs=cam_attrs,
            chunks=chunks,
            compressors=compressors,
            serializers=serializers,
            role="camera",
        )

    def event(self, kind: str, message: str, **data: Any) -> None:
        """Record an event (reconnect, gap, stop reached, error) in the ``events`` stream."""
        with self._lock:
            if self._events is None:
                self._events = self.add_stream("events", schema.EVENT_FIELDS, role="events", chunks=dict.fromkeys(schema.EVENT_FIELDS, 1024) | {schema.TIME_FIELD: 1024})
            events = self._events
        events.append(
            t_host_ns=time.monotonic_ns(),
            t_utc_ns=time.time_ns(),
            kind=kind,
            message=message,
            data=json.dumps(jsonable(data)),
        )

    def set_attrs(self, **attrs: Any) -> None:
        """Update root attributes (e.g. resolved config parts known only after opening devices)."""
        clean = jsonable(attrs)
        with self._lock:
            self._attrs.update(clean)
            self._root.attrs.update(clean)

    # -- flushing and closing -----------------------------------------------------------------
    def flush(self) -> None:
        """Commit every stream now."""
        for stream in list(self._streams.values()):
            stream.flush()

    def _flush_loop(self) -> None:
        period = self.flush_interval_s / 2
        while not self._stop.wait(period):
            for stream in list(self._streams.values()):
                if stream.pending_age_s() >= self.flush_interval_s:
                    try:
                        stream.flush()
                    except StoreError as exc:  # surfaced to the feeding thread on its next call
                        self._bg_error = exc
                        return

    def _raise_background_error(self) -> None:
        if self._bg_error is not None:
            raise self._bg_error

    def _check_open(self) -> None:
        if self._closed:
            msg = f"session store {self.path} is closed"
            raise StreamError(msg)

    def close(self, status: str = "complete", reason: str = "") -> None:
        """Commit everything, trim arrays, and set the final status. Safe to call twice."""
        if self._closed:
            return
        if status not in schema.STATUSES[1:]:
            msg = f"final status must be 'complete' or 'interrupted', got {status!r}"
            raise StreamError(msg)
        self._stop.set()
        if self._flusher is not None:
            self._flusher.join()
        for stream in list(self._streams.values()):
            stream._finish()
        stop = clock_correlation()
        self.set_attrs(
            status=status,
            reason=reason,
            stop_utc=datetime.fromtimestamp(stop["utc_ns"] / 1e9, tz=UTC).isoformat(),
            stop_monotonic_ns=stop["monotonic_ns"],
        )
        self._store.sync()
        self._pool.shutdown(wait=True)
        self._closed = True

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: object) -> None:
        if self._closed:
            return
        if exc is None:
            self.close("complete")
        else:
            self.close("interrupted", reason=f"{type(exc).__name__}: {exc}")
