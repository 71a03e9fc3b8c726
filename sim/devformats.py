"""Simulations written in the devices' own formats, so the real drivers read them.

- RealSense: a librealsense ``.db3`` recording written *by librealsense* through
  :func:`phenorig.drivers.realsense_record.write_recording` (software device + recorder), with the
  simulated D435i's intrinsics, depth units, device timestamps, frame numbers and motion streams;
- Kinect v2: a frame archive (:func:`phenorig.drivers.kinect_archive.write_archive`) that
  ``fake+kinect2://`` replays through the pylibfreenect2 fake;
- serial: framed transcripts (:class:`phenorig.drivers.transports.TranscriptWriter`) of the Zaber
  turntable dialogue (host commands and device replies), VN-100 ``$VNYMR`` output with valid
  checksums and total-station NMEA (``$PTNL,PJK`` + ``$GPGGA``), all produced by the drivers' own
  encoders from the simulated motion;
- CAN: a candump ``.log`` of the CAN IMU (DBC-encoded with the drivers' ``imu.dbc``).

Every writer also returns the values it encoded, so fixtures can carry their expected decoded
output next to them (CONVENTIONS.md 5).
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from phenorig.sim.errors import SimError
from phenorig.sim.rigs import RowPlan
from phenorig.sim.sensors.imu import G, simulate_imu
from phenorig.sim.spec import SimSpec
from phenorig.sim.writers import ZABER_COUNTS_PER_REV, device_time, simulate_row, simulate_turntable


def _need_kind(spec: SimSpec, kinds: tuple[str, ...], what: str) -> None:
    if spec.rig.kind not in kinds:
        msg = f"{what} needs a rig of kind {' or '.join(kinds)}, the spec has kind = {spec.rig.kind!r}"
        raise SimError(msg)


# -- cameras ----------------------------------------------------------------------------------------


def write_d435i_recording(path: str | Path, spec: SimSpec, *, plant_index: int = 0, max_frames: int | None = None,
                          workers: int = 2) -> dict[str, Any]:
    """Render a turntable session of plant ``plant_index`` through the D435i and write it as a
    librealsense ``.db3``. Returns what a player should find (intrinsics, frame numbers, times)."""
    from phenorig.drivers.camera import MotionSample
    from phenorig.drivers.realsense_record import write_recording

    _need_kind(spec, ("turntable", "turntable-continuous"), "a RealSense recording")
    if spec.rig.sensor != "d435i":
        msg = f"a RealSense recording needs sensor = 'd435i', the spec has {spec.rig.sensor!r}"
        raise SimError(msg)
    sim = simulate_turntable(spec, plant_index)
    n = len(sim.plan.t_ns) if max_frames is None else min(max_frames, len(sim.plan.t_ns))
    t_host = sim.plan.t_ns[:n]
    t_dev = device_time(t_host)
    frames = []
    for i, frame in sim.frames(workers):
        if i >= n:
            break
        frames.append((int(t_dev[i]), frame.color, frame.depth_raw))
    motion: list[Any] = []
    cam2world = sim.plan.cam2world
    rng = np.random.default_rng([spec.rig.seed, 9, plant_index])
    for kind, rate in (("accel", 250.0), ("gyro", 200.0)):
        t = (t_host[0] + np.arange(int((t_host[-1] - t_host[0]) * rate / 1e9) + 1) * (1e9 / rate)).astype(np.int64)
        xyz = simulate_imu(lambda tt: np.repeat(cam2world[None], len(tt), axis=0), t, rate, kind, rng, spec.rig.noise_scale)
        td = device_time(t)
        motion += [MotionSample(kind, int(th), int(tv), k + 1, tuple(float(x) for x in v))
                   for k, (th, tv, v) in enumerate(zip(t, td, xyz, strict=True))]
    info = sim.sensor.info
    write_recording(path, calibration=sim.sensor.calibration, frames=frames, motion=motion, fps=spec.rig.fps,
                    serial=info.serial, name=info.model, frame_numbers=range(1, n + 1), firmware=info.firmware)
    return {"frames": n, "frame_numbers": list(range(1, n + 1)), "t_device_ns": [int(t) for t in t_dev],
            "calibration": sim.sensor.calibration.to_dict(), "serial": info.serial, "name": info.model,
            "accel_samples": sum(1 for m in motion if m.stream == "accel"),
            "gyro_samples": sum(1 for m in motion if m.stream == "gyro"),
            "angle_deg": [float(a) for a in sim.plan.reported_deg[:n]]}


def write_kinect_archive(path: str | Path, spec: SimSpec, *, plant_index: int = 0, max_frames: int | None = None,
                         workers: int = 2) -> dict[str, Any]:
    """Render a turntable session through the Kinect v2 and write a frame archive (float mm depth, IR)."""
    from phenorig.drivers.kinect_archive import ColorParams, IrParams, write_archive

    _need_kind(spec, ("turntable", "turntable-continuous"), "a Kinect archive")
    if spec.rig.sensor != "kinect_v2":
        msg = f"a Kinect archive needs sensor = 'kinect_v2', the spec has {spec.rig.sensor!r}"
        raise SimError(msg)
    sim = simulate_turntable(spec, plant_index)
    n = len(sim.plan.t_ns) if max_frames is None else min(max_frames, len(sim.plan.t_ns))
    t_dev = device_time(sim.plan.t_ns[:n])
    frames = []
    for i, frame in sim.frames(workers):
        if i >= n:
            break
        frames.append((int(t_dev[i]), frame.color, (frame.depth_m * 1000.0).astype(np.float32), frame.ir.astype(np.float32)))
    cal = sim.sensor.calibration
    d, c = cal.depth, cal.color
    k1, k2, p1, p2, k3 = d.coeffs
    ir = IrParams(fx=d.fx, fy=d.fy, cx=d.ppx, cy=d.ppy, k1=k1, k2=k2, k3=k3, p1=p1, p2=p2)
    color = ColorParams(fx=c.fx, fy=c.fy, cx=c.ppx, cy=c.ppy)
    write_archive(path, frames, ir, color, serial=sim.sensor.info.serial, fps=spec.rig.fps)
    return {"frames": n, "t_device_ns": [int(t) for t in t_dev], "ir_params": ir.to_dict(), "color_params": color.to_dict(),
            "angle_deg": [float(a) for a in sim.plan.reported_deg[:n]]}


# -- serial -------------------------------------------------------------------------------------------


def write_zaber_transcript(path: str | Path, spec: SimSpec, *, plant_index: int = 0, device: int = 1,
                           axis: int = 1) -> dict[str, Any]:
    """The host <-> Zaber dialogue of a step-and-shoot session: per stop ``move abs``, the BUSY reply,
    then ``get pos`` polls until IDLE at the reached position (in microsteps)."""
    from phenorig.drivers.transports import FROM_DEVICE, TO_DEVICE, TranscriptWriter
    from phenorig.drivers.zaber import encode_command, encode_reply

    _need_kind(spec, ("turntable",), "a Zaber step-and-shoot transcript")
    plan = simulate_turntable(spec, plant_index).plan
    per_deg = ZABER_COUNTS_PER_REV / 360.0
    out: list[dict[str, Any]] = []
    with TranscriptWriter(path) as w:
        for i, t in enumerate(plan.t_ns):
            target = int(round(plan.commanded_deg[i] * per_deg))
            reached = int(round(plan.reported_deg[i] * per_deg))
            t0 = int(t) - 550_000_000
            w.write(t0, encode_command(device, axis, f"move abs {target}"), TO_DEVICE)
            w.write(t0 + 3_000_000, encode_reply(device, axis, reply="OK", status="BUSY", data="0"), FROM_DEVICE)
            mid = int(round((reached + (out[-1]["position"] if out else 0)) / 2))
            for k, (status, pos) in enumerate((("BUSY", mid), ("IDLE", reached))):
                tp = t0 + 250_000_000 * (k + 1)
                w.write(tp, encode_command(device, axis, "get pos"), TO_DEVICE)
                w.write(tp + 3_000_000, encode_reply(device, axis, reply="OK", status=status, data=str(pos)), FROM_DEVICE)
            out.append({"stop": i, "target": target, "position": reached, "angle_deg": reached / per_deg})
    return {"stops": out, "counts_per_rev": ZABER_COUNTS_PER_REV, "device": device, "axis": axis}


def _row_attitude_ned(plan: RowPlan, t: np.ndarray, rng: np.random.Generator, noise_scale: float) -> dict[str, np.ndarray]:
    """VN-100 outputs in its NED body frame (x forward, y right, z down) for the platform's FLU motion;
    heading from north with the row's +x pointing east (``row2site``)."""
    pp = plan.params
    yaw, pitch, roll = plan.attitude(t)

    def imu_pose(tt: np.ndarray) -> np.ndarray:
        m = plan.platform2row(tt)
        m[:, :3, 3] += m[:, :3, :3] @ np.asarray(pp.imu_lever_m)
        return m

    rate = 1e9 / float(np.median(np.diff(t))) if len(t) > 1 else 40.0
    acc = simulate_imu(imu_pose, t, rate, "accel", rng, noise_scale)
    gyr = simulate_imu(imu_pose, t, rate, "gyro", rng, noise_scale)
    flip = np.array([1.0, -1.0, -1.0])
    heading = (90.0 - np.degrees(yaw)) % 360.0
    heading = (heading + 180.0) % 360.0 - 180.0
    att_sd = np.array([0.5, 0.1, 0.1]) * noise_scale
    ypr = np.stack([heading, -np.degrees(pitch), np.degrees(roll)], -1) + rng.normal(0, 1, (len(t), 3)) * att_sd
    # earth field (gauss) north 0.2, down 0.45, rotated into the body
    mag = np.stack([0.2 * np.cos(np.radians(heading)), -0.2 * np.sin(np.radians(heading)), np.full(len(t), 0.45)], -1)
    return {"ypr": ypr, "accel": acc * flip, "gyro": gyr * flip, "mag": mag}


