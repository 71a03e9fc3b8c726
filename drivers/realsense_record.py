"""Write real librealsense recordings (rosbag2 ``.db3``) from arrays, with pyrealsense2's own recorder.

The simulator renders a plant into colour and depth arrays and calls :func:`write_recording`; the
file it gets is what ``realsense-viewer`` or ``rs.pipeline`` would record from a D435i, because it
*is* written by librealsense: a ``rs.software_device`` with a stereo (depth z16), an RGB (rgb8) and
a motion (accel, gyro) sensor, wrapped in a ``rs.recorder``. So the driver under test
(:class:`phenorig.drivers.realsense.RealSenseCamera`) reads it through exactly the code path of a
live camera (CONVENTIONS.md 3: the fake is the far end, a librealsense recording).

Sharp edges of librealsense this module handles (found with librealsense 2.59; playback losing
frames unless real-time is off is librealsense issue #4538, non-real-time playback hanging on
recordings with frame gaps #4766):

- the sensors are opened and started through the recorder's own sensor wrappers
  (``recorder.query_sensors()``), librealsense's record flow, before any frame is injected through
  the software sensors;
- the recorder only finishes the file when it is destroyed, so every librealsense object is dropped
  inside :func:`_record` and the file is checked (message counts per topic) before returning;
- the recorder stamps every message with the host time since it started recording, not the
  frame's timestamp (librealsense 2.59: 30 frames injected in a loop got message times spanning
  ~2 ms), and playback with ``set_real_time(True)`` paces by those message times, from the first
  frame's: such a file would replay in milliseconds. After the recorder
  has closed the file, :func:`_retime` rewrites the message time of every frame (data, metadata,
  camera_info) and motion sample to its *device* timestamp, offset to the first one, so a
  real-time playback runs at the recorded rate (30 Hz for 30 fps frames). Frames and motion
  samples are injected merged by device timestamp, so message order (what non-real-time playback
  follows) is unchanged.

Conversions between our calibration types and ``rs.intrinsics`` / ``rs.extrinsics`` live here
too, shared with the driver. ``rs2_extrinsics.rotation`` is *column-major* (rs_types.h); our
:class:`~phenorig.drivers.camera.Extrinsics` is row-major.
"""

from __future__ import annotations

import gc
import heapq
import itertools
import sqlite3
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyrealsense2 as rs

from phenorig.drivers.camera import CameraCalibration, Extrinsics, Intrinsics, MotionSample
from phenorig.drivers.errors import RecordingWriteError

#: D435i defaults: firmware as reported by a 2024 camera, USB 3.2, product id 0B3A.
DEFAULT_FIRMWARE = "5.16.0.1"
D435I_PRODUCT_ID = "0B3A"

TIME_DOMAINS = ("hardware_clock", "system_time", "global_time")


# -- calibration <-> librealsense ------------------------------------------------------------------


def to_rs_intrinsics(intr: Intrinsics) -> Any:
    """Our :class:`Intrinsics` as ``rs.intrinsics`` (model by name, five coefficients)."""
    out = rs.intrinsics()
    out.width, out.height = int(intr.width), int(intr.height)
    out.fx, out.fy, out.ppx, out.ppy = float(intr.fx), float(intr.fy), float(intr.ppx), float(intr.ppy)
    out.model = getattr(rs.distortion, intr.model)
    coeffs = list(intr.coeffs)[:5]
    out.coeffs = coeffs + [0.0] * (5 - len(coeffs))
    return out


def from_rs_intrinsics(intr: Any) -> Intrinsics:
    """``rs.intrinsics`` as our :class:`Intrinsics`."""
    return Intrinsics(
        width=int(intr.width),
        height=int(intr.height),
        fx=float(intr.fx),
        fy=float(intr.fy),
        ppx=float(intr.ppx),
        ppy=float(intr.ppy),
        model=str(intr.model.name),
        coeffs=tuple(float(c) for c in intr.coeffs),
    )


def to_rs_extrinsics(ext: Extrinsics) -> Any:
    """Row-major ``Extrinsics`` as ``rs.extrinsics`` (column-major rotation)."""
    out = rs.extrinsics()
    rot = np.asarray(ext.rotation, dtype=float).reshape(3, 3)
    out.rotation = [float(v) for v in rot.T.reshape(-1)]
    out.translation = [float(v) for v in ext.translation]
    return out


