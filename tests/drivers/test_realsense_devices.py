"""``phenorig devices``: lists what the SDKs see, says clearly when nothing is there."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from phenorig.cli import main
from phenorig.drivers.fakes import pylibfreenect2_fake as fake
from phenorig.drivers.kinect_archive import write_archive


def test_no_camera_is_said_clearly(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pylibfreenect2", None)
    assert main(["devices"]) == 1
    err = capsys.readouterr().err
    assert "RealSense: no camera connected" in err
    assert "Kinect v2: not checked, pylibfreenect2 is not installed" in err and "pip install pylibfreenect2" in err
    assert "no camera found" in err


def test_kinect_listed_when_its_sdk_is_present(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    frame = (0, np.zeros((4, 4, 3), np.uint8), np.ones((4, 4), np.float32))
    write_archive(tmp_path / "a", [frame], serial="506721643147")
    monkeypatch.setitem(sys.modules, "pylibfreenect2", fake)  # the fake stands in for the SDK
    fake.attach(tmp_path / "a")
    try:
        assert main(["devices", "--json"]) == 0
    finally:
        fake.reset()
    out = json.loads(capsys.readouterr().out)
    assert out["devices"] == [
        {"model": "Kinect v2", "serial": "506721643147", "firmware": "", "usb_type": "", "kind": "kinect2",
         "url": "kinect2://506721643147", "note": ""}
    ]