def _lead_in(t: np.ndarray, lead_in_s: float, period_ns: int) -> tuple[np.ndarray, int]:
    """Sample times with ``lead_in_s`` of standing still before the pass: (all times, lead-in count)."""
    n = int(round(lead_in_s * 1e9 / period_ns)) if lead_in_s > 0 else 0
    before = int(t[0]) - period_ns * np.arange(n, 0, -1, dtype=np.int64)
    return np.concatenate([before, t]), n


def write_vn100_transcript(path: str | Path, spec: SimSpec, *, max_s: float | None = None,
                           lead_in_s: float = 0.0) -> dict[str, Any]:
    """``$VNYMR`` at ``rig.imu_rate_hz`` (one of the VN-100's async rates) during a row pass.

    ``lead_in_s``: the platform stands at the start of the row that long before it drives off
    (the pass's first sample held), as when an operator starts recording before the pass."""
    from phenorig.drivers.transports import FROM_DEVICE, TranscriptWriter
    from phenorig.drivers.vectornav import ASYNC_RATES, encode_vnymr

    _need_kind(spec, ("row",), "a VN-100 transcript")
    rate = spec.rig.imu_rate_hz
    if int(rate) not in ASYNC_RATES or rate != int(rate):
        msg = f"imu_rate_hz = {rate} in [rig] is not a VN-100 async rate ({', '.join(map(str, ASYNC_RATES))})"
        raise SimError(msg)
    plan = simulate_row(spec).plan
    t1 = int(plan.t_ns[-1]) if max_s is None else int(plan.t_ns[0] + max_s * 1e9)
    t = np.arange(int(plan.t_ns[0]), t1 + 1, int(1e9 / rate), dtype=np.int64)
    s = _row_attitude_ned(plan, t, np.random.default_rng([spec.rig.seed, 10]), spec.rig.noise_scale)
    t, lead = _lead_in(t, lead_in_s, int(1e9 / rate))
    records = []
    with TranscriptWriter(path) as w:
        for i, ti in enumerate(t):
            k = max(0, i - lead)
            gyro = tuple(s["gyro"][k]) if i >= lead else (0.0, 0.0, 0.0)
            line = encode_vnymr(tuple(s["ypr"][k]), tuple(s["mag"][k]), tuple(s["accel"][k]), gyro)
            w.write(int(ti), line, FROM_DEVICE)
            records.append({"t_host_ns": int(ti), "ypr_deg": [round(float(v), 3) for v in s["ypr"][k]]})
    return {"rate_hz": rate, "records": records}


