"""``phenorig demo`` records simulator output through the daemon's session code (fast: 6 views, no analysis)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from phenorig import demo
from phenorig.store import SessionReader, check_store

SPEC = """
[rig]
kind = "turntable"
views = 6
resolution = [640, 480]
seed = 3
[[plants]]
id = "m1"
species = "maize"
leaves = 5
genotype = "G1"
[session]
campaign = "demotest"
"""


def test_demo_exit_code_says_when_a_plants_analysis_failed(tmp_path, monkeypatch, capsys):
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC)

    def broken(store, out_dir):
        msg = f"{store}: no soil plane found (test)"
        raise ValueError(msg)

    monkeypatch.setattr(demo, "_analysis", lambda: (broken, ""))
    from phenorig.cli import main

    assert main(["demo", "--spec", str(spec), "--out", str(tmp_path / "out")]) == 1
    out = capsys.readouterr().out
    assert "recorded complete" in out and "failed: ValueError" in out and "no soil plane found" in out


def test_demo_records_through_the_session_and_says_when_analysis_is_missing(tmp_path, monkeypatch, capsys):
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC)
    monkeypatch.setattr(demo, "_analysis", lambda: (None, "the analysis stage is not available (test)"))
    from phenorig.cli import main

    assert main(["demo", "--spec", str(spec), "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert "analysis stage is not available" in out and "traits: none" in out
    assert "height_m" not in out  # no invented numbers
    truth = json.loads((tmp_path / "out" / "truth" / "m1" / "truth.json").read_text())
    assert truth["leaf_count"] == 5
    stores = list((tmp_path / "out" / "stores" / "demotest").glob("*_m1.zarr"))
    assert len(stores) == 1 and check_store(stores[0]).ok
    r = SessionReader(stores[0])
    assert r.status == "complete" and r.metadata["genotype"] == "G1"
    cam = r.stream("cameras/d435i")
    assert len(cam) == 6 and cam["depth"][0].shape == (480, 640)
    assert np.allclose(cam["commanded_deg"][:], np.arange(6) * 60.0)
    assert r.config["devices"]["d435i"].startswith("realsense+file://")
    assert not (tmp_path / "out" / "traits.csv").exists()


def test_unknown_rig_kind_is_refused_plainly(tmp_path):
    # every simulator rig kind is recorded (turntable-continuous: test_demo_continuous.py); another is refused
    spec = tmp_path / "spinning.toml"
    spec.write_text(SPEC.replace('kind = "turntable"', 'kind = "carousel"'))
    from phenorig.sim.errors import SimError

    with pytest.raises(SimError, match="kind in \\[rig\\] must be one of turntable, turntable-continuous, row"):
        demo.run_demo(spec, tmp_path / "o", log=lambda m: None)


def test_comparison_rows():
    oc = demo.PlantOutcome("p", traits={"height_m": 0.5, "leaf_count": 6}, truth={"height_m": 0.4, "leaf_count": 6})
    rows = dict((r[0], r[1:]) for r in demo.comparison_rows(oc))
    assert rows["height_m"] == ("0.5", "0.4", "+25.0 %")
    assert rows["stem_diameter_m"] == ("n/a", "n/a", "")