def from_rs_extrinsics(ext: Any) -> Extrinsics:
    """``rs.extrinsics`` (column-major rotation) as our row-major :class:`Extrinsics`."""
    rot = np.asarray(ext.rotation, dtype=float).reshape(3, 3).T
    return Extrinsics(
        rotation=tuple(float(v) for v in rot.reshape(-1)),
        translation=tuple(float(v) for v in ext.translation),  # type: ignore[arg-type]
    )


def ns_to_rs_ms(t_ns: int) -> float:
    """librealsense frame timestamps are double milliseconds; exact back to ns below ~10^15 ns."""
    return int(t_ns) / 1e6


def rs_ms_to_ns(t_ms: float) -> int:
    return round(float(t_ms) * 1e6)


# -- writing ------------------------------------------------------------------------------------------


def write_recording(
    path: str | Path,
    *,
    calibration: CameraCalibration,
    frames: Iterable[tuple[int, np.ndarray, np.ndarray]],
    motion: Iterable[MotionSample] = (),
    fps: int = 30,
    serial: str = "012345678901",
    name: str = "Intel RealSense D435I",
    frame_numbers: Iterable[int] | None = None,
    firmware: str = DEFAULT_FIRMWARE,
    time_domain: str = "hardware_clock",
    accel_fps: int = 250,
    gyro_fps: int = 200,
    compression: bool = True,
) -> None:
    """Write a librealsense recording of a D435i to ``path`` (``.db3``, rosbag2, librealsense 2.59).

    Args:
        path: the new file; must end in ``.db3`` (librealsense 2.59 writes no ROS1 ``.bag``) and
            must not exist (CONVENTIONS.md 8: writers refuse to clobber).
        calibration: colour and depth intrinsics (model and coefficients), the depth->colour
            extrinsic and the depth scale (written as the ``depth_units`` option and per frame).
        frames: ``(t_device_ns, colour HxWx3 uint8 RGB, depth HxW uint16[, ir HxW uint8])`` in
            device-time order; sizes must match the intrinsics. With IR (all frames or none) the
            stereo module also records infrared stream 1 (y8, depth intrinsics, as the left imager
            of a D435 is the depth reference).
        motion: accelerometer (m/s^2) and gyroscope (rad/s) samples, in any order.
        frame_numbers: per frame (colour and depth share it); default 1, 2, 3, ... Gaps are how a
            recording with dropped frames is made.
        time_domain: ``hardware_clock`` (default), ``global_time`` or ``system_time``: the domain
            every frame reports.
        compression: librealsense's lossless LZ4 frame compression (on, as the viewer records).

    Raises:
        RecordingWriteError: a bad path, size, dtype or order, or a file that came out incomplete.
    """
    path = Path(path)
    if path.suffix != ".db3":
        msg = f"recording path {path} must end in .db3: librealsense {rs.__version__} writes only rosbag2 .db3 files"
        raise RecordingWriteError(msg)
    if path.exists():
        msg = f"recording {path} already exists; remove it or choose another name"
        raise RecordingWriteError(msg)
    if not path.parent.is_dir():
        msg = f"cannot write recording {path}: directory {path.parent} does not exist"
        raise RecordingWriteError(msg)
    if time_domain not in TIME_DOMAINS:
        msg = f"time_domain {time_domain!r} unknown; use one of {', '.join(TIME_DOMAINS)}"
        raise RecordingWriteError(msg)
    numbers: Iterator[int] | None = iter(frame_numbers) if frame_numbers is not None else None
    frame_iter = iter(frames)
    first = next(frame_iter, None)
    with_ir = first is not None and len(first) == 4
    frame_iter = itertools.chain([first] if first is not None else [], frame_iter)
    counts = _record(
        path,
        calibration=calibration,
        events=_merged(frame_iter, numbers, motion, with_ir),
        with_ir=with_ir,
        fps=fps,
        serial=serial,
        name=name,
        firmware=firmware,
        domain=getattr(rs.timestamp_domain, time_domain),
        accel_fps=accel_fps,
        gyro_fps=gyro_fps,
        compression=compression,
    )
    gc.collect()  # the recorder writes its last messages when it is destroyed
    _check_written(path, {k: len(v) for k, v in counts.items()})
    _retime(path, counts)


