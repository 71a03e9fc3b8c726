"""Round trip of every stream kind through SessionWriter -> SessionReader."""

from __future__ import annotations

import json

import numpy as np
import pytest
from store_testutil import pattern

from phenorig.cli import main
from phenorig.store import SessionReader, SessionWriter, StreamError, check_store, store_info


def test_every_stream_kind_round_trips(tmp_path):
    small_camera = {"color_shape": (24, 32, 3), "depth_shape": (24, 32)}
    path = tmp_path / "s.zarr"
    calib = {"depth_scale": 0.001, "color_intrinsics": {"fx": 600.0}}
    with SessionWriter(path, kind="turntable", metadata={"plant_id": "A1", "operator": "kim"}, config={"x": 1}) as w:
        cam = w.add_camera("d435i", **small_camera, ir_shape=(24, 32), calibration=calib, color_codec="lossless",
                           extra_fields={"angle_deg": ("f8", ()), "stop_index": ("i4", ())})
        accel = w.add_stream("cameras/d435i/accel", {"t_device_ns": ("i8", ()), "xyz": ("f4", (3,))})
        imu = w.add_stream("imu/vn100", {"seq": ("i8", ()), "ypr_deg": ("f8", (3,)), "accel_m_s2": ("f8", (3,))})
        tt = w.add_stream("turntable", {"angle_deg": ("f8", ()), "commanded_deg": ("f8", ())})
        ts = w.add_stream("totalstation", {"x_m": ("f8", ()), "y_m": ("f8", ()), "z_m": ("f8", ()), "quality": ("i2", ())})
        for i in range(13):
            cam.append(t_host_ns=1000 + i * 33, t_device_ns=i * 33_000, frame_number=i,
                       color=pattern(i, (24, 32, 3), "u1"), depth=pattern(i, (24, 32), "u2"),
                       ir=pattern(i + 1, (24, 32), "u2"), angle_deg=6.0 * i, stop_index=i)
            tt.append(t_host_ns=1000 + i * 33, angle_deg=6.0 * i, commanded_deg=6.0 * i)
        n = 500
        imu.extend(t_host_ns=np.arange(n) * 5, seq=np.arange(n), ypr_deg=np.random.default_rng(1).normal(size=(n, 3)),
                   accel_m_s2=np.tile([0.0, 0.0, -9.81], (n, 1)))
        accel.extend(t_host_ns=np.arange(40) * 4, t_device_ns=np.arange(40), xyz=np.ones((40, 3), np.float32))
        ts.append(t_host_ns=5, x_m=1.5, y_m=2.5, z_m=0.25, quality=3)
        imu.count_drop(2, reason="queue full")
        w.event("reconnect", "camera d435i reconnected", device="d435i", gap_s=0.5)

    r = SessionReader(path)
    assert r.status == "complete" and r.kind == "turntable"
    assert r.metadata["plant_id"] == "A1" and r.config == {"x": 1}
    assert set(r.clock) == {"monotonic_ns", "utc_ns", "uncertainty_ns"}
    assert r.streams == ["cameras/d435i", "cameras/d435i/accel", "events", "imu/vn100", "totalstation", "turntable"]
    assert r.cameras() == ["d435i"]
    cam = r.stream("cameras/d435i")
    assert len(cam) == 13 and cam.attrs["calibration"] == calib
    for i in range(13):
        np.testing.assert_array_equal(cam["color"][i], pattern(i, (24, 32, 3), "u1"))
        np.testing.assert_array_equal(cam["depth"][i], pattern(i, (24, 32), "u2"))
        np.testing.assert_array_equal(cam["ir"][i], pattern(i + 1, (24, 32), "u2"))
    assert cam["depth"][2:9:3].shape == (3, 24, 32)
    np.testing.assert_array_equal(cam["frame_number"][:], np.arange(13))
    imu = r.stream("imu/vn100")
    assert len(imu) == 500 and imu.dropped == {"queue full": 2}
    np.testing.assert_array_equal(imu["seq"][:], np.arange(500))
    assert r.stream("totalstation").read(0)["x_m"] == 1.5
    ev = r.events()
    assert ev[0]["kind"] == "reconnect" and ev[0]["data"] == {"device": "d435i", "gap_s": 0.5}
    # time slicing and nearest lookup across streams by host time
    assert imu.time_slice(100, 200) == slice(20, 40)
    frames_t = cam.t_host_ns
    idx = r.nearest("imu/vn100", frames_t)
    assert np.all(np.abs(imu.t_host_ns[idx] - frames_t) <= 2)
    assert check_store(path).ok
    info = store_info(path)
    assert {s["stream"]: s["samples"] for s in info["streams"]}["imu/vn100"] == 500
    assert info["compression_ratio"] > 1


def test_jpeg_colour_is_close_and_depth_exact(tmp_path):
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:72, 0:96]
    img = np.stack([xx * 2, yy * 3, (xx + yy)], -1).astype(np.uint8)
    depth = (rng.integers(0, 5000, (72, 96))).astype(np.uint16)
    with SessionWriter(tmp_path / "j.zarr", kind="continuous") as w:
        cam = w.add_camera("c", color_shape=(72, 96, 3), depth_shape=(72, 96), jpeg_quality=95)
        for i in range(6):
            cam.append(t_host_ns=i, t_device_ns=i, frame_number=i, color=img, depth=depth)
    cam = SessionReader(tmp_path / "j.zarr").stream("cameras/c")
    assert cam.attrs["color_codec"] == "jpeg"
    for i in range(6):
        assert np.abs(cam["color"][i].astype(int) - img).mean() < 2.0
        np.testing.assert_array_equal(cam["depth"][i], depth)


def test_wrong_fields_are_rejected_with_names(tmp_path):
    with SessionWriter(tmp_path / "f.zarr", kind="continuous") as w:
        s = w.add_stream("imu/x", {"a": ("f8", (3,))})
        with pytest.raises(StreamError, match=r"missing fields \['a'\]"):
            s.append(t_host_ns=1)
        with pytest.raises(StreamError, match="shape"):
            s.append(t_host_ns=1, a=[1.0, 2.0])
        with pytest.raises(StreamError, match="already added"):
            w.add_stream("imu/x", {"a": ("f8", ())})
        with pytest.raises(StreamError, match="stream name"):
            w.add_stream("../evil", {"a": ("f8", ())})


def test_exception_marks_interrupted(tmp_path):
    path = tmp_path / "i.zarr"
    with pytest.raises(RuntimeError), SessionWriter(path, kind="continuous") as w:
        w.add_stream("turntable", {"angle_deg": ("f8", ())}).append(t_host_ns=1, angle_deg=0.0)
        raise RuntimeError("turntable stalled")
    r = SessionReader(path)
    assert r.status == "interrupted" and "turntable stalled" in r.attrs["reason"]
    assert len(r.stream("turntable")) == 1


def test_cli_info_and_check(tmp_path, capsys):
    path = tmp_path / "c.zarr"
    with SessionWriter(path, kind="continuous") as w:
        w.add_stream("imu/a", {"v": ("f4", ())}).extend(t_host_ns=np.arange(100) * 5_000_000, v=np.zeros(100))
    assert main(["store", "info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    (imu,) = [s for s in info["streams"] if s["stream"] == "imu/a"]
    assert imu["samples"] == 100 and abs(imu["rate_hz"] - 200) < 1e-6 and imu["gaps"] == 0
    assert main(["store", "check", str(path)]) == 0
    assert "ok:" in capsys.readouterr().out
