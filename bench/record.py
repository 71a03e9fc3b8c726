"""Recording benchmark (issue 6, item 8): every device at once, in real time, through the daemon code.

Part 1, real time (``--duration``, >= 300 s for the issue's figure): the daemon's own
:class:`~phenorig.daemon.supervisor.Rig` and continuous :class:`~phenorig.daemon.session.Session`
record, all at once:

* D435i 1280x720 RGB-D @ 30 Hz + accel 250 Hz + gyro 200 Hz, and a Kinect v2 (colour 1920x1080,
  depth + IR 512x424) @ 30 Hz: camera-like frames (bench/_frames.py) served in a loop at the
  device's rate by a looping :class:`~phenorig.drivers.camera.Camera` (a 5-minute recording of
  either camera would be tens of GB, so the frames repeat; timestamps, frame numbers and pacing
  are a live camera's);
* VN-100 @ 200 Hz, total station @ 20 Hz, Zaber turntable rotating (status polled at 10 Hz): the
  real drivers on their pty fakes (``fake+vectornav://``, ``fake+nmea-ts://``, ``fake+zaber://``).

Reported: samples and drops per stream (goal 0), CPU of this process (all threads, the serial fakes
included) as % of the 2 cores (goal <= 70 %), RSS peak and trend (goal <= 1.5 GB, flat), MB/s
written to disk and compression ratio.

Part 2, max rate (not real time): the same D435i frames ingested as fast as possible through the
recorder pipeline (queue -> writer thread -> store) vs librealsense's own recorder
(``rs.recorder`` on a software device, drivers/realsense_record.py) in the same run; fps and the ratio.

    python bench/record.py [--duration 300] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _frames import make_frames  # noqa: E402

from phenorig.daemon.config import from_dict  # noqa: E402
from phenorig.daemon.recorder import Recorder  # noqa: E402
from phenorig.daemon.session import Session, SessionRequest  # noqa: E402
from phenorig.daemon.supervisor import Rig, device_kind  # noqa: E402
from phenorig.drivers.camera import Camera, CameraCalibration, DeviceInfo, Extrinsics, Frameset, Intrinsics, MotionSample  # noqa: E402
from phenorig.store import SessionWriter  # noqa: E402

CORES = os.cpu_count() or 2


class LoopCamera(Camera):
    """A camera that serves a few frames in a loop at ``fps`` (and IMU samples), paced like a live device."""

    def __init__(self, url: str, *, color: list[np.ndarray], depth: list[np.ndarray], ir: bool, fps: float,
                 calibration: CameraCalibration, info: DeviceInfo, motion: bool) -> None:
        super().__init__(url)
        self.color, self.depth, self.with_ir = color, depth, ir
        self.fps = fps
        self._cal, self._info = calibration, info
        self.motion = motion
        self.n = 0
        self._t0 = 0.0
        self._mt = {"accel": 0, "gyro": 0}

    @classmethod
    def from_url(cls, url: Any, **kwargs: Any) -> LoopCamera:  # pragma: no cover - built by the bench
        raise TypeError("LoopCamera is built by bench/record.py")

    @property
    def calibration(self) -> CameraCalibration:
        return self._cal

    @property
    def info(self) -> DeviceInfo:
        return self._info

    def _start(self) -> None:
        self._t0 = time.monotonic()

    def _stop(self) -> None:
        pass

    def _wait_internal(self, timeout: float) -> Frameset | None:
        due = self._t0 + self.n / self.fps
        wait = due - time.monotonic()
        if wait > timeout:
            time.sleep(timeout)
            return None
        if wait > 0:
            time.sleep(wait)
        k = self.n % len(self.color)
        self.n += 1
        ir = self.depth[k] if self.with_ir else None
        t_dev = int(self.n * 1e9 / self.fps)
        return Frameset(time.monotonic_ns(), t_dev, "hardware_clock", self.n, self.color[k], self.depth[k], ir)

    def poll_motion(self) -> list[MotionSample]:
        if not self.motion or not self._t0:
            return []
        out = []
        now = time.monotonic() - self._t0
        t_host = time.monotonic_ns()
        for stream, rate, xyz in (("accel", 250.0, (0.0, -9.81, 0.1)), ("gyro", 200.0, (0.001, 0.0, -0.002))):
            due = int(now * rate)
            while self._mt[stream] < due:
                self._mt[stream] += 1
                i = self._mt[stream]
                out.append(MotionSample(stream, t_host, int(i * 1e9 / rate), i, xyz))
        return out


def _calibration(w: int, h: int, dw: int, dh: int, f: float, df: float, scale: float) -> CameraCalibration:
    color = Intrinsics(w, h, f, f, w / 2, h / 2, model="inverse_brown_conrady")
    depth = Intrinsics(dw, dh, df, df, dw / 2, dh / 2, model="brown_conrady")
    return CameraCalibration(color=color, depth=depth, depth_to_color=Extrinsics(translation=(0.015, 0.0, 0.0)), depth_scale=scale,
                             ir=depth if (dw, dh) == (512, 424) else None)


def _rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _du(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def realtime(root: Path, duration: float, log) -> dict[str, Any]:
    d435 = make_frames(8, 1280, 720, seed=1)
    kc = make_frames(4, 1920, 1080, seed=2)
    kd = make_frames(4, 512, 424, seed=3)
    cameras = {
        "loop+d435i://bench": lambda url: LoopCamera(
            url, color=[c for c, _ in d435], depth=[d for _, d in d435], ir=False, fps=30.0,
            calibration=_calibration(1280, 720, 1280, 720, 910.0, 640.0, 0.001),
            info=DeviceInfo("Intel RealSense D435I (bench loop)", "BENCH435"), motion=True),
        "loop+kinect2://bench": lambda url: LoopCamera(
            url, color=[c for c, _ in kc], depth=[d for _, d in kd], ir=True, fps=30.0,
            calibration=_calibration(1920, 1080, 512, 424, 1060.0, 365.0, 0.001),
            info=DeviceInfo("Kinect v2 (bench loop)", "BENCHK2"), motion=False),
    }

    def opener(url: str) -> Any:
        if url in cameras:
            return cameras[url](url)
        from phenorig.drivers.registry import open_device

        return open_device(url)

    def kind_of(url: str) -> str:
        return "camera" if url in cameras else device_kind(url)

    devices = {
        "turntable": "fake+zaber://",
        "d435i": "loop+d435i://bench",
        "kinect": "loop+kinect2://bench",
        "vn100": "fake+vectornav://?fake_rate=200",
        "totalstation": "fake+nmea-ts://?fake_rate=20",
    }
    cfg = from_dict({
        "daemon": {"data_root": str(root / "data"), "min_free_gb": 1.0},
        "continuous": {"turntable_poll_hz": 10.0},
        "devices": devices,
    })
    rig = Rig(dict(cfg.devices), config=cfg.supervisor, opener=opener, kind_of=kind_of).start()
    samples: list[tuple[float, float, float]] = []  # (t, cpu_s, rss_mb)
    stop = threading.Event()

    def sampler() -> None:
        while not stop.wait(5.0):
            samples.append((time.monotonic(), _cpu_s(), _rss_mb()))
            s = session.progress
            log(f"  {samples[-1][0] - t0:6.0f} s  RSS {samples[-1][2]:6.0f} MB  written {sum(s.get('written', {}).values())} samples, "
                f"dropped {s.get('dropped', 0)}")

    try:
        if not rig.wait_ready(30):
            raise RuntimeError(f"bench devices did not come up: {rig.status()}")
        session = Session(rig, cfg, SessionRequest(kind="continuous", plant_id="bench", campaign="bench",
                                                   duration_s=duration, speed_deg_s=6.0, frames=0))
        t0 = time.monotonic()
        samples.append((t0, _cpu_s(), _rss_mb()))
        th = threading.Thread(target=sampler, daemon=True)
        th.start()
        res = session.run()
        t1 = time.monotonic()
        samples.append((t1, _cpu_s(), _rss_mb()))
    finally:
        stop.set()
        rig.close()
    path = Path(res.path)
    on_disk = _du(path)
    raw = sum(s.raw_bytes for s in session.recorder.sinks.values())
    wall = t1 - t0
    cpu = samples[-1][1] - samples[0][1]
    rss = [s[2] for s in samples]
    # after the first scalar chunks have cycled (16384 samples: 82 s of the 200 Hz IMU) RSS must stay flat
    first = [s[2] for s in samples if 60 < s[0] - t0 <= 120] or rss[:1]
    last = [s[2] for s in samples if t1 - s[0] <= 60] or rss[-1:]
    from phenorig.store import SessionReader

    reader = SessionReader(path, verify=False)
    streams = {}
    for name, st in res.streams.items():
        t = reader.stream(name)["t_host_ns"][:] if st["written"] > 1 else np.zeros(1, np.int64)
        span = max((int(t[-1]) - int(t[0])) / 1e9, 1e-9)
        streams[name] = {"written": st["written"], "dropped": st["dropped_total"], "rate_hz": round((len(t) - 1) / span, 1),
                         "dropped_by_reason": st["dropped"], "queue_high_water": st["high_water"], "queue_max": st["queue_max"]}
    out = {
        "status": res.status, "reason": res.reason, "duration_s": round(wall, 1), "streams": streams,
        "dropped_total": sum(s["dropped"] for s in streams.values()),
        "cpu_percent_of_cores": round(100 * cpu / wall / CORES, 1), "cores": CORES,
        "rss_peak_mb": round(max(rss), 0), "rss_second_minute_mb": round(statistics.median(first), 0),
        "rss_last_minute_mb": round(statistics.median(last), 0),
        "written_mb_s": round(on_disk / 1e6 / wall, 2), "raw_mb_s": round(raw / 1e6 / wall, 2),
        "compression_ratio": round(raw / max(on_disk, 1), 2), "store": str(path),
    }
    return out


def max_rate(root: Path, n: int) -> dict[str, Any]:
    frames = make_frames(16, 1280, 720, seed=4)
    cal = _calibration(1280, 720, 1280, 720, 910.0, 640.0, 0.001)
    # ours: the recorder pipeline (bounded queue -> writer thread -> store), the producer waiting when full
    path = root / "maxrate.zarr"
    t0 = time.perf_counter()
    w = SessionWriter(path, kind="continuous", metadata={"plant_id": "bench"})
    rec = Recorder(w)
    sink = rec.camera("d435i", color_shape=(720, 1280, 3), depth_shape=(720, 1280), calibration=cal.to_dict(), info={})
    for i in range(n):
        c, d = frames[i % len(frames)]
        item = {"t_host_ns": time.monotonic_ns(), "t_device_ns": i * 33_333_333, "frame_number": i + 1, "color": c, "depth": d}
        while sink.queued >= sink.maxsize - 1:
            time.sleep(0.001)
        sink.put(item)
    rec.close()
    w.close()
    ours_s = time.perf_counter() - t0
    ours_disk = _du(path)
    # librealsense's recorder on the same frames
    from phenorig.drivers.errors import RecordingWriteError
    from phenorig.drivers.realsense_record import write_recording

    m = min(n, 150)
    problems = []
    for attempt in range(3):  # librealsense's recorder sometimes loses a frame at full rate: that run does not count
        rs_path = root / f"rs{attempt}.db3"
        t0 = time.perf_counter()
        try:
            write_recording(rs_path, calibration=cal, frames=[(i * 33_333_333, *frames[i % len(frames)]) for i in range(m)])
        except RecordingWriteError as exc:
            problems.append(str(exc))
            written = re.search(r"depth: \d+ given, (\d+) written", str(exc))
            if attempt == 2 and written and rs_path.exists():  # count what it did write, in the time it took
                rs_s, m = time.perf_counter() - t0, int(written.group(1))
                break
            continue
        rs_s = time.perf_counter() - t0
        break
    else:
        return {"frames": n, "phenorig_fps": round(n / ours_s, 1), "librealsense_error": problems}
    raw = sum(c.nbytes + d.nbytes for c, d in frames) / len(frames)
    return {
        "frames": n, "phenorig_fps": round(n / ours_s, 1), "phenorig_dropped": sum(sink.dropped.values()),
        "phenorig_compression": round(n * raw / ours_disk, 2),
        "librealsense_frames": m, "librealsense_fps": round(m / rs_s, 1),
        "librealsense_compression": round(m * raw / rs_path.stat().st_size, 2),
        "ratio": round((n / ours_s) / (m / rs_s), 2),
        "librealsense_failed_runs": problems,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=300.0, help="real-time part, seconds (issue: >= 300)")
    ap.add_argument("--max-rate-frames", type=int, default=300)
    ap.add_argument("--dir", default=None, help="directory on the disk to measure (default: a temp dir)")
    ap.add_argument("--keep", action="store_true", help="keep the stores")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    def log(msg: str) -> None:
        if not args.json:
            print(msg, file=sys.stderr, flush=True)

    tmp = Path(tempfile.mkdtemp(prefix="phenorig-bench-record-", dir=args.dir))
    try:
        log(f"real time: every device at once for {args.duration:.0f} s")
        rt = realtime(tmp, args.duration, log)
        log(f"max rate: {args.max_rate_frames} D435i frames, phenorig recorder vs librealsense recorder")
        mr = max_rate(tmp, args.max_rate_frames)
    finally:
        if not args.keep:
            shutil.rmtree(tmp, ignore_errors=True)
    goals = {
        "dropped_0": rt["dropped_total"] == 0,
        "cpu_le_70": rt["cpu_percent_of_cores"] <= 70.0,
        "rss_le_1500mb": rt["rss_peak_mb"] <= 1500,
        # needs a second and a last minute that do not overlap: None (not measured) on short runs
        "rss_flat": rt["rss_last_minute_mb"] <= rt["rss_second_minute_mb"] * 1.1 + 50 if rt["duration_s"] >= 180 else None,
    }
    result = {"realtime": rt, "max_rate": mr, "goals": goals}
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"real time, {rt['duration_s']:.0f} s, session {rt['status']} {rt['reason']}")
    print(f"{'stream':<26}{'samples':>9}{'rate Hz':>9}{'dropped':>9}{'queue peak/max':>16}")
    for name, s in rt["streams"].items():
        print(f"{name:<26}{s['written']:>9}{s['rate_hz']:>9.1f}{s['dropped']:>9}{s['queue_high_water']:>10}/{s['queue_max']}")
    print(f"CPU {rt['cpu_percent_of_cores']:.0f} % of {rt['cores']} cores (goal <= 70 %); RSS peak {rt['rss_peak_mb']:.0f} MB, "
          f"second minute {rt['rss_second_minute_mb']:.0f} MB, last minute {rt['rss_last_minute_mb']:.0f} MB (goal <= 1500, flat)")
    print(f"written {rt['written_mb_s']:.1f} MB/s on disk from {rt['raw_mb_s']:.1f} MB/s raw: compression {rt['compression_ratio']:.1f}x")
    if "librealsense_error" in mr:
        print(f"max rate D435i 1280x720: phenorig {mr['phenorig_fps']:.1f} fps; librealsense recorder failed: {mr['librealsense_error']}")
    else:
        print(f"max rate D435i 1280x720: phenorig {mr['phenorig_fps']:.1f} fps vs librealsense recorder {mr['librealsense_fps']:.1f} fps "
              f"= {mr['ratio']:.2f}x (compression {mr['phenorig_compression']:.1f}x vs {mr['librealsense_compression']:.1f}x)")
    print("goals: " + ", ".join(f"{k} {'not measured' if v is None else 'met' if v else 'NOT met'}" for k, v in goals.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
