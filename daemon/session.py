"""Sessions: turntable step-and-shoot and continuous recording, into one store each.

The same :class:`Session` runs inside the daemon (on a control request, in a thread) and
in-process (``phenorig acquire``). It borrows the rig's supervised readers, declares one store
stream per device, attaches the recorder's queues to the readers, runs the kind's procedure and
always closes the store: ``complete``, or ``interrupted`` with the reason.

- **turntable** (step-and-shoot): home if needed, then per stop: ``move_to``, ``wait_idle``, settle,
  capture K framesets per camera (all cameras at once), each stored with the commanded and the
  reported angle and the stop index. Defaults: 60 stops of 6 deg (seed 001 §2.1).
- **continuous**: the turntable rotates at ``speed_deg_s`` (0: a moving platform, seed 003 §2.1 /
  seed 004 §2.1 — cameras + total station + IMU) while every stream records; ends by duration, by
  frame count, on request, or when the recordings being replayed end. With a turntable the
  cameras stream once it turns at the commanded speed (spin-up polled into the ``turntable``
  stream), so every frame is of a constant-speed sweep and its angle is the turntable stream
  interpolated at the frame's host time; a camera *recording* is played from its first frame at
  that moment (its views turn from the first frame on). A row session's store carries the
  ``[platform]`` geometry (config) and the plant ids in row order (metadata ``plants``, from the
  request or ``[session] plants``).

Failure handling (issue 6): a turntable stall or error stops the turntable and ends the store
``interrupted`` with the reason; a camera unplug is reconnected by the supervisor and the gap is an
event; garbage on a serial line is counted by the driver and the session goes on; low disk ends
the session cleanly.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from phenorig.daemon.config import SAFE_NAME, Config, plant_list_problem
from phenorig.daemon.disk import DiskMonitor, UsageFn, free_bytes, require_free
from phenorig.daemon.errors import InvalidNameError, SessionError
from phenorig.daemon.recorder import Recorder, StreamSink
from phenorig.daemon.supervisor import DEGRADED, FINISHED, OK, STARTING, CameraReader, Rig, StreamReader
from phenorig.drivers.errors import DriverError
from phenorig.store import SessionWriter, StoreError

_SAFE_NAME = SAFE_NAME
KINDS = ("turntable", "continuous")
#: a replay's reader waits this long for queue room before a sample counts as dropped
REPLAY_WAIT_S = 10.0
#: spin-up of a continuous turntable session: speed estimated over this window, to this tolerance
SPIN_UP_WINDOW_NS = 100_000_000
SPIN_UP_TOLERANCE = 0.03
MOTION_FIELDS = {"t_device_ns": ("i8", ()), "frame_number": ("i8", ()), "xyz": ("f8", (3,))}
#: bits of a camera stream's ``missing`` field: images the device did not deliver in that frameset
MISSING_BITS = {"color": 1, "depth": 2, "ir": 4}


def validate_name(what: str, value: str) -> str:
    """A plant id or campaign becomes one path component: no separators, no ``..``, no leading dot."""
    if not isinstance(value, str) or not value:
        msg = f"{what} must not be empty; give e.g. --plant A1 --campaign greenhouse-2026"
        raise InvalidNameError(msg, reason="invalid name")
    if "/" in value or "\\" in value or ".." in value or not _SAFE_NAME.match(value):
        msg = (
            f"{what} {value!r} is not a safe name: use 1-64 letters, digits, '_', '.', '+', '-', "
            "starting with a letter or digit, without '/', '\\' or '..'"
        )
        raise InvalidNameError(msg, reason="invalid name")
    return value


def store_path(data_root: str | Path, campaign: str, plant_id: str, when: datetime | None = None) -> Path:
    """``<data_root>/<campaign>/<UTC timestamp>_<plant>.zarr`` (a suffix keeps it unique)."""
    validate_name("campaign", campaign)
    validate_name("plant id", plant_id)
    when = when or datetime.now(UTC)
    base = Path(data_root) / campaign / f"{when.strftime('%Y%m%dT%H%M%SZ')}_{plant_id}"
    path, n = base.with_name(base.name + ".zarr"), 1
    while path.exists():
        n += 1
        path = base.with_name(f"{base.name}-{n}.zarr")
    return path


@dataclass(frozen=True)
class SessionRequest:
    """What to record; ``None`` fields take the config's value (``[session]``, ``[turntable]``, ...)."""

    kind: str | None = None
    plant_id: str = "plant"
    genotype: str | None = None
    campaign: str | None = None
    operator: str | None = None
    notes: str | None = None
    stops: int | None = None
    step_deg: float | None = None
    settle_s: float | None = None
    frames_per_stop: int | None = None
    speed_deg_s: float | None = None
    duration_s: float | None = None
    frames: int | None = None
    #: a row session's plant ids in row order (overrides ``[session] plants``), optional genotypes
    plants: tuple[str, ...] | list[str] | str | None = None
    genotypes: tuple[str, ...] | list[str] | str | None = None
    out: str | None = None  # overrides daemon.data_root

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SessionRequest:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            msg = f"unknown session option(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}"
            raise SessionError(msg, reason="bad request")
        return cls(**{k: v for k, v in d.items() if v is not None})

    def resolve(self, cfg: Config) -> SessionPlan:
        s, t, c = cfg.session, cfg.turntable, cfg.continuous
        kind = self.kind or s.kind
        if kind not in KINDS:
            msg = f"session kind {kind!r} is not one of {', '.join(KINDS)}"
            raise SessionError(msg, reason="bad request")
        plan = SessionPlan(
            kind=kind,
            plant_id=validate_name("plant id", self.plant_id),
            genotype=self.genotype if self.genotype is not None else s.genotype,
            campaign=validate_name("campaign", self.campaign if self.campaign is not None else s.campaign),
            operator=self.operator if self.operator is not None else s.operator,
            notes=self.notes if self.notes is not None else s.notes,
            stops=int(self.stops if self.stops is not None else t.stops),
            step_deg=float(self.step_deg if self.step_deg is not None else t.step_deg),
            start_deg=t.start_deg,
            settle_s=float(self.settle_s if self.settle_s is not None else t.settle_s),
            frames_per_stop=int(self.frames_per_stop if self.frames_per_stop is not None else t.frames_per_stop),
            home=t.home,
            move_timeout_s=t.move_timeout_s,
            capture_timeout_s=t.capture_timeout_s,
            speed_deg_s=float(self.speed_deg_s if self.speed_deg_s is not None else c.speed_deg_s),
            duration_s=float(self.duration_s if self.duration_s is not None else c.duration_s),
            frames=int(self.frames if self.frames is not None else c.frames),
            turntable_poll_hz=c.turntable_poll_hz,
            data_root=self.out or cfg.daemon.data_root,
        )
        plants, genotypes = self._plants(cfg, kind)
        plan = replace(plan, plants=plants, genotypes=genotypes)
        if plan.stops < 1 or plan.frames_per_stop < 1 or plan.settle_s < 0:
            msg = f"stops ({plan.stops}) and frames per stop ({plan.frames_per_stop}) must be >= 1, settle >= 0"
            raise SessionError(msg, reason="bad request")
        if plan.duration_s < 0 or plan.frames < 0:
            msg = "duration and frames must be >= 0 (0: no limit)"
            raise SessionError(msg, reason="bad request")
        return plan

    def _plants(self, cfg: Config, kind: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """The row's plant list: the request's, else ``[session] plants`` (continuous sessions only)."""
        given = self.plants is not None
        plants = _str_list(self.plants) if given else tuple(cfg.session.plants)
        if self.genotypes is not None:
            genotypes = _str_list(self.genotypes)
        else:
            genotypes = tuple(cfg.session.genotypes) if not given else ()
        if kind != "continuous":
            if given and plants:
                msg = ("plants lists the plants along a row (a continuous session); a turntable session records "
                       "one plant: give it as plant_id")
                raise SessionError(msg, reason="bad request")
            return (), ()
        problem = plant_list_problem(plants, genotypes)
        if problem is not None:
            where = f"session option {problem[0]!r}" if given else f"config key 'session.{problem[0]}'"
            msg = f"{where}: {problem[1]}"
            raise SessionError(msg, reason="bad request")
        return plants, genotypes


@dataclass(frozen=True)
class SessionPlan:
    """A fully resolved session; stored in the store's ``config.session_plan``."""

    kind: str
    plant_id: str
    genotype: str
    campaign: str
    operator: str
    notes: str
    stops: int
    step_deg: float
    start_deg: float
    settle_s: float
    frames_per_stop: int
    home: str
    move_timeout_s: float
    capture_timeout_s: float
    speed_deg_s: float
    duration_s: float
    frames: int
    turntable_poll_hz: float
    data_root: str
    plants: tuple[str, ...] = ()
    genotypes: tuple[str, ...] = ()

    @property
    def metadata(self) -> dict[str, Any]:
        """Store metadata; a row session adds ``plants`` (ids in row order, the analysis names the
        plants it splits off the row by it) and ``genotypes`` (one per plant) when given."""
        md: dict[str, Any] = {
            "plant_id": self.plant_id,
            "genotype": self.genotype,
            "campaign": self.campaign,
            "operator": self.operator,
            "notes": self.notes,
        }
        if self.plants:
            md["plants"] = list(self.plants)
        if self.genotypes:
            md["genotypes"] = list(self.genotypes)
        return md


@dataclass
class SessionResult:
    path: str
    status: str
    reason: str
    kind: str
    plant_id: str
    elapsed_s: float
    streams: dict[str, Any] = field(default_factory=dict)
    events: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class _Abort(Exception):
    def __init__(self, reason: str, status: str = "interrupted") -> None:
        super().__init__(reason)
        self.reason = reason
        self.status = status


class Session:
    """One recording session on a running :class:`Rig`."""

    def __init__(
        self,
        rig: Rig,
        config: Config,
        request: SessionRequest,
        *,
        usage: UsageFn = free_bytes,
        on_progress: Callable[[dict[str, Any]], None] | None = None,
        ready_timeout_s: float = 15.0,
        extra_config: dict[str, Any] | None = None,
    ) -> None:
        self.rig = rig
        self.config = config
        self.plan = request.resolve(config)
        #: provenance the caller adds to the store's config (``phenorig demo``: the simulator spec
        #: under ``sim``); it may not shadow a daemon config section
        self.extra_config = dict(extra_config or {})
        clash = sorted(set(self.extra_config) & {*config.to_dict(), "session_plan", "charuco"})
        if clash:
            msg = f"extra store config key(s) {', '.join(clash)} would replace the daemon config's own; use another key"
            raise SessionError(msg, reason="bad request")
        self.usage = usage
        self.on_progress = on_progress
        self.ready_timeout_s = ready_timeout_s
        self.state = "created"
        self.path: Path | None = None
        self.started = time.monotonic()
        self.progress: dict[str, Any] = {"kind": self.plan.kind, "plant_id": self.plan.plant_id}
        self.result: SessionResult | None = None
        self._stop = threading.Event()
        self._stop_reason = ""
        self._stop_status = "interrupted"
        self.recorder: Recorder | None = None
        self._cam_sinks: dict[str, StreamSink] = {}
        self._motion_sinks: dict[str, StreamSink] = {}
        self._tt_sink: StreamSink | None = None
        self._device_drops: dict[str, int] = {}
        self._motion_lock = threading.Lock()

    # -- control -------------------------------------------------------------------------------
    def request_stop(self, reason: str = "stop requested", *, status: str | None = None) -> None:
        """Ask the session to end at the next check; a continuous session so ended is ``complete``."""
        if not self._stop.is_set():
            self._stop_reason = reason
            self._stop_status = status or ("complete" if self.plan.kind == "continuous" else "interrupted")
            self._stop.set()

    def _sleep(self, seconds: float) -> None:
        if self._stop.wait(seconds):
            raise _Abort(self._stop_reason, self._stop_status)

    def _check(self, disk: DiskMonitor) -> None:
        if self._stop.is_set():
            raise _Abort(self._stop_reason, self._stop_status)
        if disk.low():
            free = (disk.last_free or 0) / 1e9
            raise _Abort(f"disk space low: {free:.2f} GB free, below daemon.min_free_gb = {disk.min_bytes / 1e9:.2f} GB")
        assert self.recorder is not None
        failed = self.recorder.failed
        if failed:
            raise _Abort(f"store write failed: {failed}")

    def _report(self, **updates: Any) -> None:
        p = dict(self.progress)  # replaced, never mutated: the control thread reads it concurrently
        p.update(updates, state=self.state, elapsed_s=round(time.monotonic() - self.started, 2))
        if self.recorder is not None:
            p["dropped"] = self.recorder.dropped_total()
            p["written"] = {k: s.written for k, s in list(self.recorder.sinks.items())}
            p["samples"] = sum(p["written"].values())
        self.progress = p
        if self.on_progress is not None:
            with contextlib.suppress(Exception):  # noqa: BLE001 - a progress printer must not end a session
                self.on_progress(dict(p))

    # -- preparation ---------------------------------------------------------------------------
    def _usable(self, readers: dict[str, Any]) -> dict[str, Any]:
        return {n: r for n, r in readers.items() if r.state in (OK, DEGRADED) and r.device is not None}

    def _prepare(self) -> None:
        plan = self.plan
        require_free(plan.data_root, self.config.min_free_bytes, usage=self.usage)
        # wait for devices still opening; one that is reconnecting or failed is left out (and listed)
        deadline = time.monotonic() + self.ready_timeout_s
        while any(r.state == STARTING for r in self.rig.readers.values()) and time.monotonic() < deadline:
            if self._stop.wait(0.05):
                raise SessionError("session stopped before it started", reason=self._stop_reason)
        not_ready = {n: f"{r.state} ({r.last_error})" for n, r in self.rig.readers.items() if r.state not in (OK, DEGRADED)}
        cams = self._usable(self.rig.cameras)
        tt = self.rig.turntable
        if plan.kind == "turntable":
            if tt is None or tt.state not in (OK, DEGRADED):
                state = "none configured" if tt is None else f"{tt.state}: {tt.last_error}"
                msg = f"a turntable session needs a working turntable ({state}); add one under [devices] or fix its link"
                raise SessionError(msg, reason="no turntable")
            if not cams:
                msg = f"a turntable session needs at least one working camera; device states: {not_ready or 'no cameras'}"
                raise SessionError(msg, reason="no camera")
        elif not cams and not self._usable(self.rig.streams):
            msg = f"nothing to record: no device is working ({not_ready or 'no devices configured'})"
            raise SessionError(msg, reason="no devices")
        if not_ready:
            self.progress["devices_not_ready"] = not_ready

    def _declare(self, rec: Recorder) -> None:
        # which images of a frameset the device did not deliver (store-format.md "missing"): the
        # array slot is then zeros, and analysis must not mistake a black colour image for data
        extras: dict[str, Any] = {"missing": ("u1", ())}
        if self.plan.kind == "turntable":
            extras.update(angle_deg=("f8", ()), commanded_deg=("f8", ()), stop_index=("i4", ()))
        for name, cam in self._usable(self.rig.cameras).items():
            cal = cam.calibration
            info = cam.info
            kwargs: dict[str, Any] = {
                "color_shape": (cal.color.height, cal.color.width, 3),
                "depth_shape": (cal.depth.height, cal.depth.width),
                "ir_shape": (cal.ir.height, cal.ir.width) if cal.ir is not None else None,
                "calibration": cal.to_dict(),
                "info": info.to_dict() if info is not None else {},
                "attrs": {"url": cam.url},
            }
            kwargs["extra_fields"] = extras
            self._cam_sinks[name] = rec.camera(name, **kwargs)
            self._device_drops[name] = _video_drops(cam.device.stats())
        for name, reader in self._usable(self.rig.streams).items():
            rtype = reader.record_type
            if rtype is None:
                continue
            kind = getattr(reader, "device_kind", "imu")
            others = [r for r in self.rig.streams.values() if getattr(r, "device_kind", "") == kind]
            stream = f"imu/{name}" if kind != "totalstation" else ("totalstation" if len(others) == 1 else f"totalstation/{name}")
            sink = rec.stream(stream, dict(rtype.FIELDS), attrs={"url": reader.url, "device": name})
            reader.consumer = _record_consumer(sink, REPLAY_WAIT_S if reader.recording else 0.0)

    def _warn_platform(self, rec: Recorder) -> None:
        """A platform session with a total station needs ``[platform]`` to become camera poses
        (analysis/reconstruct/platform.py); record it anyway, but say so in the store and progress."""
        if self.plan.kind != "continuous" or self.config.platform.configured:
            return
        if not any(getattr(r, "device_kind", "") == "totalstation" for r in self._usable(self.rig.streams).values()):
            return
        msg = ("no [platform] geometry in the config: the analysis cannot turn the total-station prism track into "
               "camera poses; add platform.prism_lever_m and platform.cam2platform (or camera_lever_m + "
               "boresight_rpy_deg) to the daemon config")
        rec.event("config_warning", msg, key="platform")
        self.progress["warnings"] = [msg]

    def _turntable_sink(self, rec: Recorder, sample: Any) -> StreamSink:
        if self._tt_sink is None:
            spec = dict(type(sample).FIELDS)
            spec["stop_index"] = ("i4", ())
            tt = self.rig.turntable
            self._tt_sink = rec.stream("turntable", spec, attrs={"url": tt.url if tt else "", "device": tt.name if tt else ""})
        return self._tt_sink

    def _put_turntable(self, samples: list[Any], stop_index: int) -> None:
        if not samples or self.recorder is None:
            return
        sink = self._turntable_sink(self.recorder, samples[0])
        for s in samples:
            sink.put({**s.to_fields(), "stop_index": stop_index})

    def _motion(self, cam: str) -> Callable[[list[Any]], None]:
        reader0 = self.rig.readers.get(cam)
        wait = REPLAY_WAIT_S if reader0 is not None and reader0.recording else 0.0

        def consume(samples: list[Any]) -> None:
            assert self.recorder is not None
            for m in samples:
                key = f"cameras/{cam}/{m.stream}"
                sink = self._motion_sinks.get(key)
                if sink is None:
                    with self._motion_lock:
                        sink = self._motion_sinks.get(key)
                        if sink is None:
                            sink = self.recorder.stream(key, MOTION_FIELDS, attrs={"units": "m/s^2" if m.stream == "accel" else "rad/s"})
                            self._motion_sinks[key] = sink
                sink.put(
                    {"t_host_ns": m.t_host_ns, "t_device_ns": m.t_device_ns, "frame_number": m.frame_number, "xyz": np.asarray(m.xyz, dtype=np.float64)},
                    wait_s=wait,
                )
            reader = self.rig.readers.get(cam)
            dev = reader.device if reader is not None else None
            if dev is not None:
                stats = dev.stats()
                for kind in ("accel", "gyro"):
                    key = f"cameras/{cam}/{kind}"
                    n = int(stats.get(f"drops_{kind}", 0))
                    before = self._device_drops.setdefault(key, n)
                    if n > before and key in self._motion_sinks:
                        self._motion_sinks[key].count_drop(n - before, "device frame gap")
                    self._device_drops[key] = n

        return consume

    def _frame_fields(self, name: str, cam: CameraReader, fs: Any, **extras: Any) -> dict[str, Any]:
        sink = self._cam_sinks[name]
        dev = cam.device
        if dev is not None:  # frame-number gaps the driver saw are drops too (nothing silently lost)
            drops = _video_drops(dev.stats())
            before = self._device_drops.get(name, drops)
            if drops > before:
                sink.count_drop(drops - before, "device frame gap")
            self._device_drops[name] = drops
        fields_ = sink.writer.fields
        out: dict[str, Any] = {"t_host_ns": fs.t_host_ns, "t_device_ns": fs.t_device_ns, "frame_number": fs.frame_number}
        missing = 0
        for key, bit in MISSING_BITS.items():
            if key in fields_:
                value = getattr(fs, key)
                if value is None:
                    missing |= bit
                    value = np.zeros(fields_[key][1], dtype=fields_[key][0])
                out[key] = value
        out["missing"] = missing
        out.update(extras)
        return out

    # -- running -------------------------------------------------------------------------------
    def run(self) -> SessionResult:
        """Record the session; always returns a result (raises only when it could not start)."""
        plan = self.plan
        self.state = "preparing"
        self._prepare()
        self.path = store_path(plan.data_root, plan.campaign, plan.plant_id)
        cfg = {**self.config.to_dict(), **self.extra_config}
        cfg["session_plan"] = asdict(plan)
        board = self.config.turntable.board()
        if board is not None:  # where the analysis looks for the plate's board (reconstruct/pipeline.py)
            cfg["charuco"] = board
        status, reason = "complete", ""
        disk = DiskMonitor(plan.data_root, self.config.min_free_bytes, interval_s=self.config.daemon.disk_check_interval_s, usage=self.usage)
        self.state = "recording"
        self.started = time.monotonic()
        self._report(path=str(self.path))
        try:
            writer = SessionWriter(self.path, kind=plan.kind, metadata=plan.metadata, config=cfg, flush_interval_s=self.config.recorder.flush_interval_s)
        except StoreError as exc:
            raise SessionError(f"cannot create the session store: {exc}", reason="store") from exc
        rec = self.recorder = Recorder(writer, self.config.recorder)
        try:
            self._declare(rec)
            self.rig.event_sink = rec.event
            rec.event("session_start", f"{plan.kind} session of plant {plan.plant_id} started", plan=asdict(plan))
            self._warn_platform(rec)
            if plan.kind == "turntable":
                self._run_turntable(rec, disk)
            else:
                self._run_continuous(rec, disk)
        except _Abort as exc:
            status, reason = exc.status, exc.reason
        except (DriverError, OSError) as exc:
            status, reason = "interrupted", f"{type(exc).__name__}: {exc}"
        except BaseException as exc:  # noqa: BLE001 - the store must be closed whatever happened
            status, reason = "interrupted", f"{type(exc).__name__}: {exc}"
            self._finish(writer, rec, status, reason)
            raise
        self._finish(writer, rec, status, reason)
        assert self.result is not None
        return self.result

    def _finish(self, writer: SessionWriter, rec: Recorder, status: str, reason: str) -> None:
        self.state = "stopping"
        self._report()
        for reader in self.rig.streams.values():
            reader.consumer = None
        for cam in self.rig.cameras.values():
            cam.mode = "idle"
            cam.consumer = None
            cam.motion_consumer = None
        tt = self.rig.turntable
        if tt is not None:
            if tt.device is not None:
                with contextlib.suppress(Exception):  # noqa: BLE001 - the samples are informational
                    self._put_turntable(tt.device.drain_samples(), -1)
            tt.held = False
        with contextlib.suppress(StoreError, OSError):
            rec.event("session_end", f"session {status}" + (f": {reason}" if reason else ""), status=status, reason=reason)
        self.rig.event_sink = None
        streams = rec.close()
        for name, sink in rec.sinks.items():
            device = name.split("/")[1] if name.startswith(("cameras/", "imu/", "totalstation/")) else None
            reader = self.rig.readers.get(device or "") or (tt if name == "turntable" else None)
            if name == "totalstation" and reader is None:
                reader = next(iter(r for r in self.rig.streams.values() if getattr(r, "device_kind", "") == "totalstation"), None)
            if reader is not None and reader.device is not None and not name.endswith(("/accel", "/gyro")):
                with contextlib.suppress(Exception):  # noqa: BLE001 - counters are informational
                    sink.writer.set_attrs(device_counters=dict(reader.device.stats()), device_status=reader.status())
        if rec.failed and status == "complete":
            status, reason = "interrupted", f"store write failed: {rec.failed}"
        try:
            writer.close(status, reason)
        except StoreError as exc:
            status, reason = "interrupted", f"{reason}; closing the store failed: {exc}"
        self.state = status
        self.result = SessionResult(
            path=str(self.path),
            status=status,
            reason=reason,
            kind=self.plan.kind,
            plant_id=self.plan.plant_id,
            elapsed_s=round(time.monotonic() - self.started, 2),
            streams=streams,
            events=list(rec.events),
        )
        self._report(status=status, reason=reason)

    def _turntable_call(self, method: str, *args: Any, budget_s: float = 2.0, **kwargs: Any) -> Any:
        tt = self.rig.turntable
        assert tt is not None
        try:
            return tt.call(method, *args, budget_s=budget_s, **kwargs)
        except DriverError as exc:
            self._stop_turntable()
            raise _Abort(f"turntable {tt.name}: {type(exc).__name__}: {exc}") from exc

    def _stop_turntable(self) -> None:
        tt = self.rig.turntable
        if tt is not None and tt.device is not None:
            with contextlib.suppress(Exception):  # noqa: BLE001 - best effort on an already failing stage
                tt.call("stop", budget_s=10.0)

    def _home_if_needed(self) -> None:
        plan = self.plan
        if plan.home == "never":
            return
        if plan.home == "always" or self._turntable_call("needs_homing"):
            self.state = "homing"
            self._report()
            assert self.recorder is not None
            self.recorder.event("home", "homing the turntable")
            self._turntable_call("home", timeout=plan.move_timeout_s * 2, budget_s=plan.move_timeout_s * 2)

    def _run_turntable(self, rec: Recorder, disk: DiskMonitor) -> None:
        plan = self.plan
        tt = self.rig.turntable
        assert tt is not None
        tt.held = True
        cams = {n: self.rig.readers[n] for n in self._cam_sinks}
        for cam in cams.values():
            cam.mode = "on_demand"
            cam.motion_consumer = self._motion(cam.name)
        self._home_if_needed()
        self.state = "recording"
        captured = 0
        missed = 0
        for i in range(plan.stops):
            self._check(disk)
            target = plan.start_deg + i * plan.step_deg
            self._report(stop=i, stops=plan.stops, target_deg=target, phase="moving")
            self._turntable_call("move_to", target)
            self._turntable_call("wait_idle", timeout=plan.move_timeout_s, budget_s=plan.move_timeout_s)
            self._sleep(plan.settle_s)
            pos = self._turntable_call("position")
            self._put_turntable(tt.device.drain_samples() if tt.device is not None else [pos], i)
            self._report(phase="capturing", angle_deg=round(pos.angle_deg, 3))
            requests = {n: c.capture_start(plan.frames_per_stop) for n, c in cams.items()}
            for name, req in requests.items():
                frames = cams[name].capture_wait(req, plan.capture_timeout_s)
                for fs in frames:
                    self._cam_sinks[name].put(
                        self._frame_fields(name, cams[name], fs, angle_deg=pos.angle_deg, commanded_deg=target, stop_index=i),
                        wait_s=REPLAY_WAIT_S if cams[name].recording else 0.0,
                    )
                captured += len(frames)
                if len(frames) < plan.frames_per_stop:
                    missed += plan.frames_per_stop - len(frames)
                    state = cams[name].state
                    rec.event(
                        "capture_missed",
                        f"{name}: {len(frames)} of {plan.frames_per_stop} framesets at stop {i} ({state})",
                        device=name,
                        stop_index=i,
                        state=state,
                    )
            self._report(captured=captured, missed=missed)
            if cams and all(c.state == FINISHED for c in cams.values()) and i < plan.stops - 1:
                raise _Abort(f"the camera recording(s) ended after stop {i} of {plan.stops}")
        self._report(phase="done")

    def _run_continuous(self, rec: Recorder, disk: DiskMonitor) -> None:
        plan = self.plan
        tt = self.rig.turntable
        rotating = tt is not None and tt.state in (OK, DEGRADED) and plan.speed_deg_s != 0
        cams = {n: self.rig.readers[n] for n in self._cam_sinks}
        # every replay this session records (its sink set a consumer), usable or not: a short one
        # can reach its end (FINISHED) before this line, and leaving it out would make the session
        # wait for it forever
        replays = [r for r in self.rig.streams.values() if r.recording and r.consumer is not None]
        for r in self.rig.streams.values():  # replays held while idle start now (consumers are set)
            r._wake.set()
        if not rotating:
            self._stream_cameras(cams)
        if tt is not None and tt.state in (OK, DEGRADED):
            tt.held = True
            if rotating:
                self._home_if_needed()
                self.state = "recording"
                self._turntable_call("rotate", plan.speed_deg_s)
                rec.event("rotate", f"turntable rotating at {plan.speed_deg_s} deg/s")
                self._spin_up(rec, disk)
                # the views of a recording turn from its first frame on: it starts now, at speed
                for name, cam in cams.items():
                    if cam.recording and cam.restart_recording():
                        rec.event("recording_start", f"{name}: recording played from its first frame with the turntable at speed", device=name)
                self._stream_cameras(cams)
        recordings = [r for r in cams.values() if r.recording] or replays
        period = 1.0 / plan.turntable_poll_hz
        first_cam = next(iter(self._cam_sinks.values()), None)
        t0 = time.monotonic()
        try:
            while True:
                self._check(disk)
                elapsed = time.monotonic() - t0
                frames = first_cam.received if first_cam is not None else 0
                self._report(frames=frames, duration_s=plan.duration_s, phase="recording")
                if plan.duration_s and elapsed >= plan.duration_s:
                    break
                if plan.frames and first_cam is not None and frames >= plan.frames:
                    break
                if recordings and all(r.state == FINISHED for r in recordings):
                    rec.event("recording_end", "every replayed recording reached its end")
                    break
                if tt is not None and tt.held and tt.device is not None:
                    self._turntable_call("position")
                    self._put_turntable(tt.device.drain_samples(), -1)
                self._sleep(period)
        except _Abort as exc:
            if exc.status == "complete":
                rec.event("stop", f"stopped on request: {exc.reason}")
            raise
        finally:
            for cam in cams.values():
                cam.mode = "idle"
            if rotating:
                self._stop_turntable()
        self._report(phase="done")

    def _stream_cameras(self, cams: dict[str, Any]) -> None:
        for name, cam in cams.items():
            cam.consumer = self._stream_consumer(name, cam)
            cam.motion_consumer = self._motion(name)
            cam.mode = "stream"

    def _spin_up(self, rec: Recorder, disk: DiskMonitor) -> float:
        """Poll the turntable after ``rotate`` until it turns at the commanded speed (two successive
        estimates within ``SPIN_UP_TOLERANCE``); every poll goes into the ``turntable`` stream.
        Cameras stream from then on, so every frame of a continuous session is of a constant-speed
        sweep. Aborts (turntable stopped) when the speed is not reached within ``move_timeout_s``.
        Returns the measured speed in deg/s."""
        plan = self.plan
        tt = self.rig.turntable
        assert tt is not None
        target = abs(plan.speed_deg_s)
        self._report(phase="spin-up", speed_deg_s=plan.speed_deg_s)
        t_start = time.monotonic()
        last: tuple[int, float] | None = None
        good = 0
        speed = 0.0
        while True:
            self._check(disk)
            s = self._turntable_call("position")
            self._put_turntable(tt.device.drain_samples() if tt.device is not None else [s], -1)
            if last is not None and s.t_host_ns - last[0] >= SPIN_UP_WINDOW_NS:
                d = (s.angle_deg - last[1] + 180.0) % 360.0 - 180.0  # a wrapping position counter
                speed = d / ((s.t_host_ns - last[0]) / 1e9)
                good = good + 1 if abs(abs(speed) - target) <= SPIN_UP_TOLERANCE * target and speed * plan.speed_deg_s > 0 else 0
                last = (s.t_host_ns, s.angle_deg)
                if good >= 2:
                    rec.event("at_speed", f"turntable at {speed:.2f} deg/s after {time.monotonic() - t_start:.2f} s",
                              speed_deg_s=speed)
                    return speed
            elif last is None:
                last = (s.t_host_ns, s.angle_deg)
            if time.monotonic() - t_start > plan.move_timeout_s:
                self._stop_turntable()
                raise _Abort(f"turntable did not reach {plan.speed_deg_s} deg/s within turntable.move_timeout_s = "
                             f"{plan.move_timeout_s} s (last estimate {speed:.2f} deg/s); check its speed limit and load")
            self._sleep(SPIN_UP_WINDOW_NS / 4e9)

    def _stream_consumer(self, name: str, cam: CameraReader) -> Callable[[Any], None]:
        sink = self._cam_sinks[name]
        limit = self.plan.frames
        wait = REPLAY_WAIT_S if cam.recording else 0.0

        def consume(fs: Any) -> None:
            if limit and sink.received >= limit:
                return
            sink.put(self._frame_fields(name, cam, fs), wait_s=wait)

        return consume


def format_progress(p: dict[str, Any]) -> str:
    """One line for humans: ``turntable A1: stop 12/60 at 72.0 deg, 24 framesets, 0 dropped, 31.2 s``."""
    head = f"{p.get('kind', '?')} {p.get('plant_id', '?')}"
    state = p.get("state", "")
    if p.get("status"):
        tail = f"{p['status']}" + (f" ({p['reason']})" if p.get("reason") else "")
    elif p.get("stops"):
        tail = f"stop {int(p.get('stop', 0)) + 1}/{p['stops']}"
        if "angle_deg" in p:
            tail += f" at {p['angle_deg']:.1f} deg"
        tail += f", {p.get('captured', 0)} framesets"
    elif state == "recording":
        tail = f"{p['frames']} framesets" if p.get("frames") else f"{p.get('samples', 0)} samples"
        if p.get("duration_s"):
            tail += f" of {p['duration_s']:.0f} s"
    else:
        tail = state
    return f"{head}: {tail}, {p.get('dropped', 0)} dropped, {p.get('elapsed_s', 0):.1f} s"


def _video_drops(stats: dict[str, int]) -> int:
    """Framesets lost by the camera: the worst video stream's frame-number gaps (drivers/camera.py counters)."""
    per_stream = [int(v) for k, v in stats.items() if k in ("drops_depth", "drops_color", "drops_infrared", "drops_ir")]
    return max(per_stream) if per_stream else int(stats.get("drops", 0))


def _str_list(value: Any) -> tuple[str, ...]:
    """A list of names from a request: a list, or one comma-separated string (``--plants A1,A2``)."""
    if isinstance(value, str):
        # empty entries are kept: an unknown genotype is "", an empty plant id is refused by name
        return tuple(v.strip() for v in value.split(",")) if value.strip() else ()
    if isinstance(value, list | tuple):
        return tuple(str(v) for v in value)
    msg = f"{value!r} is not a list of names; give e.g. [\"A1\", \"A2\"] or \"A1,A2\""
    raise SessionError(msg, reason="bad request")


def _record_consumer(sink: StreamSink, wait_s: float) -> Callable[[list[Any]], None]:
    def consume(records: list[Any]) -> None:
        for r in records:
            sink.put(r.to_fields(), wait_s=wait_s)

    return consume


__all__ = [
    "Session",
    "SessionPlan",
    "SessionRequest",
    "SessionResult",
    "StreamReader",
    "store_path",
    "validate_name",
]