def write_totalstation_transcript(path: str | Path, spec: SimSpec, *, max_s: float | None = None,
                                  sentences: tuple[str, ...] = ("PJK", "GGA"), lead_in_s: float = 0.0) -> dict[str, Any]:
    """The SPS930's NMEA stream (prism at 20 Hz): ``$PTNL,PJK`` local grid + ``$GPGGA`` geodetic.

    ``lead_in_s``: the prism stands at its start position that long before the pass (see
    :func:`write_vn100_transcript`)."""
    from phenorig.drivers.fakes.totalstation import DATE, ORIGIN
    from phenorig.drivers.nmea import encode_gga, encode_pjk
    from phenorig.drivers.transports import FROM_DEVICE, TranscriptWriter
    from phenorig.sim.writers import _site_transform

    _need_kind(spec, ("row",), "a total-station transcript")
    plan = simulate_row(spec).plan
    pp = plan.params
    t1 = int(plan.t_ns[-1]) if max_s is None else int(plan.t_ns[0] + max_s * 1e9)
    t = np.arange(int(plan.t_ns[0]), t1 + 1, int(1e9 / pp.total_station_hz), dtype=np.int64)
    t, lead = _lead_in(t, lead_in_s, int(1e9 / pp.total_station_hz))
    prism = plan.platform2row(np.maximum(t, t[lead])) @ np.array([*pp.prism_lever_m, 1.0])
    rng = np.random.default_rng([spec.rig.seed, 11])
    site = (prism @ _site_transform().T)[:, :3] + rng.normal(0, pp.total_station_sigma_m, (len(t), 3)) * spec.rig.noise_scale
    tod0 = 36000.0
    records = []
    with TranscriptWriter(path) as w:
        for i, ti in enumerate(t):
            e, n, h = (float(v) for v in site[i])
            tod = tod0 + (ti - t[0]) / 1e9
            data = b""
            if "PJK" in sentences:
                data += encode_pjk(tod, DATE, n, e, h, quality=3, satellites=14, dop=1.2)
            if "GGA" in sentences:
                lat = ORIGIN[0] + (n - 2000.0) / 111_320.0
                lon = ORIGIN[1] + (e - 1000.0) / (111_320.0 * math.cos(math.radians(ORIGIN[0])))
                data += encode_gga(tod, lat, lon, ORIGIN[2] + h - 300.0 - 47.0, quality=4, satellites=14, hdop=0.8, geoid_sep=47.0)
            w.write(int(ti), data, FROM_DEVICE)
            records.append({"t_host_ns": int(ti), "northing_m": round(n, 3), "easting_m": round(e, 3), "height_m": round(h, 3)})
    return {"rate_hz": pp.total_station_hz, "date": list(DATE), "records": records}