def _merged(
    frames: Iterable[tuple[int, np.ndarray, np.ndarray]],
    numbers: Iterator[int] | None,
    motion: Iterable[MotionSample],
    with_ir: bool = False,
) -> Iterator[tuple[int, int, str, Any]]:
    """Frames and motion samples as one stream ordered by device time (frames first on ties)."""

    def video() -> Iterator[tuple[int, int, str, Any]]:
        last = None
        for i, item in enumerate(frames):
            try:
                t_ns, color, depth, *rest = item
            except (TypeError, ValueError):
                msg = f"frame {i}: expected (t_device_ns, colour, depth[, ir]), got {type(item).__name__}"
                raise RecordingWriteError(msg) from None
            if len(rest) != int(with_ir):
                msg = f"frame {i}: {'no ' if not rest else ''}IR, unlike frame 0; give IR for all frames or none"
                raise RecordingWriteError(msg)
            t_ns = int(t_ns)
            if last is not None and t_ns < last:
                msg = f"frame {i}: device timestamp {t_ns} ns goes back from {last} ns; frames must be in time order"
                raise RecordingWriteError(msg)
            last = t_ns
            if numbers is None:
                number = i + 1
            else:
                try:
                    number = int(next(numbers))
                except StopIteration:
                    msg = f"frame_numbers ran out at frame {i}; give one number per frame"
                    raise RecordingWriteError(msg) from None
            yield (t_ns, 0, "video", (number, color, depth, rest[0] if rest else None))

    samples = sorted(motion, key=lambda m: m.t_device_ns)
    moving = ((int(m.t_device_ns), 1, "motion", m) for m in samples)
    yield from heapq.merge(video(), moving, key=lambda e: (e[0], e[1]))


def _video_stream(kind: Any, uid: int, intr: Intrinsics, fps: int, fmt: Any, bpp: int) -> Any:
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid = kind, 0, uid
    vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = intr.width, intr.height, fps, bpp, fmt
    vs.intrinsics = to_rs_intrinsics(intr)
    return vs


def _motion_stream(kind: Any, uid: int, fps: int) -> Any:
    ms = rs.motion_stream()
    ms.type, ms.index, ms.uid, ms.fps, ms.fmt = kind, 0, uid, fps, rs.format.motion_xyz32f
    return ms


