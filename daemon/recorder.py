"""The recorder pipeline: one bounded queue and one writer thread per stream, into the store.

Device readers only ever call :meth:`StreamSink.put`, which never blocks: compression (JPEG,
blosc) happens in the stream's writer thread and in the store's flusher, so a slow disk or a busy
encoder can never stall a device reader and make the *device* drop data we would not see.
When a queue is full the sample is dropped **and counted** per stream, with a reason; the counts
show in ``status`` and go into the store (``StreamWriter.count_drop``), so nothing is lost
silently (issue 6). Writer threads release the GIL inside zlib/blosc/libjpeg, which is what lets
two cores keep up with a D435i at 30 Hz plus the serial streams (bench/record.py).
"""

from __future__ import annotations

import queue
import threading
import time
from collections import Counter
from typing import Any

import numpy as np

from phenorig.daemon.config import RecorderSection
from phenorig.daemon.timebase import ClockFit
from phenorig.store import SessionWriter, StoreError, StreamWriter

_STOP = object()
#: samples per chunk of scalar streams (82 s of a 200 Hz IMU; ~30 MB of pending values at most)
SCALAR_CHUNK_SAMPLES = 16384
#: seconds between clock-fit attribute updates, so a SIGKILLed session still has a recent fit
CLOCK_ATTR_PERIOD_S = 10.0


class ByteBudget:
    """Raw bytes of frames queued over all cameras of a session (``recorder.camera_queue_mb``).

    One budget shared by every camera instead of a slice each: a camera whose encoder falls behind
    (a 1920x1080 Kinect v2 colour JPEG costs ~4x a 1280x720 one) may buffer what the others do not
    use, so a CPU-starved second does not overflow the most expensive stream first, while the total
    (and so RSS) stays bounded (bench/record.py)."""

    def __init__(self, limit_bytes: int) -> None:
        self.limit = int(limit_bytes)
        self.used = 0
        self.peak = 0
        self._lock = threading.Lock()

    def take(self, n: int, *, force: bool = False) -> bool:
        with self._lock:
            if not force and self.used + n > self.limit:
                return False
            self.used += n
            self.peak = max(self.peak, self.used)
            return True

    def give(self, n: int) -> None:
        with self._lock:
            self.used -= n


#: every camera may always queue this many framesets, whatever the shared byte budget says
MIN_CAMERA_QUEUE = 4


