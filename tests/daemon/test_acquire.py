"""``phenorig acquire``: the session code in-process, devices given on the command line."""

from __future__ import annotations

import numpy as np

from phenorig.cli import main
from phenorig.store import SessionReader, check_store


def test_acquire_turntable_from_the_command_line(tmp_path, recording, capsys):
    rc = main([
        "acquire", "--device", "tt=fake+zaber://?max_speed=720&max_accel=2880", "--device", f"cam=realsense+file://{recording}?real_time=0",
        "--session", "turntable", "--stops", "3", "--step-deg", "30", "--settle", "0", "--frames-per-stop", "2",
        "--plant", "A1", "--campaign", "cli", "--genotype", "B73", "--out", str(tmp_path), "--quiet",
    ])
    out = capsys.readouterr().out
    assert rc == 0, out
    stores = list((tmp_path / "cli").glob("*_A1.zarr"))
    assert len(stores) == 1 and f"complete: {stores[0]}" in out
    r = SessionReader(stores[0])
    cam = r.stream("cameras/cam")
    assert list(cam["stop_index"][:]) == [0, 0, 1, 1, 2, 2]
    assert r.metadata["genotype"] == "B73"


def test_continuous_on_a_recording_ends_when_the_recording_ends(tmp_path, recording, capsys):
    rc = main([
        "acquire", "--device", f"cam=realsense+file://{recording}?real_time=0", "--session", "continuous",
        "--duration", "0", "--plant", "R1", "--campaign", "cli", "--out", str(tmp_path), "--quiet",
        "--plants", "p1,p2,p3", "--genotypes", "B73,,Mo17",
    ])
    assert rc == 0, capsys.readouterr()
    store = next((tmp_path / "cli").glob("*_R1.zarr"))
    r = SessionReader(store)
    assert r.metadata["plants"] == ["p1", "p2", "p3"] and r.metadata["genotypes"] == ["B73", "", "Mo17"]
    cam = r.stream("cameras/cam")
    assert len(cam) == 150  # every recorded frameset, none dropped
    assert np.array_equal(cam["frame_number"][:], np.arange(1, 151))
    assert sum(cam.dropped.values()) == 0
    assert "recording_end" in [e["kind"] for e in r.events()]
    assert check_store(store).ok


def test_acquire_refuses_bad_names_and_missing_devices(tmp_path, capsys):
    assert main(["acquire", "--out", str(tmp_path), "--plant", "x"]) == 2
    assert main(["acquire", "--device", "tt=fake+zaber://?max_speed=720&max_accel=2880", "--plant", "../up", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "no devices" in err and "not a safe name" in err
