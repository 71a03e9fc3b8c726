"""Damaged stores are named precisely; bad paths get typed errors; disk-full keeps the store consistent."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from phenorig.cli import main
from phenorig.store import (
    NotAStoreError,
    SchemaVersionError,
    SessionReader,
    SessionWriter,
    StoreDamagedError,
    StoreExistsError,
    StoreWriteError,
    check_store,
)


def _make(path, frames=12):
    with SessionWriter(path, kind="turntable") as w:
        cam = w.add_camera("d", color_shape=(16, 16, 3), depth_shape=(16, 16), color_codec="lossless")
        rng = np.random.default_rng(0)
        for i in range(frames):
            cam.append(t_host_ns=i, t_device_ns=i, frame_number=i, color=rng.integers(0, 255, (16, 16, 3), dtype=np.uint8),
                       depth=rng.integers(0, 4000, (16, 16), dtype=np.uint16))
    return path


def test_deleted_chunk_is_named(tmp_path, capsys):
    path = _make(tmp_path / "s.zarr")
    os.remove(path / "cameras/d/depth/c/1/0/0")  # samples 4..7 with 4-frame chunks
    with pytest.raises(StoreDamagedError, match=r"cameras/d/depth/c/1/0/0 is missing.*index 4") as err:
        SessionReader(path)
    assert err.value.array == "cameras/d/depth" and err.value.index == 4
    report = check_store(path)
    assert not report.ok and report.problems[0].array == "cameras/d/depth" and report.problems[0].index == 4
    assert main(["store", "check", str(path)]) == 1
    assert "cameras/d/depth at sample 4" in capsys.readouterr().out


def test_truncated_chunk_is_named(tmp_path, capsys):
    path = _make(tmp_path / "s.zarr")
    chunk = path / "cameras/d/color/c/2/0/0/0"
    chunk.write_bytes(chunk.read_bytes()[:20])
    report = check_store(path)
    assert [(p.array, p.index) for p in report.problems] == [("cameras/d/color", 8)]
    with pytest.raises(StoreDamagedError, match="cameras/d/color: cannot decode samples from index 9: Stored and computed checksum do not match"):
        SessionReader(path).stream("cameras/d")["color"][9]
    assert main(["store", "check", str(path)]) == 1
    assert "does not decode" in capsys.readouterr().out


@pytest.mark.parametrize("which", ["zarr.json", "cameras/d/zarr.json", "cameras/d/depth/zarr.json"])
def test_corrupted_metadata_is_a_clear_error(tmp_path, which):
    path = _make(tmp_path / "s.zarr")
    (path / which).write_text('{"zarr_format": 3, "node_ty')
    with pytest.raises(StoreDamagedError, match=f"metadata file {which} is damaged"):
        SessionReader(path)
    report = check_store(path)
    assert not report.ok and which in str(report.problems[0])
    proc = subprocess.run([sys.executable, "-m", "phenorig", "store", "check", str(path)], capture_output=True, text=True)
    assert proc.returncode == 1 and "Traceback" not in proc.stdout + proc.stderr and which in proc.stdout + proc.stderr


def test_not_a_store_and_newer_schema(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(NotAStoreError, match="no zarr.json"):
        SessionReader(tmp_path / "empty")
    import zarr

    zarr.open_group(tmp_path / "plain.zarr", mode="w")
    with pytest.raises(NotAStoreError, match="not a phenorig session store"):
        SessionReader(tmp_path / "plain.zarr")
    path = _make(tmp_path / "s.zarr")
    doc = json.loads((path / "zarr.json").read_text())
    doc["attributes"]["phenorig"]["schema_version"] = 99
    (path / "zarr.json").write_text(json.dumps(doc))
    with pytest.raises(SchemaVersionError, match="schema_version 99, newer than this phenorig's schema_version 1"):
        SessionReader(path)
    assert main(["store", "info", str(tmp_path / "empty")]) == 1


def test_existing_and_unwritable_paths(tmp_path):
    path = _make(tmp_path / "s.zarr")
    with pytest.raises(StoreExistsError, match="s.zarr exists"):
        SessionWriter(path, kind="turntable")
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(StoreWriteError, match="cannot create session store"):
        SessionWriter(blocker / "s.zarr", kind="turntable")


@pytest.mark.skipif(os.geteuid() != 0 or not shutil.which("mount"), reason="needs root to mount a small tmpfs")
def test_disk_full_keeps_store_consistent(tmp_path):
    mnt = tmp_path / "small"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=600k", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("mount -t tmpfs is not permitted here")
    try:
        path = mnt / "s.zarr"
        w = SessionWriter(path, kind="continuous", autoflush=False)
        cam = w.add_camera("d", color_shape=None, depth_shape=(64, 64), frames_per_chunk=1)
        rng = np.random.default_rng(0)
        committed = 0
        with pytest.raises(StoreWriteError, match="failed") as err:
            for i in range(10_000):
                cam.append(t_host_ns=i, t_device_ns=i, frame_number=i, depth=rng.integers(0, 65535, (64, 64), dtype=np.uint16))
                if i % 3 == 2:
                    cam.flush()
                    committed = cam.committed
        assert "consistent up to sample" in str(err.value)
        assert committed > 0
        r = SessionReader(path)
        assert len(r.stream("cameras/d")) == committed
        assert check_store(path).ok
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)
