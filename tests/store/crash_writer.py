"""Child process for the SIGKILL test: writes deterministic samples forever, printing commits."""

from __future__ import annotations

import sys
import time

import numpy as np

from phenorig.store import SessionWriter


def frame(i: int) -> tuple[np.ndarray, np.ndarray]:
    yy, xx = np.mgrid[0:24, 0:32]
    depth = ((xx * 37 + yy * 11 + i * 101) % 5000).astype(np.uint16)
    color = np.stack([(xx + i) % 256, (yy * 3 + i) % 256, (xx * yy + i) % 256], -1).astype(np.uint8)
    return color, depth


def main(path: str) -> None:
    with SessionWriter(path, kind="continuous", flush_interval_s=0.05) as w:
        cam = w.add_camera("d", color_shape=(24, 32, 3), depth_shape=(24, 32), color_codec="lossless")
        imu = w.add_stream("imu/x", {"seq": ("i8", ()), "v": ("f8", (3,))})
        print("ready", flush=True)
        last = -1
        i = 0
        while True:
            c, d = frame(i)
            cam.append(t_host_ns=i, t_device_ns=i * 10, frame_number=i, color=c, depth=d)
            for k in range(7):
                j = i * 7 + k
                imu.append(t_host_ns=j, seq=j, v=[j * 0.5, -j, j / 3.0])
            i += 1
            if cam.committed != last:
                last = cam.committed
                print(f"committed {cam.committed} {imu.committed}", flush=True)
            time.sleep(0.001)


if __name__ == "__main__":
    main(sys.argv[1])
