"""Several writer threads feeding their own streams of one session at once."""

from __future__ import annotations

import threading

import numpy as np
from store_testutil import pattern

from phenorig.store import SessionReader, SessionWriter, check_store


def test_parallel_writer_threads(tmp_path):
    path = tmp_path / "t.zarr"
    errors: list[BaseException] = []
    with SessionWriter(path, kind="continuous", flush_interval_s=0.02) as w:
        cams = [w.add_camera(f"c{k}", color_shape=(16, 20, 3), depth_shape=(16, 20), color_codec="lossless") for k in range(2)]
        imus = [w.add_stream(f"imu/i{k}", {"seq": ("i8", ()), "v": ("f4", (3,))}) for k in range(3)]

        def feed_cam(cam, k):
            try:
                for i in range(60):
                    cam.append(t_host_ns=i, t_device_ns=i, frame_number=i, color=pattern(i + k, (16, 20, 3), "u1"),
                               depth=pattern(i * 2 + k, (16, 20), "u2"))
            except BaseException as exc:  # surfaced to the main thread below
                errors.append(exc)

        def feed_imu(imu, k):
            try:
                for i in range(3000):
                    imu.append(t_host_ns=i, seq=i * 10 + k, v=[i, k, -i])
                    if i % 500 == 0:
                        w.event("tick", f"imu {k} at {i}")
            except BaseException as exc:
                errors.append(exc)

        threads = [threading.Thread(target=feed_cam, args=(c, k)) for k, c in enumerate(cams)]
        threads += [threading.Thread(target=feed_imu, args=(m, k)) for k, m in enumerate(imus)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    assert not errors
    r = SessionReader(path)
    for k in range(2):
        cam = r.stream(f"cameras/c{k}")
        assert len(cam) == 60
        for i in (0, 17, 59):
            np.testing.assert_array_equal(cam["color"][i], pattern(i + k, (16, 20, 3), "u1"))
            np.testing.assert_array_equal(cam["depth"][i], pattern(i * 2 + k, (16, 20), "u2"))
    for k in range(3):
        imu = r.stream(f"imu/i{k}")
        np.testing.assert_array_equal(imu["seq"][:], np.arange(3000) * 10 + k)
    assert len(r.events()) == 18
    assert check_store(path).ok
