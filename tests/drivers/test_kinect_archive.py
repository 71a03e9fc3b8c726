"""The Kinect frame archive: written as libfreenect2 delivers frames, read back exactly."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from phenorig.drivers.errors import NotARecordingError, RecordingWriteError
from phenorig.drivers.kinect_archive import FORMAT, TICK_NS, IrParams, ns_to_ticks, read_archive, write_archive


def _frame(t_ns: int, seed: int, ir: bool = False) -> tuple:
    rng = np.random.default_rng(seed)
    item = (t_ns, rng.integers(0, 256, (6, 8, 3), dtype=np.uint8), rng.uniform(0, 4500, (4, 5)).astype(np.float32))
    return item + ((rng.uniform(0, 65535, (4, 5)).astype(np.float32),) if ir else ())


def test_round_trip_in_device_formats(tmp_path: Path) -> None:
    frames = [_frame(2**32 * TICK_NS - TICK_NS, 0, ir=True), _frame(2**32 * TICK_NS + 3 * TICK_NS, 1, ir=True)]
    write_archive(tmp_path / "a", frames, IrParams(fx=370.0), {"fx": 1000.0, "shift_d": 860.0}, serial="S1", sequences=[5, 6])
    arch = read_archive(tmp_path / "a")
    assert (arch.serial, arch.has_ir, len(arch)) == ("S1", True, 2)
    assert arch.ir_params.fx == 370.0 and arch.color_params.shift_d == 860.0 and arch.color_params.cy == 539.5
    got = list(arch)
    for f, (_t, rgb, depth, ir) in zip(got, frames, strict=True):
        assert f.color.dtype == np.uint8 and f.color.shape == (6, 8, 4)
        np.testing.assert_array_equal(f.color[..., 2::-1], rgb)  # stored BGRX
        np.testing.assert_array_equal(f.depth, depth)
        np.testing.assert_array_equal(f.ir, ir)
    assert [f.depth_stamp for f in got] == [(2**32 - 1, 5), (3, 6)]  # uint32 ticks wrap like the device's
    assert ns_to_ticks(TICK_NS * 10 + 1) == 10


def test_manifest_is_documented_format(tmp_path: Path) -> None:
    write_archive(tmp_path / "a", [_frame(0, 0)])
    m = json.loads((tmp_path / "a" / "manifest.json").read_text())
    assert m["format"] == FORMAT and m["version"] == 1 and m["has_ir"] is False
    assert m["frames"] == [{"file": "000000.npz", "color": [0, 0], "depth": [0, 0]}]
    assert set(m["ir_params"]) == {"fx", "fy", "cx", "cy", "k1", "k2", "k3", "p1", "p2"}


def test_writer_refuses_bad_input(tmp_path: Path) -> None:
    (tmp_path / "exists").mkdir()
    with pytest.raises(RecordingWriteError, match="already exists"):
        write_archive(tmp_path / "exists", [_frame(0, 0)])
    with pytest.raises(RecordingWriteError, match="unlike frame 0"):
        write_archive(tmp_path / "mixed", [_frame(0, 0, ir=True), _frame(1, 1)])
    bad = (0, np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.uint16))
    with pytest.raises(RecordingWriteError, match="depth must be HxW float32"):
        write_archive(tmp_path / "int", [bad])
    assert not (tmp_path / "int" / "manifest.json").exists()  # a failed write is not an archive


def test_reader_names_what_is_wrong(tmp_path: Path) -> None:
    with pytest.raises(NotARecordingError, match="no manifest.json"):
        read_archive(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(NotARecordingError, match="format must be"):
        read_archive(tmp_path)