def write_can_imu_log(path: str | Path, spec: SimSpec, *, rate_hz: float = 100.0, max_s: float | None = None,
                      dbc_out: str | Path | None = None) -> dict[str, Any]:
    """A candump ``.log`` of the CAN IMU on the platform (the drivers' DBC), plus a copy of the DBC."""
    from phenorig.drivers.canimu import default_dbc_path, load_dbc
    from phenorig.drivers.fakes.canimu import encode_can_sample, write_can_log

    _need_kind(spec, ("row",), "a CAN IMU log")
    db = load_dbc()
    plan = simulate_row(spec).plan
    t1 = int(plan.t_ns[-1]) if max_s is None else int(plan.t_ns[0] + max_s * 1e9)
    t = np.arange(int(plan.t_ns[0]), t1 + 1, int(1e9 / rate_hz), dtype=np.int64)
    s = _row_attitude_ned(plan, t, np.random.default_rng([spec.rig.seed, 12]), spec.rig.noise_scale)
    epoch = 1_750_000_000.0
    msgs = []
    for i, ti in enumerate(t):
        rel = (ti - t[0]) / 1e9
        msgs += encode_can_sample(db, i, round(rel * 1e6), tuple(s["ypr"][i]), tuple(s["gyro"][i]), tuple(s["accel"][i]),
                                  timestamp=epoch + rel, channel="can0")
    write_can_log(path, msgs)
    if dbc_out is not None:
        shutil.copyfile(default_dbc_path(), dbc_out)
    return {"samples": len(t), "messages": len(msgs), "rate_hz": rate_hz,
            "first_ypr_deg": [round(float(v), 2) for v in s["ypr"][0]], "gravity_m_s2": G}
