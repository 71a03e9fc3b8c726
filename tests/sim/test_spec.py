"""Spec parsing and bad input: rejected with the key and the plant named, nothing written."""

from __future__ import annotations

from pathlib import Path

import pytest

from phenorig.cli import main
from phenorig.sim.errors import SpecError
from phenorig.sim.spec import load_spec, parse_spec

EXAMPLE = """
[rig]
kind = "turntable"      # turntable | turntable-continuous | row
sensor = "d435i"        # d435i | kinect_v2
views = 36
distance_m = 0.8
height_m = 0.5
tilt_deg = 25
speed_m_s = 0.3
noise_scale = 1.0
seed = 7
[[plants]]
id = "A1"
species = "maize"
leaves = 6
height_m = 0.45
stem_diameter_m = 0.012
leaf_length_m = [0.12, 0.2, 0.28, 0.3, 0.25, 0.15]
leaf_width_m = [0.015, 0.02, 0.03, 0.035, 0.03, 0.02]
"""


def test_issue_example_parses(tmp_path: Path):
    p = tmp_path / "spec.toml"
    p.write_text(EXAMPLE)
    spec = load_spec(p)
    assert spec.rig.views == 36 and spec.rig.distance_m == 0.8 and spec.rig.tilt_deg == 25
    assert spec.plants[0].leaf_width_m == (0.015, 0.02, 0.03, 0.035, 0.03, 0.02)
    assert parse_spec(spec.to_dict()) == spec  # round trip


@pytest.mark.parametrize("sensor", ["d435i", "kinect_v2"])
def test_spec_dict_round_trips_for_every_sensor(sensor: str):
    """The dict a store's manifest and config hold parses back to the same spec (the Kinect v2's
    fixed modes: its dict carries no ``resolution``, which parse_spec refuses for it)."""
    spec = parse_spec({"rig": {"kind": "row", "sensor": sensor, "passes": 2}, "plants": [{"id": "R1", "leaves": 4}]})
    assert parse_spec(spec.to_dict()) == spec


def test_row_defaults():
    spec = parse_spec({"rig": {"kind": "row"}, "plants": [{"id": "R1"}]})
    assert (spec.rig.height_m, spec.rig.tilt_deg, spec.rig.distance_m) == (1.1, 90.0, 0.0)


@pytest.mark.parametrize(("doc", "words"), [
    ({"rig": {"colour": 1}, "plants": [{"id": "A1"}]}, ["'colour'", "[rig]"]),
    ({"plants": [{"id": "A1", "leaf_count": 6}]}, ["'leaf_count'", "'A1'"]),
    ({"plants": [{"id": "A1", "height_m": -0.3}]}, ["height_m", "'A1'", "> 0"]),
    ({"plants": [{"id": "A1", "leaves": 3, "leaf_length_m": [0.1, -0.2, 0.1]}]}, ["leaf_length_m[1]", "'A1'"]),
    ({"plants": [{"id": "A1", "leaves": 3, "leaf_width_m": [0.01, 0.01, 0.01, 0.01]}]}, ["leaf_width_m", "'A1'", "more than leaves = 3"]),
    ({"rig": {"kind": "spinner"}, "plants": [{"id": "A1"}]}, ["kind", "spinner"]),
    ({"rig": {"resolution": [1920, 1080]}, "plants": [{"id": "A1"}]}, ["resolution"]),
    ({"plants": [{"id": "A1"}, {"id": "A1"}]}, ["unique", "A1"]),
    ({"plants": []}, ["at least one"]),
    ({"rigs": {}, "plants": [{"id": "A1"}]}, ["'rigs'", "top level"]),
    ({"session": {"site": "x"}, "plants": [{"id": "A1"}]}, ["'site'", "[session]"]),
    ({"plants": [{"id": "A1", "leaves": 2}]}, ["leaves", "'A1'", "between 3 and 16"]),
    ({"rig": {"kind": "row", "passes": 3}, "plants": [{"id": "A1"}]}, ["passes", "between 1 and 2"]),
    ({"rig": {"kind": "turntable", "passes": 2}, "plants": [{"id": "A1"}]}, ["passes", "row", "turntable"]),
])
def test_bad_specs_name_key_and_plant(doc, words):
    with pytest.raises(SpecError) as e:
        parse_spec(doc)
    for w in words:
        assert w in str(e.value)


def test_cli_rejects_bad_spec_and_writes_nothing(tmp_path: Path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text(EXAMPLE.replace('leaf_width_m = [0.015,', 'leaf_width_m = [0.01, 0.015,'))
    out = tmp_path / "out"
    assert main(["sim", str(p), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "leaf_width_m" in err and "'A1'" in err
    assert not out.exists()


def test_unreachable_height_of_a_later_plant_writes_nothing(tmp_path: Path, capsys):
    p = tmp_path / "two.toml"
    p.write_text(EXAMPLE.replace("views = 36", "views = 2\nresolution = [640, 480]")
                 + '[[plants]]\nid = "B2"\nleaves = 3\nheight_m = 2.4\n')
    out = tmp_path / "out"
    assert main(["sim", str(p), "--out", str(out)]) == 1
    assert "'B2'" in capsys.readouterr().err
    assert not out.exists()


def test_cli_check_and_continuous_run(tmp_path: Path, capsys):
    p = tmp_path / "c.toml"
    p.write_text('[rig]\nkind = "turntable-continuous"\nresolution = [640, 480]\nrotation_deg_s = 180.0\nfps = 2\n'
                 '[[plants]]\nid = "C1"\nleaves = 3\n')
    assert main(["sim", str(p), "--out", str(tmp_path / "x"), "--check"]) == 0
    assert not (tmp_path / "x").exists()
    assert main(["sim", str(p), "--out", str(tmp_path / "o")]) == 0
    from phenorig.store import SessionReader

    r = SessionReader(tmp_path / "o" / "C1" / "session.zarr")
    cam = r.stream("cameras/d435i")
    assert r.kind == "continuous" and len(cam) == 4 and cam["stop_index"][:].tolist() == [-1] * 4
    assert cam["angle_deg"][:] == pytest.approx([0, 90, 180, 270], abs=0.5)


def test_cli_example_is_the_issue_spec(capsys):
    import tomllib

    assert main(["sim", "--example"]) == 0
    assert parse_spec(tomllib.loads(capsys.readouterr().out)) == parse_spec(tomllib.loads(EXAMPLE))
