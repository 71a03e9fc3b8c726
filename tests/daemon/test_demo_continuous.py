"""``phenorig demo --spec`` for a ``turntable-continuous`` spec: the daemon's continuous session on the
Zaber driver's protocol fake (turning only when commanded) and a real-time librealsense recording of
the rendered turn, played from its first frame once the turntable is at speed; plus the spin-up
abort of the continuous session.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from phenorig import demo
from phenorig.daemon.config import from_dict
from phenorig.daemon.session import Session, SessionRequest
from phenorig.daemon.supervisor import Rig
from phenorig.store import SessionReader, check_store

SPEED = 60.0
FPS = 4
SPEC = f"""
[rig]
kind = "turntable-continuous"
resolution = [640, 480]
fps = {FPS}
rotation_deg_s = {SPEED}
seed = 11
[[plants]]
id = "t1"
species = "maize"
leaves = 5
genotype = "G7"
[session]
campaign = "conttest"
"""


def _broken_analysis(store, out_dir):
    msg = f"continuous reconstruction not available for {store}"
    raise RuntimeError(msg)


def test_continuous_turntable_demo_records_frames_and_angles_that_agree(tmp_path, monkeypatch):
    spec = tmp_path / "cont.toml"
    spec.write_text(SPEC)
    # the analysis of continuous stores is another stage's work: the demo must report its failure
    monkeypatch.setattr(demo, "_analysis", lambda: (_broken_analysis, ""))
    lines: list[str] = []
    res = demo.run_demo(spec, tmp_path / "out", log=lines.append)
    (oc,) = res.plants
    assert oc.record_status == "complete", oc.record_reason
    assert oc.analysis_status.startswith("failed: RuntimeError: continuous reconstruction"), oc.analysis_status
    assert oc.traits == {}
    assert (tmp_path / "out" / "truth" / "t1" / "truth.json").exists()

    assert check_store(oc.store).ok
    r = SessionReader(oc.store)
    assert r.kind == "continuous" and r.status == "complete"
    assert r.metadata["plant_id"] == "t1" and r.metadata["genotype"] == "G7"
    assert r.config["sim"]["rig"]["kind"] == "turntable-continuous"
    assert r.config["session_plan"]["speed_deg_s"] == SPEED
    assert "real_time=1" in r.config["devices"]["d435i"] and r.config["devices"]["turntable"].startswith("fake+zaber://")

    cam, tt = r.stream("cameras/d435i"), r.stream("turntable")
    t_cam, fn = cam["t_host_ns"][:], cam["frame_number"][:]
    t_tt, ang = tt["t_host_ns"][:], tt["angle_deg"][:]
    n_views = int(np.ceil(360.0 / SPEED * FPS))
    # every recorded view, in order; a real-time playback on a loaded machine may lose a colour or
    # depth frame now and then (librealsense): the driver then delivers its partner alone and the
    # session counts the gap as a drop. Nothing is lost in our queues.
    assert np.all(np.diff(fn) >= 0) and set(fn) <= set(range(1, n_views + 1))
    assert len(set(fn)) >= 0.9 * n_views and len(fn) <= n_views + 3
    assert set(cam.dropped) <= {"device frame gap"} and sum(cam.dropped.values()) <= 3, cam.dropped

    # frames stamped inside the session, at the recorded pace (real time, not a burst)
    events = {e["kind"]: e for e in r.events()}
    assert {"rotate", "at_speed", "recording_start", "recording_end"} <= set(events)
    assert events["session_start"]["t_host_ns"] < t_cam[0] and t_cam[-1] < events["session_end"]["t_host_ns"]
    assert events["at_speed"]["t_host_ns"] <= t_cam[0]  # cameras stream once the turntable is at speed
    assert np.all(np.diff(t_cam) > 0)
    assert abs(np.median(np.diff(t_cam)) / 1e9 - 1.0 / FPS) < 0.2 / FPS

    # the turntable trace: monotonic, at the spec's speed while the frames were taken
    assert np.all(np.diff(t_tt) >= 0) and np.all(np.diff(ang) >= -1e-9)
    during = (t_tt >= t_cam[0]) & (t_tt <= t_cam[-1])
    assert during.sum() >= 10
    speed = np.polyfit((t_tt[during] - t_tt[during][0]) / 1e9, ang[during], 1)[0]
    assert abs(speed - SPEED) < 0.02 * SPEED, speed

    # angles interpolatable per frame: the trace covers every frame, and the interpolated angle is
    # the angle the view was rendered at, up to one constant offset (where the turn began) and the
    # host's frame-arrival jitter; the first frame of a started playback arrives late (librealsense's
    # start-up), so the offset is taken over the others
    assert t_tt[0] <= t_cam[0] and t_tt[-1] >= t_cam[-1]
    at_frame = np.interp(t_cam, t_tt, ang)
    truth = json.loads((tmp_path / "out" / "truth" / "t1" / "truth.json").read_text())
    sim_truth = truth["transforms"]["sim_truth"]
    rendered = np.asarray(sim_truth["true_angle_deg"])[fn - 1]
    err = (at_frame - rendered)[1:]
    dev = np.abs(err - np.median(err))
    step = SPEED / FPS
    assert np.median(dev) < 0.1 * step, (np.round(err, 2), step)
    assert np.percentile(dev, 90) < 0.25 * step, (np.round(err, 2), step)
    assert any("turntable" in line and "deg/s" in line for line in lines)


def test_continuous_session_aborts_when_the_turntable_does_not_reach_speed(tmp_path, opener):
    opener.add("synth+cam://k", "camera")
    cfg = from_dict(
        {
            "daemon": {"data_root": str(tmp_path / "data"), "min_free_gb": 0.0},
            "turntable": {"move_timeout_s": 1.0},
            "supervisor": {"backoff_initial_s": 0.05, "backoff_max_s": 0.3, "read_timeout_s": 0.1, "silence_s": 1.0},
            "recorder": {"flush_interval_s": 0.2},
            # the stage jams 3 deg into its turn
            "devices": {"tt": "fake+zaber://?max_speed=720&max_accel=2880&stall_at_deg=3", "cam": "synth+cam://k"},
        }
    )
    rig = Rig(dict(cfg.devices), config=cfg.supervisor, opener=opener, kind_of=opener.kind_of).start()
    try:
        assert rig.wait_ready(10), rig.status()
        res = Session(rig, cfg, SessionRequest(kind="continuous", plant_id="J1", speed_deg_s=30.0, duration_s=5)).run()
    finally:
        rig.close()
    assert res.status == "interrupted"
    assert "did not reach 30.0 deg/s" in res.reason and "turntable.move_timeout_s" in res.reason
    r = SessionReader(res.path)
    assert len(r.stream("cameras/cam")) == 0  # no frame of a sweep that never got up to speed
    assert len(r.stream("turntable")) > 3


@pytest.mark.parametrize("kind", ["turntable", "continuous"])
def test_plants_only_for_continuous_sessions(kind, tmp_path):
    from phenorig.daemon.errors import SessionError

    cfg = from_dict({"daemon": {"data_root": str(tmp_path)}})
    req = SessionRequest(kind=kind, plant_id="row", plants=["p1", "p2"], genotypes="g1,g2")
    if kind == "turntable":
        with pytest.raises(SessionError, match="plants lists the plants along a row"):
            req.resolve(cfg)
    else:
        md = req.resolve(cfg).metadata
        assert md["plants"] == ["p1", "p2"] and md["genotypes"] == ["g1", "g2"]


@pytest.mark.parametrize("with_platform", [True, False])
def test_row_session_stores_plants_and_platform_or_warns(tmp_path, opener, with_platform):
    opener.add("synth+cam://p", "camera")
    data = {
        "daemon": {"data_root": str(tmp_path / "data"), "min_free_gb": 0.0},
        "session": {"plants": ["a1", "a2", "a3"], "genotypes": ["g", "g", "h"]},
        "supervisor": {"backoff_initial_s": 0.05, "backoff_max_s": 0.3, "read_timeout_s": 0.1, "silence_s": 1.0},
        "recorder": {"flush_interval_s": 0.2},
        "devices": {"cam": "synth+cam://p", "ts": "fake+nmea-ts://?fake_rate=20"},
    }
    if with_platform:
        data["platform"] = {"prism_lever_m": [0.0, 0.0, 1.8], "camera_lever_m": [0.6, 0.0, 1.2], "boresight_rpy_deg": [-90, 0, -90]}
    cfg = from_dict(data)
    rig = Rig(dict(cfg.devices), config=cfg.supervisor, opener=opener, kind_of=opener.kind_of).start()
    try:
        assert rig.wait_ready(10), rig.status()
        res = Session(rig, cfg, SessionRequest(kind="continuous", plant_id="row", speed_deg_s=0, duration_s=1.0)).run()
    finally:
        rig.close()
    assert res.status == "complete", res.reason
    r = SessionReader(res.path)
    assert r.metadata["plants"] == ["a1", "a2", "a3"] and r.metadata["genotypes"] == ["g", "g", "h"]
    assert len(r.stream("totalstation")) > 5 and len(r.stream("cameras/cam")) > 5
    warnings = [e for e in r.events() if e["kind"] == "config_warning"]
    if with_platform:
        plat = r.config["platform"]
        assert plat["prism_lever_m"] == [0.0, 0.0, 1.8] and np.asarray(plat["cam2platform"]).shape == (4, 4)
        assert plat["site_axes"] == "ENU" and not warnings
    else:
        assert "prism_lever_m" not in r.config["platform"]
        assert len(warnings) == 1 and "platform.prism_lever_m" in warnings[0]["message"]
