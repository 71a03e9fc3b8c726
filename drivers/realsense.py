"""Intel RealSense D435i through pyrealsense2: live cameras and librealsense recordings, one code path.

URLs::

    realsense://<serial>?width=848&height=480&fps=30     a connected camera (serial optional if only one)
    realsense+file:///path/rec.db3?real_time=0           a recording (rosbag2 .db3, or a legacy ROS1 .bag)

Options: ``width``, ``height``, ``fps`` (live default 1280x720 @ 30 Hz; 848x480 and 640x480 are the
other modes we use; 0 = "as recorded" for files), ``motion`` (accel + gyro when the device has
them, default on), ``ir`` (left infrared y8, stored as uint16), ``global_time`` (librealsense's
``global_time_enabled``: off by default because the daemon fits device->host offset and drift
itself, CONVENTIONS.md 6, and global time can jump), ``real_time`` (files only: 0 = no frame is
ever dropped, for tests and analysis; 1 = replay at the recorded pace), ``hardware_reset`` (live
only: reset the camera before streaming, the cure for a camera left in a bad state).

The only difference between a live camera and a recording is :meth:`RealSenseCamera._rs_config`
(``enable_device`` vs ``enable_device_from_file(path, repeat_playback=False)``) and, for files,
``playback.set_real_time``. Everything else — pipelines, frame pairing, drop counting, hot-plug —
runs identically, which is why recordings made by :mod:`phenorig.drivers.realsense_record` test the
driver for real.

Two pipelines: one for depth + colour (+ IR), one for the IMU, because the pipeline's syncer pairs
200-400 Hz motion frames with 30 Hz video frames and then drops video framesets (observed with
librealsense 2.59). Both syncers repeat frames in framesets (depth n with colour n-1, then depth n
with colour n); the driver re-pairs by frame number so that each frame is delivered exactly once and
a gap in frame numbers is counted as a drop.

Hot-plug: ``context.set_devices_changed_callback``; a removed camera makes the next
:meth:`wait_frames` raise :class:`DeviceDisconnectedError`, and :meth:`reconnect` restarts the
stream (a recording resumes after the last frame delivered). Closing a playback device
(``context.unload_device(path)``) fires the same callback, which is how the tests unplug a camera.

No librealsense thread calls into Python except the devices-changed callback: playback status is
polled, because a playback thread calling back while its device is destroyed deadlocks on the GIL.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pyrealsense2 as rs

from phenorig.drivers.base import host_now_ns
from phenorig.drivers.camera import (
    Camera,
    CameraCalibration,
    DeviceInfo,
    Extrinsics,
    FrameNumberTracker,
    Frameset,
    MotionSample,
)
from phenorig.drivers.errors import (
    CameraNotFoundError,
    DeviceDisconnectedError,
    DeviceInitError,
    DeviceIOError,
    EndOfRecordingError,
    NotARecordingError,
    StreamModeError,
)
from phenorig.drivers.realsense_record import from_rs_extrinsics, from_rs_intrinsics, rs_ms_to_ns

#: the modes the rigs use (D435i); any mode the camera offers is accepted.
RIG_MODES = ((1280, 720), (848, 480), (640, 480))
LIVE_DEFAULT = (1280, 720, 30)
RECORDING_SUFFIXES = (".db3", ".bag")
COLOR_FORMATS = ("rgb8", "bgr8", "rgba8", "bgra8")

#: how long wait_frames sleeps in the SDK at a time, so that unplug and end-of-file are seen quickly
_SLICE_MS = 50
#: empty slices after the playback stopped before the recording counts as finished
_EOF_QUIET_SLICES = 3


@dataclass(frozen=True)
class RealSenseConfig:
    """Stream configuration; 0 in width/height/fps means "as recorded" (files) or the default (live)."""

    width: int = 0
    height: int = 0
    fps: int = 0
    motion: bool = True
    ir: bool = False
    global_time: bool = False
    real_time: bool = False
    hardware_reset: bool = False

    def mode(self, live: bool) -> tuple[int, int, int]:
        """(width, height, fps) to ask for; live cameras default to :data:`LIVE_DEFAULT`."""
        if live:
            dw, dh, df = LIVE_DEFAULT
            return self.width or dw, self.height or dh, self.fps or df
        return self.width, self.height, self.fps


OPTIONS: dict[str, Any] = {
    "width": 0,
    "height": 0,
    "fps": 0,
    "motion": True,
    "ir": False,
    "global_time": False,
    "real_time": False,
    "hardware_reset": False,
}


def _profile_text(p: Any) -> str:
    if p.is_video_stream_profile():
        v = p.as_video_stream_profile()
        return f"{p.stream_name().lower()} {v.width()}x{v.height()} @ {p.fps()} Hz {p.format().name}"
    return f"{p.stream_name().lower()} @ {p.fps()} Hz {p.format().name}"


def available_modes(device: Any) -> list[str]:
    """Every stream profile the device (live or playback) offers, as readable text."""
    modes: set[str] = set()
    for sensor in device.query_sensors():
        for p in sensor.get_stream_profiles():
            modes.add(_profile_text(p))
    return sorted(modes)


def _info(device: Any, what: Any) -> str:
    return device.get_info(what) if device.supports(what) else ""


def device_info(device: Any) -> DeviceInfo:
    return DeviceInfo(
        model=_info(device, rs.camera_info.name),
        serial=_info(device, rs.camera_info.serial_number),
        firmware=_info(device, rs.camera_info.firmware_version),
        usb_type=_info(device, rs.camera_info.usb_type_descriptor),
    )


def list_devices(context: Any | None = None) -> list[DeviceInfo]:
    """Connected RealSense cameras (playback devices excluded)."""
    ctx = context if context is not None else rs.context()
    out = []
    for dev in ctx.query_devices():
        if dev.is_playback():
            continue
        out.append(device_info(dev))
    return out


def _frame_metadata(frame: Any, cache: dict[str, list[Any]], key: str) -> dict[str, int]:
    names = cache.get(key)
    if names is None:
        names = [v for v in rs.frame_metadata_value.__members__.values() if frame.supports_frame_metadata(v)]
        cache[key] = names
    return {v.name: int(frame.get_frame_metadata(v)) for v in names if frame.supports_frame_metadata(v)}


class _DevicesChanged:
    """librealsense keeps one devices-changed callback per context: fan it out to every camera on it.

    Without this, a second camera opened on a shared context silently replaces the first one's
    callback and the first camera never hears that it was unplugged.
    """

    _hubs: ClassVar[dict[int, _DevicesChanged]] = {}
    _lock = threading.Lock()

    def __init__(self, context: Any) -> None:
        self.context = context
        self.cameras: set[RealSenseCamera] = set()
        context.set_devices_changed_callback(self._fire)

    @classmethod
    def subscribe(cls, context: Any, camera: RealSenseCamera) -> None:
        with cls._lock:
            hub = cls._hubs.get(id(context))
            if hub is None or hub.context is not context:
                hub = cls._hubs[id(context)] = cls(context)
            hub.cameras.add(camera)

    @classmethod
    def unsubscribe(cls, context: Any, camera: RealSenseCamera) -> None:
        with cls._lock:
            hub = cls._hubs.get(id(context))
            if hub is None or hub.context is not context:
                return
            hub.cameras.discard(camera)
            if not hub.cameras:
                del cls._hubs[id(context)]
                context.set_devices_changed_callback(_ignore_event)  # drops the hub -> context cycle

    def _fire(self, event: Any) -> None:
        for camera in list(self.cameras):
            camera._on_devices_changed(event)


def _ignore_event(_event: Any) -> None:
    """The callback left on a context no camera listens to any more."""


@dataclass
class _Frame:
    stream: str
    number: int
    t_device_ns: int
    domain: str
    t_host_ns: int
    data: np.ndarray
    metadata: dict[str, int]


class RealSenseCamera(Camera):
    """A D435i (or any D400) through ``rs.pipeline``; see the module docstring for URLs and options."""

    def __init__(
        self,
        url: str,
        *,
        serial: str = "",
        path: Path | None = None,
        config: RealSenseConfig | None = None,
        context: Any | None = None,
    ) -> None:
        super().__init__(url)
        self.serial = serial
        self.path = path
        self.config = config or RealSenseConfig()
        self.context = context if context is not None else rs.context()
        self._calibration: CameraCalibration | None = None
        self._info: DeviceInfo | None = None
        self._video: Any = None
        self._video_cfg: Any = None
        self._motion: Any = None
        self._motion_cfg: Any = None
        self._device: Any = None
        self._color_format = "rgb8"
        self._removed = threading.Event()
        self._video_playback: Any = None
        self._motion_playback: Any = None
        self._trackers: dict[str, FrameNumberTracker] = {}
        self._pending: dict[str, _Frame] = {}
        self._ready: deque[Frameset] = deque()
        self._delivered: dict[str, int] = {}
        self._resume_after: dict[str, int] = {}
        self._meta_cache: dict[str, list[Any]] = {}
        self._drops_since: int = 0
        _DevicesChanged.subscribe(self.context, self)
        try:
            self._open()
        except BaseException:
            self._closed = True
            _DevicesChanged.unsubscribe(self.context, self)
            raise

    # -- opening -------------------------------------------------------------------------------------
    @classmethod
    def from_url(cls, url: Any, *, context: Any | None = None) -> RealSenseCamera:
        """Open ``realsense://<serial>`` or ``realsense+file:///path`` (``url`` is a DeviceURL).

        Raises:
            UnknownDeviceError: an unknown option.
            CameraNotFoundError: no connected camera with that serial.
            NotARecordingError: the file is missing or not a librealsense recording.
            StreamModeError: the camera or recording lacks the requested mode (lists those it has).
        """
        opts = url.take_options(OPTIONS)
        config = RealSenseConfig(**opts)
        if url.variant == "file":
            path = Path(url.path or url.host)
            return cls(url.raw, path=path, config=config, context=context)
        if url.variant:
            msg = f"realsense has no {url.variant!r} variant ({url.raw}); use realsense://SERIAL or realsense+file:///path.db3"
            raise DeviceInitError(msg)
        return cls(url.raw, serial=url.host, config=config, context=context)

    @property
    def is_recording(self) -> bool:
        return self.path is not None

    def _rs_config(self) -> Any:
        """The one place where a recording differs from a live camera."""
        cfg = rs.config()
        if self.path is not None:
            cfg.enable_device_from_file(str(self.path), repeat_playback=False)
        else:
            cfg.enable_device(self.serial)
        return cfg

    def _check_source(self) -> None:
        if self.path is not None:
            if not self.path.is_file():
                msg = f"recording {self.path} does not exist (from {self.url}); give the path of a .db3 or .bag file"
                raise NotARecordingError(msg)
            if self.path.suffix.lower() not in RECORDING_SUFFIXES:
                msg = (
                    f"{self.path} is not a librealsense recording: expected a {' or '.join(RECORDING_SUFFIXES)} file "
                    f"(record one with realsense-viewer or phenorig.drivers.realsense_record.write_recording)"
                )
                raise NotARecordingError(msg)
            return
        serials = [d.get_info(rs.camera_info.serial_number) for d in self.context.query_devices() if not d.is_playback()]
        if not self.serial:
            if len(serials) != 1:
                found = ", ".join(serials) or "none"
                msg = f"{self.url} names no serial and {len(serials)} RealSense cameras are connected ({found}); write realsense://SERIAL"
                raise CameraNotFoundError(msg)
            self.serial = serials[0]
        elif self.serial not in serials:
            found = ", ".join(serials) or "none (check the USB 3 cable, `phenorig devices`, udev rules)"
            msg = f"RealSense camera with serial {self.serial} is not connected; connected: {found}"
            raise CameraNotFoundError(msg)

    def _live_device(self) -> Any:
        for d in self.context.query_devices():
            if not d.is_playback() and d.get_info(rs.camera_info.serial_number) == self.serial:
                return d
        msg = f"RealSense camera with serial {self.serial} is not connected"
        raise CameraNotFoundError(msg)

    def _resolve(self, cfg: Any, pipe: Any, what: str) -> Any:
        try:
            return cfg.resolve(rs.pipeline_wrapper(pipe))
        except RuntimeError as exc:
            self._raise_resolve_error(exc, what)
            raise  # pragma: no cover - _raise_resolve_error always raises

    def _raise_resolve_error(self, exc: RuntimeError, what: str) -> None:
        source = f"recording {self.path}" if self.path is not None else f"camera {self.serial}"
        try:
            probe_pipe = rs.pipeline(self.context)
            probe = self._rs_config().resolve(rs.pipeline_wrapper(probe_pipe))
            modes = available_modes(probe.get_device())
        except RuntimeError as probe_exc:
            if self.path is not None:
                msg = f"{self.path} is not a readable librealsense recording: {probe_exc}"
                raise NotARecordingError(msg) from exc
            msg = f"cannot open {source}: {probe_exc}"
            raise DeviceInitError(msg) from exc
        msg = f"{source} has no stream mode {what}; modes it has: {'; '.join(modes)}"
        raise StreamModeError(msg) from exc

    def _open(self) -> None:
        """Resolve the pipelines (without starting them): validates source and mode, reads calibration."""
        self._check_source()
        live = self.path is None
        if live and self.config.hardware_reset:
            self._hardware_reset()
        width, height, fps = self.config.mode(live)
        pipe = rs.pipeline(self.context)
        cfg = self._rs_config()
        cfg.enable_stream(rs.stream.depth, 0, width, height, rs.format.z16, fps)
        color_fmt = rs.format.rgb8 if live else rs.format.any
        cfg.enable_stream(rs.stream.color, 0, width, height, color_fmt, fps)
        if self.config.ir:
            cfg.enable_stream(rs.stream.infrared, 1, width, height, rs.format.y8, fps)
        what = f"depth z16 + colour {'rgb8' if live else ''} {width or 'any'}x{height or 'any'} @ {fps or 'any'} Hz"
        if self.config.ir:
            what += " + infrared 1 y8"
        profile = self._resolve(cfg, pipe, what.replace("  ", " "))
        device = profile.get_device()
        color_profile = profile.get_stream(rs.stream.color)
        fmt = color_profile.format().name
        if fmt not in COLOR_FORMATS:
            msg = f"{self.url}: colour stream is {fmt}; the driver reads {', '.join(COLOR_FORMATS)}"
            raise StreamModeError(msg)
        self._color_format = fmt
        if device.is_playback():
            # no status callback: a playback thread calling into Python deadlocks against the
            # GIL when the device is destroyed; the status is polled instead (_video_ended)
            device.as_playback().set_real_time(bool(self.config.real_time))
        else:
            self._set_global_time(device)
        self._device, self._video, self._video_cfg = device, pipe, cfg
        self._calibration = self._read_calibration(profile, device)
        self._info = device_info(device)
        if not self.serial:
            self.serial = self._info.serial
        self._motion, self._motion_cfg = None, None
        if self.config.motion and self._has_motion(device):
            # a recording gets its own context for the IMU: in one context both pipelines share a
            # single playback device, and with real_time off an undrained video queue stalls the IMU
            mctx = self.context if live else rs.context()
            mpipe = rs.pipeline(mctx)
            mcfg = self._rs_config()
            mcfg.enable_stream(rs.stream.accel, rs.format.motion_xyz32f, 0)
            mcfg.enable_stream(rs.stream.gyro, rs.format.motion_xyz32f, 0)
            mprofile = self._resolve(mcfg, mpipe, "accel + gyro motion_xyz32f")
            mdev = mprofile.get_device()
            if mdev.is_playback():
                mdev.as_playback().set_real_time(bool(self.config.real_time))
            self._motion, self._motion_cfg = mpipe, mcfg

    @staticmethod
    def _has_motion(device: Any) -> bool:
        kinds = {p.stream_type() for s in device.query_sensors() for p in s.get_stream_profiles()}
        return rs.stream.accel in kinds and rs.stream.gyro in kinds

    def _set_global_time(self, device: Any) -> None:
        for sensor in device.query_sensors():
            opt = rs.option.global_time_enabled
            if sensor.supports(opt) and not sensor.is_option_read_only(opt):
                sensor.set_option(opt, 1.0 if self.config.global_time else 0.0)

    def _hardware_reset(self, wait_s: float = 15.0) -> None:
        """Reset the camera and wait until it enumerates again (librealsense's cure for a stuck camera)."""
        self._live_device().hardware_reset()
        self.counters["hardware_resets"] += 1
        time.sleep(1.0)
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            try:
                self._live_device()
                return
            except CameraNotFoundError:
                time.sleep(0.25)
        msg = f"RealSense camera {self.serial} did not come back within {wait_s:.0f} s after hardware_reset"
        raise CameraNotFoundError(msg)

    def _read_calibration(self, profile: Any, device: Any) -> CameraCalibration:
        depth = profile.get_stream(rs.stream.depth).as_video_stream_profile()
        color = profile.get_stream(rs.stream.color).as_video_stream_profile()
        ir = None
        if self.config.ir:
            ir = from_rs_intrinsics(profile.get_stream(rs.stream.infrared, 1).as_video_stream_profile().get_intrinsics())
        try:
            ext = from_rs_extrinsics(depth.get_extrinsics_to(color))
        except RuntimeError:
            ext = Extrinsics()
            self.counters["missing_extrinsics"] += 1
        return CameraCalibration(
            color=from_rs_intrinsics(color.get_intrinsics()),
            depth=from_rs_intrinsics(depth.get_intrinsics()),
            depth_to_color=ext,
            depth_scale=float(device.first_depth_sensor().get_depth_scale()),
            ir=ir,
        )

    # -- callbacks (librealsense threads) ------------------------------------------------------------
    def _on_devices_changed(self, event: Any) -> None:
        device = self._device
        if device is not None and event.was_removed(device):
            self._removed.set()

    # -- Camera API --------------------------------------------------------------------------------------
    @property
    def calibration(self) -> CameraCalibration:
        assert self._calibration is not None
        return self._calibration

    @property
    def info(self) -> DeviceInfo:
        assert self._info is not None
        return self._info

    def _start(self) -> None:
        if self._video is None:
            self._open()
        playback = self._device.as_playback() if self._device.is_playback() else None
        try:
            if playback is not None:
                # the pipeline starts its sensors one by one and playback begins with the first:
                # paused, no early frame of a later sensor is read before that sensor listens
                playback.pause()
            self._video.start(self._video_cfg)
            if playback is not None:
                playback.resume()
                self._video_playback = playback
            if self._motion is not None:
                mprofile = self._motion.start(self._motion_cfg)
                mdev = mprofile.get_device()
                # polled like the video's (librealsense 2.59 did not call back for this one either)
                self._motion_playback = mdev.as_playback() if mdev.is_playback() else None
        except RuntimeError as exc:
            self._stop()
            msg = f"cannot start {self.url}: {exc}"
            raise DeviceInitError(msg) from exc

    def _stop(self) -> None:
        try:
            for pipe in (self._motion, self._video):
                if pipe is None:
                    continue
                try:
                    pipe.stop()
                except RuntimeError:
                    self.counters["stop_errors"] += 1  # already stopped by librealsense (device gone)
        finally:
            self._video = self._motion = self._motion_playback = self._video_playback = None

    def _wait_internal(self, timeout: float) -> Frameset | None:
        deadline = time.monotonic() + timeout
        quiet = 0
        while True:
            if self._ready:
                return self._ready.popleft()
            if self._removed.is_set():
                self._started = False
                self._stop()
                what = f"recording {self.path} was closed" if self.path else f"camera {self.serial} was unplugged"
                msg = f"RealSense {what} ({self.url}); call reconnect() to resume"
                raise DeviceDisconnectedError(msg)
            remaining_ms = int((deadline - time.monotonic()) * 1000)
            try:
                ok, fs = self._video.try_wait_for_frames(max(1, min(_SLICE_MS, remaining_ms)))
            except RuntimeError as exc:
                msg = f"RealSense {self.url} stopped delivering frames: {exc}"
                raise DeviceIOError(msg) from exc
            if ok:
                quiet = 0
                self._ingest(fs)
                continue
            if self._video_ended():
                quiet += 1
                if quiet >= _EOF_QUIET_SLICES:
                    self._flush_pending()
                    if self._ready:
                        return self._ready.popleft()
                    msg = f"recording {self.path} played to its end ({self.counters['framesets']} framesets)"
                    raise EndOfRecordingError(msg)
                continue
            if remaining_ms <= 0:
                return None

    def poll_motion(self) -> list[MotionSample]:
        """Accel and gyro samples since the last call, each exactly once, in arrival order."""
        if self._motion is None or not self._started:
            return []
        out: list[MotionSample] = []
        while True:
            try:
                fs = self._motion.poll_for_frames()
            except RuntimeError as exc:
                msg = f"RealSense {self.url} motion stream failed: {exc}"
                raise DeviceIOError(msg) from exc
            if not fs:
                break
            t_host = host_now_ns()
            for f in fs:
                stream = f.profile.stream_type().name
                number = int(f.frame_number)
                if not self._is_new(stream, number):
                    continue
                data = f.as_motion_frame().get_motion_data()
                out.append(
                    MotionSample(
                        stream=stream,
                        t_host_ns=t_host,
                        t_device_ns=rs_ms_to_ns(f.timestamp),
                        frame_number=number,
                        xyz=(float(data.x), float(data.y), float(data.z)),
                    )
                )
        self.counters["motion_samples"] += len(out)
        return out

    def drain_motion(self, timeout: float = 10.0) -> list[MotionSample]:
        """Every IMU sample left in a recording: polls until its motion stream ended (or ``timeout``).

        With ``real_time`` off librealsense hands out motion frames only as fast as they are taken,
        so reading a whole recording's IMU takes a polling loop; a live camera returns what
        :meth:`poll_motion` returns after ``timeout`` seconds.
        """
        out: list[MotionSample] = []
        deadline = time.monotonic() + timeout
        quiet = 0
        while time.monotonic() < deadline:
            got = self.poll_motion()
            out.extend(got)
            if got:
                quiet = 0
            elif self._motion_ended():
                quiet += 1
                if quiet >= _EOF_QUIET_SLICES:
                    break
            time.sleep(_SLICE_MS / 1000 / 5)
        return out

    def _video_ended(self) -> bool:
        pb = self._video_playback
        return pb is not None and pb.current_status() == rs.playback_status.stopped

    def _motion_ended(self) -> bool:
        pb = self._motion_playback
        return pb is not None and pb.current_status() == rs.playback_status.stopped

    def reconnect(self, *, attempts: int = 5, backoff_s: float = 0.5) -> None:
        """Restart the stream after a :class:`DeviceDisconnectedError` (back-off doubles per attempt).

        A live camera must enumerate again (optionally after ``hardware_reset``); a recording is
        re-opened and resumes after the last frame delivered.

        Raises:
            DeviceDisconnectedError: the camera did not come back within ``attempts``.
        """
        self._stop()
        self._started = False
        self._removed.clear()
        self._pending.clear()
        if self.path is not None:
            self._resume_after = dict(self._delivered)
        self._reopen(f"RealSense {self.url}", attempts=attempts, backoff_s=backoff_s)

    def _close(self) -> None:
        self._stop()
        self._started = False
        self._device = None
        _DevicesChanged.unsubscribe(self.context, self)

    # -- frames -----------------------------------------------------------------------------------------------
    def _is_new(self, stream: str, number: int) -> bool:
        """Drop repeats (the syncer re-sends frames), count gaps, skip what a resumed recording re-plays."""
        resume = self._resume_after.get(stream)
        if resume is not None:
            if number <= resume:
                return False
            del self._resume_after[stream]
        tracker = self._trackers.setdefault(stream, FrameNumberTracker())
        gap = tracker.update(number)
        if gap is None:
            return False
        self.count_drops(stream, gap)
        if stream == self.primary_stream:
            self._drops_since += gap
        self._delivered[stream] = number
        return True

    def _ingest(self, fs: Any) -> None:
        t_host = host_now_ns()
        for f in fs:
            stream = f.profile.stream_type().name
            if stream not in ("depth", "color", "infrared"):
                continue
            number = int(f.frame_number)
            if not self._is_new(stream, number):
                continue
            frame = _Frame(
                stream=stream,
                number=number,
                t_device_ns=rs_ms_to_ns(f.timestamp),
                domain=f.frame_timestamp_domain.name,
                t_host_ns=t_host,
                data=self._pixels(f, stream),
                metadata=_frame_metadata(f, self._meta_cache, stream),
            )
            if stream in self._pending:
                # the partner of the pending frame never came: deliver it alone, nothing is lost
                self._flush_pending()
            self._pending[stream] = frame
        wanted = {"depth", "color"} | ({"infrared"} if self.config.ir else set())
        if wanted <= set(self._pending):
            self._flush_pending()

    def _pixels(self, f: Any, stream: str) -> np.ndarray:
        data = np.asanyarray(f.get_data())
        if stream == "color":
            fmt = self._color_format
            if fmt in ("rgba8", "bgra8"):
                data = data[..., :3]
            if fmt.startswith("bgr"):
                data = data[..., ::-1]
            return np.array(data, dtype=np.uint8, copy=True, order="C")
        if stream == "infrared":
            return data.astype(np.uint16)
        return np.array(data, dtype=np.uint16, copy=True)

    def _flush_pending(self) -> None:
        if not self._pending:
            return
        p = self._pending
        self._pending = {}
        primary = p.get("depth") or p.get("color") or p["infrared"]
        metadata: dict[str, Any] = {"drops": self._drops_since}
        self._drops_since = 0
        for stream, frame in p.items():
            metadata[f"{stream}_frame_number"] = frame.number
            metadata[f"{stream}_t_device_ns"] = frame.t_device_ns
            metadata[f"{stream}_time_domain"] = frame.domain
            metadata[f"{stream}_t_host_ns"] = frame.t_host_ns
            metadata[f"{stream}_metadata"] = frame.metadata
        self._ready.append(
            Frameset(
                t_host_ns=primary.t_host_ns,
                t_device_ns=primary.t_device_ns,
                time_domain=primary.domain,
                frame_number=primary.number,
                color=p["color"].data if "color" in p else None,
                depth=p["depth"].data if "depth" in p else None,
                ir=p["infrared"].data if "infrared" in p else None,
                metadata=metadata,
            )
        )
