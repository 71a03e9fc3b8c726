"""``phenorig devices``: the 3D cameras connected to this computer, with the URL to open each.

Lists RealSense cameras through pyrealsense2 (serial, firmware, USB type) and Kinect v2 through
pylibfreenect2 when it is installed (it needs libfreenect2 built from source; the line says how).
Exits 1 and says so when no camera is found, so scripts can test for a camera.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

NAME = "devices"
HELP = "list connected RealSense and Kinect v2 cameras (serial, firmware, USB type) and their device URLs"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")


def _realsense() -> tuple[list[dict[str, Any]], str]:
    try:
        from phenorig.drivers.realsense import list_devices
    except ImportError as exc:
        return [], f"RealSense: pyrealsense2 cannot be imported ({exc}); pip install pyrealsense2"
    try:
        found = list_devices()
    except RuntimeError as exc:  # librealsense backend errors (permissions, udev)
        return [], f"RealSense: librealsense could not enumerate cameras: {exc} (check udev rules 99-realsense-libusb.rules)"
    rows = []
    for d in found:
        note = "USB 2: use a USB 3 port for 1280x720 depth" if d.usb_type.startswith("2") else ""
        rows.append({**d.to_dict(), "kind": "realsense", "url": f"realsense://{d.serial}", "note": note})
    return rows, "" if rows else "RealSense: no camera connected"


def _kinect() -> tuple[list[dict[str, Any]], str]:
    from phenorig.drivers.errors import DeviceNotAvailableError
    from phenorig.drivers.kinect2 import list_kinects

    try:
        found = list_kinects()
    except DeviceNotAvailableError as exc:
        return [], f"Kinect v2: not checked, {exc}"
    rows = [{**d.to_dict(), "kind": "kinect2", "url": f"kinect2://{d.serial}", "note": ""} for d in found]
    return rows, "" if rows else "Kinect v2: no camera connected"


def run(args: argparse.Namespace) -> int:
    rows: list[dict[str, Any]] = []
    notes: list[str] = []
    for probe in (_realsense, _kinect):
        found, note = probe()
        rows.extend(found)
        if note:
            notes.append(note)
    if args.json:
        print(json.dumps({"devices": rows, "notes": notes}, indent=1))
    else:
        if rows:
            print(f"{'kind':<10} {'model':<24} {'serial':<14} {'firmware':<12} {'usb':<5} url")
            for r in rows:
                print(f"{r['kind']:<10} {r['model']:<24} {r['serial']:<14} {r['firmware']:<12} {r['usb_type']:<5} {r['url']}")
                if r["note"]:
                    print(f"           note: {r['note']}")
        for note in notes:
            print(note, file=sys.stderr)
    if not rows:
        print("no camera found: check the USB 3 cable and port, `lsusb`, and the udev rules in systemd/", file=sys.stderr)
        return 1
    return 0
