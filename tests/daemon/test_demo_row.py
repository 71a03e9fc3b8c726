"""``phenorig demo --spec row.toml``: a simulated row pass recorded through the daemon's continuous
session with every device replayed at its recorded pace (D435i recording, VN-100 and total-station
transcripts), then analysed into one traits row per plant.
"""

from __future__ import annotations

import csv

import numpy as np
import pytest

from phenorig import demo
from phenorig.store import SessionReader, check_store

SPEC = """
[rig]
kind = "row"
resolution = [640, 480]
fps = 15
speed_m_s = 0.5
seed = 5
imu_rate_hz = 100
[[plants]]
id = "r1"
species = "maize"
leaves = 5
genotype = "G1"
[[plants]]
id = "r2"
species = "maize"
leaves = 6
genotype = "G1"
[[plants]]
id = "r3"
species = "maize"
leaves = 5
genotype = "G2"
[session]
campaign = "rowtest"
"""


def _check_row_store(out):
    stores = list((out / "stores" / "rowtest").glob("*_row.zarr"))
    assert len(stores) == 1 and check_store(stores[0]).ok
    r = SessionReader(stores[0])
    assert r.status == "complete" and r.kind == "continuous"
    assert r.metadata["plants"] == ["r1", "r2", "r3"] and r.metadata["genotypes"] == ["G1", "G1", "G2"]
    assert set(r.config["platform"]) == {"prism_lever_m", "cam2platform", "site_axes"}
    assert np.asarray(r.config["platform"]["cam2platform"]).shape == (4, 4)
    assert "config_warning" not in [e["kind"] for e in r.events()]
    assert r.config["sim"]["rig"]["kind"] == "row"
    assert r.config["devices"]["vn100"].startswith("replay+vectornav://") and "rate=1" in r.config["devices"]["vn100"]
    assert r.config["devices"]["totalstation"].startswith("replay+nmea-ts://")
    assert "real_time=1" in r.config["devices"]["d435i"]
    ranges = {}
    for name in ("cameras/d435i", "imu/vn100", "totalstation"):
        s = r.stream(name)
        t = s["t_host_ns"][:]
        assert len(t) > 10, name
        assert np.all(np.diff(t) >= 0), name
        ranges[name] = (t[0], t[-1])
    cam0, cam1 = ranges["cameras/d435i"]
    span_s = (cam1 - cam0) / 1e9
    assert span_s > 1.0  # played at the recorded pace, not in a burst
    for name in ("imu/vn100", "totalstation"):
        a, b = ranges[name]
        overlap = (min(b, cam1) - max(a, cam0)) / 1e9
        assert overlap > 0.9 * span_s, f"{name} host times {a}..{b} do not cover the camera's {cam0}..{cam1}"
    # the pass's frames arrive at 15 Hz (after the still lead-in at 2 Hz)
    dt = np.diff(r.stream("cameras/d435i")["t_host_ns"][:]) / 1e9
    assert np.median(dt[-10:]) < 0.12
    # host rates of the replayed serial lines are the recorded ones (100 Hz VN-100, 20 Hz total
    # station epochs, each a PJK and a GGA record with the same arrival time)
    for name, hz in (("imu/vn100", 100.0), ("totalstation", 20.0)):
        t = np.unique(r.stream(name)["t_host_ns"][:])
        late = t[t > cam1 - int(1.0e9)]
        assert abs((len(late) - 1) / ((late[-1] - late[0]) / 1e9) - hz) < 0.2 * hz, name
    return r


def test_row_demo_records_camera_imu_and_total_station_in_step(tmp_path, monkeypatch, capsys):
    spec = tmp_path / "row.toml"
    spec.write_text(SPEC)
    out = tmp_path / "out"
    monkeypatch.setattr(demo, "_analysis", lambda: (None, "the analysis stage is not available (test)"))
    from phenorig.cli import main

    assert main(["demo", "--spec", str(spec), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    _check_row_store(out)
    for pid in ("r1", "r2", "r3"):
        assert (out / "truth" / pid / "truth.json").exists()
        assert f"plant {pid}: recorded complete" in printed
    assert "traits: none" in printed and not (out / "traits.csv").exists()


@pytest.mark.slow
def test_row_demo_analysis_gives_a_traits_row_per_plant(tmp_path, capsys):
    spec = tmp_path / "row.toml"
    spec.write_text(SPEC.replace("speed_m_s = 0.5", "speed_m_s = 0.5\nspacing_m = 0.3"))
    out = tmp_path / "out"
    from phenorig.cli import main

    rc = main(["demo", "--spec", str(spec), "--out", str(out)])
    printed = capsys.readouterr().out
    _check_row_store(out)
    with (out / "traits.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert sorted(row["plant_id"] for row in rows) == ["r1", "r2", "r3"]
    assert (out / "leaves.csv").exists()
    for pid in ("r1", "r2", "r3"):
        block = printed.split(f"plant {pid}:")[1]
        assert "height_m" in block.split("plant ")[0]
    assert rc == 0


def test_row_fixtures_start_with_a_still_lead_in(tmp_path):
    import tomllib

    from phenorig.drivers.transports import read_transcript
    from phenorig.sim.devformats import write_totalstation_transcript, write_vn100_transcript
    from phenorig.sim.spec import parse_spec

    spec = parse_spec(tomllib.loads(SPEC))
    plain = write_totalstation_transcript(tmp_path / "a.transcript", spec)
    lead = write_totalstation_transcript(tmp_path / "b.transcript", spec, lead_in_s=1.0)
    assert len(lead["records"]) == len(plain["records"]) + 20  # 20 Hz
    # after the lead-in: the same pass at the same times (the noise draws differ, mm-level)
    assert [x["t_host_ns"] for x in lead["records"][20:]] == [x["t_host_ns"] for x in plain["records"]]
    e_lead = np.array([x["easting_m"] for x in lead["records"][20:]])
    e_plain = np.array([x["easting_m"] for x in plain["records"]])
    assert np.abs(e_lead - e_plain).max() < 0.02 and e_plain[-1] - e_plain[0] > 0.5
    first = lead["records"][0]
    assert all(abs(x["easting_m"] - first["easting_m"]) < 0.01 for x in lead["records"][:20])
    chunks = list(read_transcript(tmp_path / "b.transcript"))
    assert (chunks[20].t_ns - chunks[0].t_ns) == 1_000_000_000
    vn = write_vn100_transcript(tmp_path / "v.transcript", spec, lead_in_s=0.5)
    assert vn["records"][0]["ypr_deg"] == vn["records"][50]["ypr_deg"]
    assert vn["records"][50]["t_host_ns"] - vn["records"][0]["t_host_ns"] == 500_000_000