def _record(
    path: Path,
    *,
    calibration: CameraCalibration,
    events: Iterator[tuple[int, int, str, Any]],
    fps: int,
    serial: str,
    name: str,
    firmware: str,
    domain: Any,
    accel_fps: int,
    gyro_fps: int,
    compression: bool,
    with_ir: bool = False,
) -> dict[str, list[int]]:
    """Build the software device, record every event; all librealsense objects die on return.

    Returns the device timestamps (ns) injected per stream, in injection order."""
    dev = rs.software_device()
    for info, value in (
        (rs.camera_info.name, name),
        (rs.camera_info.serial_number, serial),
        (rs.camera_info.firmware_version, firmware),
        (rs.camera_info.product_id, D435I_PRODUCT_ID),
        (rs.camera_info.product_line, "D400"),
        (rs.camera_info.usb_type_descriptor, "3.2"),
    ):
        dev.register_info(info, value)
    depth_sensor = dev.add_sensor("Stereo Module")
    color_sensor = dev.add_sensor("RGB Camera")
    motion_sensor = dev.add_sensor("Motion Module")
    cal = calibration
    depth_profile = depth_sensor.add_video_stream(_video_stream(rs.stream.depth, 0, cal.depth, fps, rs.format.z16, 2))
    depth_sensor.add_read_only_option(rs.option.depth_units, float(cal.depth_scale))
    ir_profile = None
    if with_ir:
        ir_stream = _video_stream(rs.stream.infrared, 4, cal.ir or cal.depth, fps, rs.format.y8, 1)
        ir_stream.index = 1
        ir_profile = depth_sensor.add_video_stream(ir_stream)
    color_profile = color_sensor.add_video_stream(
        _video_stream(rs.stream.color, 1, cal.color, fps, rs.format.rgb8, 3)
    )
    accel_profile = motion_sensor.add_motion_stream(_motion_stream(rs.stream.accel, 2, accel_fps))
    gyro_profile = motion_sensor.add_motion_stream(_motion_stream(rs.stream.gyro, 3, gyro_fps))
    depth_profile.register_extrinsics_to(color_profile, to_rs_extrinsics(cal.depth_to_color))
    dev.create_matcher(rs.matchers.dlr_c)

    recorder = rs.recorder(str(path), dev, compression)
    wrapped = {s.get_info(rs.camera_info.name): s for s in recorder.query_sensors()}
    opened = [
        (wrapped["Stereo Module"], [depth_profile, ir_profile] if ir_profile is not None else depth_profile),
        (wrapped["RGB Camera"], color_profile),
        (wrapped["Motion Module"], [accel_profile, gyro_profile]),
    ]
    for sensor, profiles in opened:
        sensor.open(profiles)
        sensor.start(lambda _f: None)

    depth_vp = depth_profile.as_video_stream_profile()
    color_vp = color_profile.as_video_stream_profile()
    accel_mp = accel_profile.as_motion_stream_profile()
    gyro_mp = gyro_profile.as_motion_stream_profile()
    ir_vp = ir_profile.as_video_stream_profile() if ir_profile is not None else None
    ir_intr = cal.ir or cal.depth
    counts: dict[str, list[int]] = {"depth": [], "color": [], "ir": [], "accel": [], "gyro": []}
    for t_ns, _order, kind, payload in events:
        ts = ns_to_rs_ms(t_ns)
        if kind == "video":
            number, color, depth, ir = payload
            color = _checked(color, (cal.color.height, cal.color.width, 3), np.uint8, "colour", len(counts["color"]))
            depth = _checked(depth, (cal.depth.height, cal.depth.width), np.uint16, "depth", len(counts["depth"]))
            parts = [(depth_sensor, depth_vp, depth, 2), (color_sensor, color_vp, color, 3)]
            if ir_vp is not None:
                ir = _checked(ir, (ir_intr.height, ir_intr.width), np.uint8, "ir", len(counts["ir"]))
                parts.append((depth_sensor, ir_vp, ir, 1))
                counts["ir"].append(t_ns)
            for sensor, profile, pixels, bpp in parts:
                sensor.set_metadata(rs.frame_metadata_value.frame_counter, int(number))
                sensor.set_metadata(rs.frame_metadata_value.frame_timestamp, int(t_ns // 1000))
                frame = rs.software_video_frame()
                frame.pixels = pixels
                frame.bpp = bpp
                frame.stride = pixels.shape[1] * bpp
                frame.timestamp = ts
                frame.domain = domain
                frame.frame_number = int(number)
                frame.profile = profile
                if profile is depth_vp:
                    frame.depth_units = float(cal.depth_scale)
                sensor.on_video_frame(frame)
            counts["depth"].append(t_ns)
            counts["color"].append(t_ns)
        else:
            sample: MotionSample = payload
            if sample.stream not in ("accel", "gyro"):
                msg = f"motion sample stream {sample.stream!r} unknown; use 'accel' or 'gyro'"
                raise RecordingWriteError(msg)
            vec = rs.vector()
            vec.x, vec.y, vec.z = (float(v) for v in sample.xyz)
            mframe = rs.software_motion_frame()
            mframe.data = vec
            mframe.timestamp = ts
            mframe.domain = domain
            mframe.frame_number = int(sample.frame_number)
            mframe.profile = accel_mp if sample.stream == "accel" else gyro_mp
            motion_sensor.on_motion_frame(mframe)
            counts[sample.stream].append(t_ns)
    for sensor, _profiles in opened:
        sensor.stop()
        sensor.close()
    return counts


def _checked(arr: Any, shape: tuple[int, ...], dtype: Any, what: str, index: int) -> np.ndarray:
    a = np.asarray(arr)
    if a.shape != shape or a.dtype != dtype:
        msg = (
            f"{what} of frame {index} is {a.dtype}{list(a.shape)}; the calibration says "
            f"{np.dtype(dtype)}{list(shape)} (HxW from the {what} intrinsics)"
        )
        raise RecordingWriteError(msg)
    return np.ascontiguousarray(a)


#: rosbag2 topic of each stream's samples (librealsense 2.59 ros_file_format); the stream's other
#: per-frame topics (``image/metadata``, ``image/camera_info``) share the prefix before the last part
_DATA_TOPICS = {
    "depth": "/device_0/sensor_0/Depth_0/image/data",
    "ir": "/device_0/sensor_0/Infrared_1/image/data",
    "color": "/device_0/sensor_1/Color_0/image/data",
    "accel": "/device_0/sensor_2/Accel_0/imu/data",
    "gyro": "/device_0/sensor_2/Gyro_0/imu/data",
}


def _stream_prefix(data_topic: str) -> str:
    """``/device_0/sensor_0/Depth_0/image/data`` -> ``/device_0/sensor_0/Depth_0/``."""
    return data_topic.rsplit("/", 2)[0] + "/"


def _retime(path: Path, times: dict[str, list[int]]) -> None:
    """Give every frame's and motion sample's messages its device time (module doc).

    The k-th data message of a stream is the k-th sample injected into it (checked by
    :func:`_check_written`); the stream's metadata and camera_info messages written right after it
    get the same time. Message times become ``first + (t_device - t_device_first)``, where
    ``first`` is the recorder's own time of the first sample, so the device, sensor and stream
    description messages (time 0) stay in front.
    """
    starts = [t[0] for t in times.values() if t]
    if not starts:
        return
    t_first = min(starts)
    prefixes = {_stream_prefix(topic): stream for stream, topic in _DATA_TOPICS.items()}
    try:
        con = sqlite3.connect(str(path))
        try:
            rows = con.execute(
                "SELECT m.id, t.name, m.timestamp FROM messages m JOIN topics t ON t.id = m.topic_id ORDER BY m.id"
            ).fetchall()
            index = dict.fromkeys(times, 0)
            current: dict[str, int] = {}
            base: int | None = None
            updates: list[tuple[int, int]] = []
            for mid, topic, stamp in rows:
                prefix = next((p for p in prefixes if topic.startswith(p)), None)
                if prefix is None:
                    continue
                stream = prefixes[prefix]
                if topic.startswith(_DATA_TOPICS[stream]):
                    if base is None:
                        base = int(stamp)
                    current[stream] = base + (times[stream][index[stream]] - t_first)
                    index[stream] += 1
                elif stream not in current or not (topic.endswith("/metadata") or topic.endswith("/camera_info")):
                    continue  # description messages before the first sample (info, intrinsics, tf)
                updates.append((current[stream], mid))
            con.executemany("UPDATE messages SET timestamp = ? WHERE id = ?", updates)
            con.commit()
        finally:
            con.close()
    except sqlite3.Error as exc:
        msg = f"cannot set the message times of {path} to the frames' device times: {exc}"
        raise RecordingWriteError(msg) from exc


def _check_written(path: Path, counts: dict[str, int]) -> None:
    """The recorder reports nothing when it loses frames: count the messages it wrote."""
    topics = _DATA_TOPICS
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            rows = con.execute(
                "SELECT t.name, COUNT(m.id) FROM topics t LEFT JOIN messages m ON m.topic_id = t.id GROUP BY t.name"
            ).fetchall()
        finally:
            con.close()
    except sqlite3.Error as exc:
        msg = f"librealsense wrote {path} but it cannot be read back as rosbag2: {exc}"
        raise RecordingWriteError(msg) from exc
    written = dict.fromkeys(topics, 0)
    for topic, n in rows:
        for stream, prefix in topics.items():
            if topic.startswith(prefix):
                written[stream] += n
    missing = {s: (counts[s], written[s]) for s in topics if written[s] != counts[s]}
    if missing:
        detail = ", ".join(f"{s}: {want} given, {got} written" for s, (want, got) in missing.items())
        msg = f"librealsense recorder lost frames writing {path} ({detail})"
        raise RecordingWriteError(msg)
