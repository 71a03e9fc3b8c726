"""Regenerate ``legacy_d435i_v2.55.bag`` + ``.json``: a ROS1 recording written by librealsense 2.55.

librealsense 2.59 writes only rosbag2 ``.db3``, so a legacy ROS1 ``.bag`` can only come from an
older librealsense. Run with pyrealsense2 2.55 in a separate venv (not the project's)::

    python3 -m venv /tmp/rs255 && /tmp/rs255/bin/pip install pyrealsense2==2.55.1.6486 numpy
    /tmp/rs255/bin/python tests/drivers/data/make_legacy_bag.py tests/drivers/data

The recording is made the same way as phenorig.drivers.realsense_record (software_device +
recorder); the .json beside it is the expected decoded output (CONVENTIONS.md 5).
"""

import gc
import json
import sys
from pathlib import Path

import numpy as np
import pyrealsense2 as rs

W, H = 16, 12
NUMBERS = [1, 2, 4]  # frame 3 lost


def intrinsics(model, coeffs, fx):
    i = rs.intrinsics()
    i.width, i.height, i.fx, i.fy, i.ppx, i.ppy = W, H, fx, fx + 0.25, W / 2 + 0.5, H / 2 - 0.25
    i.model, i.coeffs = model, coeffs
    return i


def main(out: Path) -> None:
    bag = out / "legacy_d435i_v2.55.bag"
    bag.unlink(missing_ok=True)
    dev = rs.software_device()
    for info, value in ((rs.camera_info.name, "Intel RealSense D435I"), (rs.camera_info.serial_number, "111122223333"),
                        (rs.camera_info.firmware_version, "5.12.7.100")):
        dev.register_info(info, value)
    ds, cs, ms = dev.add_sensor("Stereo Module"), dev.add_sensor("RGB Camera"), dev.add_sensor("Motion Module")
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid, vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = rs.stream.depth, 0, 0, W, H, 30, 2, rs.format.z16
    vs.intrinsics = intrinsics(rs.distortion.brown_conrady, [0.0] * 5, 15.5)
    dp = ds.add_video_stream(vs)
    ds.add_read_only_option(rs.option.depth_units, 0.001)
    vc = rs.video_stream()
    vc.type, vc.index, vc.uid, vc.width, vc.height, vc.fps, vc.bpp, vc.fmt = rs.stream.color, 0, 1, W, H, 30, 3, rs.format.rgb8
    vc.intrinsics = intrinsics(rs.distortion.inverse_brown_conrady, [0.1, -0.2, 0.001, 0.002, 0.03], 14.5)
    cp = cs.add_video_stream(vc)
    motion = []
    for kind, uid, fps in ((rs.stream.accel, 2, 250), (rs.stream.gyro, 3, 200)):
        m = rs.motion_stream()
        m.type, m.index, m.uid, m.fps, m.fmt = kind, 0, uid, fps, rs.format.motion_xyz32f
        motion.append(ms.add_motion_stream(m))
    ext = rs.extrinsics()
    ext.rotation, ext.translation = [1, 0, 0, 0, 1, 0, 0, 0, 1], [0.015, 0.0, 0.0]
    dp.register_extrinsics_to(cp, ext)
    dev.create_matcher(rs.matchers.dlr_c)
    rec = rs.recorder(str(bag), dev)
    wrapped = {s.get_info(rs.camera_info.name): s for s in rec.query_sensors()}
    opened = [(wrapped["Stereo Module"], dp), (wrapped["RGB Camera"], cp), (wrapped["Motion Module"], motion)]
    for s, p in opened:
        s.open(p)
        s.start(lambda f: None)
    rng = np.random.default_rng(255)
    expected = []
    for k, n in enumerate(NUMBERS):
        ts = 5000.0 + k * 33.25
        depth = rng.integers(0, 4000, (H, W), dtype=np.uint16)
        color = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
        for sensor, prof, pix, bpp in ((ds, dp, depth, 2), (cs, cp, color, 3)):
            f = rs.software_video_frame()
            f.pixels, f.bpp, f.stride, f.timestamp = pix, bpp, W * bpp, ts
            f.domain, f.frame_number, f.profile = rs.timestamp_domain.hardware_clock, n, prof.as_video_stream_profile()
            if bpp == 2:
                f.depth_units = 0.001
            sensor.on_video_frame(f)
        for prof in motion:
            v = rs.vector()
            v.x, v.y, v.z = 0.5, 9.75, float(k)
            mf = rs.software_motion_frame()
            mf.data, mf.timestamp, mf.domain, mf.frame_number = v, ts + 1.0, rs.timestamp_domain.hardware_clock, k + 1
            mf.profile = prof.as_motion_stream_profile()
            ms.on_motion_frame(mf)
        expected.append({"frame_number": n, "t_device_ns": round(ts * 1e6), "depth": depth.tolist(), "color": color.tolist()})
    for s, _ in opened:
        s.stop()
        s.close()
    del opened, wrapped, s, rec
    gc.collect()
    (out / "legacy_d435i_v2.55.json").write_text(json.dumps({
        "serial": "111122223333", "firmware": "5.12.7.100", "width": W, "height": H,
        "color_fx": 14.5, "color_model": "inverse_brown_conrady", "depth_fx": 15.5, "translation": [0.015, 0.0, 0.0],
        "motion_samples": 2 * len(NUMBERS), "frames": expected}))


if __name__ == "__main__":
    main(Path(sys.argv[1]))