class StreamSink:
    """Bounded queue + writer thread of one store stream."""

    def __init__(
        self,
        name: str,
        writer: StreamWriter,
        *,
        maxsize: int,
        device_clock: bool,
        budget: ByteBudget | None = None,
        sample_bytes: int = 0,
    ) -> None:
        self.name = name
        self.writer = writer
        self.maxsize = maxsize
        self.budget = budget
        self.sample_bytes = int(sample_bytes)
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=maxsize)
        self._lock = threading.Lock()
        self._pending_drops: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()
        self.received = 0
        self.written = 0
        self.raw_bytes = 0
        self.high_water = 0
        self.error: str | None = None
        self.clock = ClockFit() if device_clock else None
        self._last_clock_attr = time.monotonic()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=f"write-{name}", daemon=True)
        self._thread.start()

    # -- reader side (never blocks) -------------------------------------------------------------
    def put(self, sample: dict[str, Any], wait_s: float = 0.0) -> bool:
        """Queue one sample (all fields of the stream); False when it had to be dropped (counted).

        A live device's reader never waits (``wait_s=0``): its samples would be lost in the device
        instead, uncounted. A replay's reader waits up to ``wait_s`` for room, since a recording
        played faster than real time can always wait for the writer.
        """
        with self._lock:
            self.received += 1
            if self._closed or self.error is not None:
                reason = "writer failed" if self.error else "after stop"
                self._pending_drops[reason] += 1
                self.dropped[reason] += 1
                return False
        deadline = time.monotonic() + wait_s
        if self.budget is not None and not self._take_budget(deadline):
            self.count_drop(1, "queue full")
            return False
        try:
            if wait_s > 0:
                self._queue.put(sample, timeout=max(deadline - time.monotonic(), 1e-3))
            else:
                self._queue.put_nowait(sample)
        except queue.Full:
            if self.budget is not None:
                self.budget.give(self.sample_bytes)
            self.count_drop(1, "queue full")
            return False
        depth = self._queue.qsize()
        if depth > self.high_water:
            self.high_water = depth
        return True

    def _take_budget(self, deadline: float) -> bool:
        """Room for one frame in the shared camera byte budget (a replay waits for it until ``deadline``)."""
        assert self.budget is not None
        while True:
            if self.budget.take(self.sample_bytes, force=self._queue.qsize() < MIN_CAMERA_QUEUE):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)

    def count_drop(self, n: int = 1, reason: str = "dropped") -> None:
        """Count samples lost before the store (queue full, device-side frame gaps, ...)."""
        if n <= 0:
            return
        with self._lock:
            self._pending_drops[reason] += n
            self.dropped[reason] += n

    # -- writer side ---------------------------------------------------------------------------
    def _push_drops(self) -> None:
        with self._lock:
            pending, self._pending_drops = self._pending_drops, Counter()
        for reason, n in pending.items():
            self.writer.count_drop(n, reason=reason)

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                break
            if self.budget is not None:
                self.budget.give(self.sample_bytes)  # the store copies the frame into its chunk buffer
            if self.error is not None:
                self.count_drop(1, "writer failed")
                continue
            try:
                self.writer.append(**item)
                self.written += 1
                self.raw_bytes += sum(v.nbytes for v in item.values() if isinstance(v, np.ndarray)) + 8
                if self.clock is not None and "t_device_ns" in item:
                    self.clock.add(int(item["t_device_ns"]), int(item["t_host_ns"]))
                if self._pending_drops:
                    self._push_drops()
                now = time.monotonic()
                if self.clock is not None and now - self._last_clock_attr >= CLOCK_ATTR_PERIOD_S:
                    self._last_clock_attr = now
                    self.writer.set_attrs(clock_fit=self.clock.to_dict())
            except (StoreError, OSError, ValueError, TypeError) as exc:
                self.error = f"{type(exc).__name__}: {exc}"
                self.count_drop(1, "writer failed")

    def close(self, timeout: float | None = None) -> None:
        """Stop accepting, write everything queued, store drop counts and the clock fit."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._queue.put(_STOP)
        self._thread.join(timeout)
        if self.error is None:
            try:
                self._push_drops()
                if self.clock is not None and self.clock.samples:
                    self.writer.set_attrs(clock_fit=self.clock.to_dict())
            except (StoreError, OSError) as exc:
                self.error = f"{type(exc).__name__}: {exc}"

    @property
    def queued(self) -> int:
        return self._queue.qsize()

    def status(self) -> dict[str, Any]:
        return {
            "received": self.received,
            "written": self.written,
            "queued": self.queued,
            "queue_max": self.maxsize,
            "high_water": self.high_water,
            "dropped": dict(self.dropped),
            "dropped_total": sum(self.dropped.values()),
            "error": self.error,
        }


class Recorder:
    """All the sinks of one session store, plus its events."""

    def __init__(self, writer: SessionWriter, config: RecorderSection | None = None) -> None:
        self.writer = writer
        self.config = config or RecorderSection()
        self.sinks: dict[str, StreamSink] = {}
        self.camera_budget = ByteBudget(int(self.config.camera_queue_mb * 1e6))
        self._events_lock = threading.Lock()
        self.events: list[dict[str, Any]] = []

    def stream(
        self, name: str, fields: dict[str, tuple[str, tuple[int, ...]]], *, attrs: dict[str, Any] | None = None
    ) -> StreamSink:
        # the store keeps a stream's unfilled chunk in memory as one Python object per value; its
        # default scalar chunk (4 MB of int64 = 524288 samples, 44 min of a 200 Hz IMU) would hold
        # ~1 GB there, so the recorder bounds it (bench/record.py: RSS flat)
        chunks = dict.fromkeys(["t_host_ns", *fields], SCALAR_CHUNK_SAMPLES)
        w = self.writer.add_stream(name, fields, attrs=attrs, chunks=chunks)
        sink = StreamSink(name, w, maxsize=self.config.stream_queue, device_clock="t_device_ns" in fields)
        self.sinks[name] = sink
        return sink

    def camera(self, name: str, **kwargs: Any) -> StreamSink:
        kwargs.setdefault("color_codec", self.config.color_codec)
        kwargs.setdefault("jpeg_quality", self.config.jpeg_quality)
        w = self.writer.add_camera(name, **kwargs)
        frame_bytes = sum(
            int(np.prod(shape)) * (1 if key == "color_shape" else 2)
            for key in ("color_shape", "depth_shape", "ir_shape")
            if (shape := kwargs.get(key)) is not None
        )
        maxsize = max(MIN_CAMERA_QUEUE, self.config.camera_queue)
        sink = StreamSink(f"cameras/{name}", w, maxsize=maxsize, device_clock=True, budget=self.camera_budget,
                          sample_bytes=frame_bytes)
        self.sinks[sink.name] = sink
        return sink

    def event(self, kind: str, message: str, **data: Any) -> None:
        """Record an event in the store (thread-safe; events are rare, so written directly)."""
        with self._events_lock:
            self.events.append({"t_host_ns": time.monotonic_ns(), "kind": kind, "message": message, **data})
            self.writer.event(kind, message, **data)

    @property
    def failed(self) -> str | None:
        """The first writer error, if any: the session must stop (store consistent to its last flush)."""
        for sink in self.sinks.values():
            if sink.error:
                return f"{sink.name}: {sink.error}"
        return None

    def dropped_total(self) -> int:
        return sum(sum(s.dropped.values()) for s in self.sinks.values())

    def status(self) -> dict[str, Any]:
        return {name: sink.status() for name, sink in self.sinks.items()}

    def close(self) -> dict[str, Any]:
        """Drain every queue into the store; returns the final per-stream status."""
        for sink in self.sinks.values():
            sink.close()
        return self.status()
