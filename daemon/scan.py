"""``phenorig ctl scan``: what is plugged in, as device URLs to paste into ``[devices]``.

Serial adapters come from pyserial's port list (and the stable ``/dev/phenorig/*`` names the udev
rules create), RealSense cameras from librealsense's context, Kinect v2 from libfreenect2 when it
is installed. Nothing is opened: listing never disturbs a device another process is using.
"""

from __future__ import annotations

import contextlib
import importlib
from pathlib import Path
from typing import Any

#: udev role -> driver that usually sits behind it (systemd/60-phenorig.rules)
ROLE_DRIVERS = {"turntable": "zaber", "imu": "vectornav", "totalstation": "nmea-ts"}


def scan_serial() -> list[dict[str, Any]]:
    from serial.tools import list_ports

    found: list[dict[str, Any]] = []
    stable = Path("/dev/phenorig")
    if stable.is_dir():
        for link in sorted(stable.iterdir()):
            driver = ROLE_DRIVERS.get(link.name, "zaber")
            found.append({"kind": "serial", "port": str(link), "target": str(link.resolve()), "url": f"{driver}://{link}"})
    for port in list_ports.comports():
        found.append(
            {
                "kind": "serial",
                "port": port.device,
                "description": port.description,
                "vid_pid": f"{port.vid:04x}:{port.pid:04x}" if port.vid is not None else "",
                "serial": port.serial_number or "",
            }
        )
    return found


def scan_realsense() -> list[dict[str, Any]]:
    try:
        from phenorig.drivers.realsense import list_devices
    except ImportError as exc:
        return [{"kind": "realsense", "error": f"pyrealsense2 not available: {exc}"}]
    out = []
    with contextlib.suppress(RuntimeError):
        for info in list_devices():
            out.append({"kind": "realsense", "model": info.model, "serial": info.serial, "url": f"realsense://{info.serial}"})
    return out


def scan_kinect() -> list[dict[str, Any]]:
    try:
        fn2 = importlib.import_module("pylibfreenect2")
    except ImportError:
        return []
    out = []
    with contextlib.suppress(Exception):  # noqa: BLE001 - the SDK raises its own types
        f = fn2.Freenect2()
        for i in range(f.enumerateDevices()):
            serial = f.getDeviceSerialNumber(i)
            serial = serial.decode() if isinstance(serial, bytes) else str(serial)
            out.append({"kind": "kinect2", "serial": serial, "url": f"kinect2://{serial}"})
    return out


def scan() -> list[dict[str, Any]]:
    """Everything found; each entry has ``kind`` and, where we can tell, a ``url``."""
    return [*scan_serial(), *scan_realsense(), *scan_kinect()]
