"""Device supervision: one reader thread per device, health states, reconnect, stuck-reader restart.

Each device named in the config gets a :class:`Reader` thread that owns every call into its
driver. Health (issue 6):

- ``ok``: data flows (or, for a turntable, the last call succeeded);
- ``degraded``: the device answers but something is off: garbage counted on the line, no record for
  ``supervisor.silence_s``, repeated errors;
- ``reconnecting``: the device vanished (:class:`DeviceDisconnectedError`) or never opened; retried
  with exponential back-off (``backoff_initial_s`` doubling up to ``backoff_max_s``);
- ``failed``: ``max_attempts`` reconnects in a row failed, or the driver is not installed; still
  retried at ``backoff_max_s`` so a replugged device comes back without a restart;
- ``finished``: a recording (``replay+``/``+file``) reached its end.

A reader that stays inside one driver call for longer than ``stuck_timeout_s`` (a wedged USB
transfer) cannot be interrupted from Python, so it is abandoned: its generation is retired, the
device is closed from a helper thread, and a fresh reader thread reopens it (counted as a
``restart`` and recorded as an event).
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from phenorig.daemon.config import SupervisorSection
from phenorig.drivers.errors import (
    DeviceDisconnectedError,
    DeviceNotAvailableError,
    DeviceTimeoutError,
    DriverError,
    NoValidDataError,
)

OK, DEGRADED, RECONNECTING, FAILED, FINISHED, STOPPED, STARTING = (
    "ok",
    "degraded",
    "reconnecting",
    "failed",
    "finished",
    "stopped",
    "starting",
)
#: driver counters that mean "garbage on the line" (drivers/parsing.py ParserStats)
GARBAGE_COUNTERS = ("checksum_errors", "bytes_skipped", "parse_errors", "garbage", "malformed")

Opener = Callable[[str], Any]
EventFn = Callable[..., None]


def is_end_of_recording(exc: BaseException) -> bool:
    """Replays and files end with EOFError or a driver error whose name says so."""
    return isinstance(exc, EOFError) or "EndOf" in type(exc).__name__ or "Exhausted" in type(exc).__name__


def device_kind(url: str) -> str:
    """The ``kind`` class attribute of the driver registered for ``url``, without opening anything."""
    from phenorig.drivers.registry import driver_class, parse_url

    return str(getattr(driver_class(parse_url(url).driver), "kind", "device"))


def is_recording_url(url: str) -> bool:
    """``replay+...`` and ``...+file`` URLs play back data that must not be consumed while idle."""
    scheme = url.split("://", 1)[0].lower()
    return scheme.startswith("replay+") or scheme.endswith("+file")


class _Retired(Exception):
    """Raised inside a reader whose generation was retired (it was declared stuck)."""


@dataclass
class CaptureRequest:
    """Step-and-shoot: ``count`` framesets that arrived after ``after_ns`` (host monotonic)."""

    count: int
    after_ns: int
    frames: list[Any] = field(default_factory=list)
    done: threading.Event = field(default_factory=threading.Event)


class Reader:
    """Supervised reader of one device (base: open, reconnect, state, stuck guard)."""

    kind = "device"

    def __init__(
        self,
        name: str,
        url: str,
        *,
        config: SupervisorSection | None = None,
        opener: Opener | None = None,
        on_event: EventFn | None = None,
    ) -> None:
        self.name = name
        self.url = url
        self.config = config or SupervisorSection()
        self._opener = opener or _default_opener
        self._on_event = on_event or (lambda *a, **k: None)
        self.recording = is_recording_url(url)
        self.device: Any = None
        self.state = STARTING
        self.state_since = time.monotonic()
        self.last_error = ""
        self.reconnects = 0
        self.restarts = 0
        self.errors = 0
        self.idle_discarded = 0
        self.last_data = 0.0
        self._attempts = 0
        self._gen = 0
        self._lock = threading.RLock()  # serialises driver calls from the reader and the session
        self._call_started: float | None = None
        self._call_budget = 0.0
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._garbage_seen = 0
        self._garbage_at = 0.0
        self._disconnected_at: float | None = None
        self._ok_since = 0.0
        self._flaps = 0

    # -- lifecycle -----------------------------------------------------------------------------
    def start(self) -> Reader:
        self._spawn()
        return self

    def _spawn(self) -> None:
        gen = self._gen
        thread = threading.Thread(target=self._main, args=(gen,), name=f"reader-{self.name}", daemon=True)
        thread.start()
        self._thread = thread  # only a started thread is published: stop() may join it at once

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self._wake.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)
        self._close_device(self.device)
        self.device = None
        self._set_state(STOPPED)

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _set_state(self, state: str, error: str = "") -> None:
        if error:
            self.last_error = error
        if state != self.state:
            self.state = state
            self.state_since = time.monotonic()

    def _event(self, kind: str, message: str, **data: Any) -> None:
        with contextlib.suppress(Exception):  # noqa: BLE001 - an event sink must never kill a reader
            self._on_event(kind, message, device=self.name, **data)

    # -- guarded driver calls ------------------------------------------------------------------
    @contextlib.contextmanager
    def guard(self, budget_s: float = 0.0):  # type: ignore[no-untyped-def]
        """Hold the device lock around one driver call, with a stuck-detection budget."""
        gen = self._gen
        with self._lock:
            if gen != self._gen:
                raise _Retired
            self._call_started = time.monotonic()
            self._call_budget = budget_s
            try:
                yield self.device
            finally:
                self._call_started = None
        if gen != self._gen:
            raise _Retired

    def stuck_for(self, now: float | None = None) -> float:
        """Seconds the current call has run beyond its budget (0 when not in a call)."""
        started = self._call_started
        if started is None:
            return 0.0
        now = time.monotonic() if now is None else now
        return max(0.0, now - started - self._call_budget)

    def check_stuck(self, now: float | None = None) -> bool:
        """Restart the reader when a call is stuck for longer than ``stuck_timeout_s``."""
        stuck = self.stuck_for(now)
        if stuck <= self.config.stuck_timeout_s or self._stop.is_set():
            return False
        self._gen += 1
        self.restarts += 1
        old = self.device
        self.device = None
        self._call_started = None
        self._lock = threading.RLock()  # the stuck thread keeps the old lock; nobody waits on it
        self._set_state(RECONNECTING, f"reader stuck in a driver call for {stuck:.1f} s; restarted")
        self._event("restart", f"{self.name}: reader stuck {stuck:.1f} s in a driver call, restarted")
        threading.Thread(target=self._close_device, args=(old,), name=f"close-{self.name}", daemon=True).start()
        self._spawn()
        return True

    @staticmethod
    def _close_device(dev: Any) -> None:
        if dev is not None:
            with contextlib.suppress(Exception):  # noqa: BLE001 - closing a dead device may fail any way
                dev.close()

    # -- open / reconnect ----------------------------------------------------------------------
    def _open(self) -> None:
        self.device = self._opener(self.url)
        self._after_open()

    def _after_open(self) -> None:
        """Subclass hook: start streaming."""

    def _connect_loop(self, gen: int, *, first: bool) -> bool:
        """(Re)open with back-off until it works or we are stopped; True when open."""
        delay = self.config.backoff_initial_s
        if not first and self._flaps:
            self._stop.wait(min(delay * 2**self._flaps, self.config.backoff_max_s))
        while not self._stop.is_set() and gen == self._gen:
            try:
                with self.guard(self.config.stuck_timeout_s):
                    if not first and self.device is not None and hasattr(self.device, "reconnect"):
                        try:
                            self.device.reconnect(attempts=1, backoff_s=0.0)
                            self._after_open()
                        except NotImplementedError:
                            self._close_device(self.device)
                            self._open()
                    else:
                        self._close_device(self.device)
                        self.device = None
                        self._open()
            except _Retired:
                return False
            except DeviceNotAvailableError as exc:
                self._set_state(FAILED, str(exc))
                self._attempts += 1
            except (DriverError, OSError) as exc:
                self._attempts += 1
                state = FAILED if self._attempts >= self.config.max_attempts else RECONNECTING
                self._set_state(state, f"{type(exc).__name__}: {exc}")
            else:
                self._attempts = 0
                self.last_data = self._ok_since = time.monotonic()
                if self._disconnected_at is not None:
                    gap = time.monotonic() - self._disconnected_at
                    self.reconnects += 1
                    self._event("reconnect", f"{self.name} reconnected after a {gap:.2f} s gap", gap_s=round(gap, 3))
                    self._disconnected_at = None
                self._set_state(OK)
                return True
            self._stop.wait(delay)
            delay = min(delay * 2, self.config.backoff_max_s)
        return False

    def _disconnected(self, exc: BaseException) -> None:
        now = time.monotonic()
        # a device that fails again right after coming back is flapping: back off before the next try
        self._flaps = self._flaps + 1 if now - self._ok_since < 2 * self.config.backoff_max_s else 0
        if self._disconnected_at is None:
            self._disconnected_at = now
        self._set_state(RECONNECTING, f"{type(exc).__name__}: {exc}")
        self._event("disconnect", f"{self.name} disconnected: {exc}", error=str(exc))

    def _main(self, gen: int) -> None:
        if not self._connect_loop(gen, first=self.device is None):
            return
        while not self._stop.is_set() and gen == self._gen:
            try:
                self._step()
            except _Retired:
                return
            except DeviceDisconnectedError as exc:
                self._disconnected(exc)
                if not self._connect_loop(gen, first=False):
                    return
            except NoValidDataError as exc:
                self.errors += 1
                self._set_state(DEGRADED, str(exc))
            except DeviceTimeoutError:
                self._update_health()
            except (DriverError, OSError, EOFError) as exc:
                if is_end_of_recording(exc):
                    self._set_state(FINISHED, str(exc))
                    self._event("end", f"{self.name}: recording ended")
                    self._finished()
                    return
                self.errors += 1
                self._set_state(DEGRADED, f"{type(exc).__name__}: {exc}")
                self._stop.wait(min(0.1 * self.errors, 1.0))

    def _finished(self) -> None:
        """Subclass hook: a recording ended."""

    def _step(self) -> None:
        raise NotImplementedError

    # -- health --------------------------------------------------------------------------------
    def _garbage(self) -> int:
        dev = self.device
        if dev is None:
            return 0
        try:
            stats = dev.stats()
        except Exception:  # noqa: BLE001 - stats are informational
            return 0
        return sum(int(v) for k, v in stats.items() if k in GARBAGE_COUNTERS)

    def _update_health(self) -> None:
        now = time.monotonic()
        garbage = self._garbage()
        if garbage > self._garbage_seen:
            self._garbage_seen = garbage
            self._garbage_at = now
        if self.state in (RECONNECTING, FAILED, FINISHED, STOPPED):
            return
        silent = now - self.last_data > self.config.silence_s
        noisy = now - self._garbage_at < self.config.silence_s
        if silent:
            self._set_state(DEGRADED, f"no data for {now - self.last_data:.1f} s")
        elif noisy:
            self._set_state(DEGRADED, f"garbage on the line ({garbage} bytes/records skipped so far)")
        else:
            self._set_state(OK)

    def status(self) -> dict[str, Any]:
        stats: dict[str, Any] = {}
        if self.device is not None:
            with contextlib.suppress(Exception):  # noqa: BLE001 - stats are informational
                stats = dict(self.device.stats())
        return {
            "name": self.name,
            "url": self.url,
            "kind": self.kind,
            "state": self.state,
            "state_for_s": round(time.monotonic() - self.state_since, 1),
            "last_error": self.last_error,
            "reconnects": self.reconnects,
            "restarts": self.restarts,
            "errors": self.errors,
            "idle_discarded": self.idle_discarded,
            "counters": stats,
        }


def _default_opener(url: str) -> Any:
    from phenorig.drivers.registry import open_device

    return open_device(url)


class StreamReader(Reader):
    """IMU / total station: ``read(timeout)`` in a loop; records go to ``consumer`` during a session."""

    kind = "stream"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.consumer: Callable[[list[Any]], None] | None = None
        self.records = 0

    @property
    def record_type(self) -> Any:
        dev = self.device
        return getattr(dev, "record_type", None) if dev is not None else None

    def _step(self) -> None:
        consumer = self.consumer
        if consumer is None and self.recording:
            # a replay must not be consumed while no session records it
            self._wake.wait(self.config.read_timeout_s)
            self._wake.clear()
            self._update_health_idle()
            return
        with self.guard(self.config.read_timeout_s) as dev:
            records = dev.read(timeout=self.config.read_timeout_s)
        if records:
            self.last_data = time.monotonic()
            self.records += len(records)
            if consumer is not None:
                consumer(records)
            else:
                self.idle_discarded += len(records)
        self._update_health()

    def _update_health_idle(self) -> None:
        self.last_data = time.monotonic()
        self._update_health()


class CameraReader(Reader):
    """RGB-D camera: streams framesets to ``consumer`` or serves step-and-shoot capture requests."""

    kind = "camera"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.consumer: Callable[[Any], None] | None = None
        self.motion_consumer: Callable[[list[Any]], None] | None = None
        self.mode = "idle"  # "idle" | "stream" | "on_demand"
        self._request: CaptureRequest | None = None
        self.frames = 0
        self.ended = threading.Event()
        self.calibration: Any = None
        self.info: Any = None

    def _after_open(self) -> None:
        self.device.start()
        self.calibration = getattr(self.device, "calibration", None)
        self.info = getattr(self.device, "info", None)

    def _finished(self) -> None:
        self.ended.set()
        req = self._request
        if req is not None:
            req.done.set()

    def restart_recording(self, budget_s: float = 10.0) -> bool:
        """Play a recording from its first frame again, now; False for a live camera or a recording
        a session already read from.

        A recording played in real time runs from open whether anyone reads it or not, like a live
        camera; a continuous turntable session calls this once the turntable is at speed, because
        the recorded views show the plant turning from the first frame on: frames and angle trace
        only agree when both start together (the far end, the turntable, moves only on command).
        """
        if not self.recording or self.frames or self.device is None:
            return False
        with self.guard(budget_s) as dev:
            dev.stop()
            dev.start()
        self._event("restart_recording", f"{self.name}: recording restarted from its first frame")
        return True

    def capture_start(self, count: int) -> CaptureRequest:
        """Step-and-shoot: ask for the next ``count`` framesets that arrive after now (host clock)."""
        req = CaptureRequest(count=count, after_ns=time.monotonic_ns())
        if self.state == FINISHED:
            req.done.set()
        self._request = req
        self._wake.set()
        return req

    def capture_wait(self, req: CaptureRequest, timeout: float) -> list[Any]:
        """The framesets of ``req`` (fewer when ``timeout`` ran out or the recording ended)."""
        req.done.wait(timeout)
        if self._request is req:
            self._request = None
        return list(req.frames)

    def capture(self, count: int, timeout: float) -> list[Any]:
        return self.capture_wait(self.capture_start(count), timeout)

    def _poll_motion(self, dev: Any) -> None:
        poll = getattr(dev, "poll_motion", None)
        if poll is None:
            return
        samples = poll()
        if samples and self.motion_consumer is not None:
            self.motion_consumer(samples)

    def _step(self) -> None:
        req = self._request
        if req is not None and req.done.is_set():
            req = None
        wants_frames = req is not None or self.mode == "stream" or (self.mode == "idle" and not self.recording)
        if not wants_frames:
            self._wake.wait(self.config.read_timeout_s / 5)
            self._wake.clear()
            if self.mode == "on_demand" and self.device is not None:
                with self.guard(self.config.read_timeout_s) as dev:
                    self._poll_motion(dev)
            self.last_data = time.monotonic()
            self._update_health()
            return
        with self.guard(self.config.read_timeout_s) as dev:
            fs = dev.wait_frames(timeout=self.config.read_timeout_s)
            if self.mode != "idle":
                self._poll_motion(dev)
        if fs is None:
            self._update_health()
            return
        self.last_data = time.monotonic()
        self.frames += 1
        if req is not None:
            # a live camera may hand out a frameset exposed before the request (still moving);
            # a recording's framesets are each a distinct recorded view, none is stale
            if self.recording or fs.t_host_ns >= req.after_ns:
                req.frames.append(fs)
                if len(req.frames) >= req.count:
                    req.done.set()
        elif self.mode == "stream" and self.consumer is not None:
            self.consumer(fs)
        else:
            self.idle_discarded += 1
        self._update_health()

    def status(self) -> dict[str, Any]:
        return {**super().status(), "frames": self.frames, "mode": self.mode}


class TurntableReader(Reader):
    """Turntable: the session commands it through :meth:`call`; while idle, position is polled for health."""

    kind = "turntable"
    IDLE_POLL_S = 1.0

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.held = False  # a session owns the turntable: no idle polling
        self.last_angle_deg: float | None = None

    def call(self, method: str, *args: Any, budget_s: float = 2.0, **kwargs: Any) -> Any:
        """Call a turntable method under the device lock (raises what the driver raises)."""
        if self.device is None:
            msg = f"turntable {self.name} is not connected ({self.state}: {self.last_error or 'opening'})"
            raise DeviceDisconnectedError(msg)
        try:
            with self.guard(budget_s) as dev:
                result = getattr(dev, method)(*args, **kwargs)
        except DeviceDisconnectedError as exc:
            self._disconnected(exc)
            self._wake.set()
            raise
        self.last_data = time.monotonic()
        if self.state in (DEGRADED, STARTING):
            self._set_state(OK)
        if method == "position" and hasattr(result, "angle_deg"):
            self.last_angle_deg = float(result.angle_deg)
        return result

    def _main(self, gen: int) -> None:
        if not self._connect_loop(gen, first=True):
            return
        while not self._stop.is_set() and gen == self._gen:
            self._wake.wait(self.IDLE_POLL_S)
            self._wake.clear()
            if self._stop.is_set() or gen != self._gen:
                return
            if self.state in (RECONNECTING, FAILED):
                if not self._connect_loop(gen, first=False):
                    return
                continue
            if self.held:
                continue
            try:
                self.call("position")
            except _Retired:
                return
            except DeviceDisconnectedError:
                continue
            except (DriverError, OSError) as exc:
                self.errors += 1
                self._set_state(DEGRADED, f"{type(exc).__name__}: {exc}")


READER_TYPES: dict[str, type[Reader]] = {
    "camera": CameraReader,
    "turntable": TurntableReader,
    "imu": StreamReader,
    "totalstation": StreamReader,
}


class Rig:
    """Every device of a config, each under its own supervised reader."""

    def __init__(
        self,
        devices: dict[str, str],
        *,
        config: SupervisorSection | None = None,
        opener: Opener | None = None,
        kind_of: Callable[[str], str] = device_kind,
    ) -> None:
        self.config = config or SupervisorSection()
        self.event_sink: EventFn | None = None
        self.log: list[dict[str, Any]] = []
        self._closing = threading.Event()
        self._check_lock = threading.Lock()
        self._monitor: threading.Thread | None = None
        self.readers: dict[str, Reader] = {}
        for name, url in devices.items():
            try:
                kind = kind_of(url)
            except DeviceNotAvailableError:
                kind = "unknown"
            cls = READER_TYPES.get(kind, StreamReader)
            reader = cls(name, url, config=self.config, opener=opener, on_event=self._event)
            reader.device_kind = kind  # type: ignore[attr-defined]
            self.readers[name] = reader

    def _event(self, kind: str, message: str, **data: Any) -> None:
        self.log = [*self.log[-99:], {"t_host_ns": time.monotonic_ns(), "kind": kind, "message": message, **data}]
        sink = self.event_sink
        if sink is not None:
            sink(kind, message, **data)

    def start(self) -> Rig:
        for r in self.readers.values():
            r.start()
        self._monitor = threading.Thread(target=self._watch, name="rig-monitor", daemon=True)
        self._monitor.start()
        return self

    def _watch(self) -> None:
        """Stuck-reader checks for in-process sessions too (the daemon's main loop also calls check())."""
        while not self._closing.wait(min(1.0, self.config.stuck_timeout_s / 4)):
            self.check()

    def close(self) -> None:
        self._closing.set()
        for r in self.readers.values():
            r._stop.set()
            r._wake.set()
        for r in self.readers.values():
            r.stop()

    def check(self, now: float | None = None) -> list[str]:
        """Restart stuck readers; returns the names restarted."""
        with self._check_lock:
            return [name for name, r in self.readers.items() if r.check_stuck(now)]

    def of_type(self, cls: type[Reader]) -> dict[str, Any]:
        return {n: r for n, r in self.readers.items() if isinstance(r, cls)}

    @property
    def cameras(self) -> dict[str, CameraReader]:
        return self.of_type(CameraReader)

    @property
    def streams(self) -> dict[str, StreamReader]:
        return self.of_type(StreamReader)

    @property
    def turntable(self) -> TurntableReader | None:
        tts = list(self.of_type(TurntableReader).values())
        return tts[0] if tts else None

    def wait_ready(self, timeout: float) -> bool:
        """Wait until every reader left ``starting``; True when all are ok or degraded."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            states = [r.state for r in self.readers.values()]
            if all(s != STARTING for s in states) and all(s in (OK, DEGRADED) for s in states):
                return True
            time.sleep(0.02)
        return False

    def status(self) -> dict[str, Any]:
        return {name: r.status() for name, r in self.readers.items()}
