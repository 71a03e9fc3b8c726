"""Config: layered sources, validation naming the key, TOML round trip."""

from __future__ import annotations

import tomllib

import pytest

from phenorig.daemon import config as C
from phenorig.daemon.errors import ConfigError


def test_defaults_follow_seed_001():
    cfg = C.Config()
    assert cfg.turntable.stops == 60 and cfg.turntable.step_deg == 6.0  # seed 001: 60 views, 6 deg
    assert cfg.daemon.socket == "/run/phenorig/control.sock" and cfg.daemon.socket_mode == 0o660


def test_layers_args_over_env_over_file(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text('[daemon]\ndata_root = "/file"\nmin_free_gb = 1.5\n[turntable]\nstops = 12\n[devices]\ntt = "fake+zaber://?max_speed=720&max_accel=2880"\n')
    env = {"PHENORIG_DAEMON_DATA_ROOT": "/env", "PHENORIG_TURNTABLE_STOPS": "24", "PHENORIG_DEBUG": "1"}
    cfg = C.load(f, environ=env, overrides={"turntable": {"stops": 36}, "devices": {"cam": "realsense+file:///x.db3"}})
    assert cfg.daemon.data_root == "/env"  # env beats file
    assert cfg.daemon.min_free_gb == 1.5  # file beats default
    assert cfg.turntable.stops == 36  # explicit beats env
    assert cfg.devices == {"tt": "fake+zaber://?max_speed=720&max_accel=2880", "cam": "realsense+file:///x.db3"}
    assert cfg.source == str(f)


def test_round_trip_dict_and_toml():
    cfg = C.load(None, environ={}, overrides={"devices": {"imu": "fake+vectornav://"}, "recorder": {"jpeg_quality": 80}})
    assert C.from_dict(cfg.to_dict()) == cfg
    assert C.from_dict(tomllib.loads(C.dumps_toml(cfg))) == cfg


@pytest.mark.parametrize(
    ("data", "key"),
    [
        ({"turntable": {"stops": 0}}, "turntable.stops"),
        ({"turntable": {"stopz": 3}}, "turntable.stopz"),
        ({"recorder": {"color_codec": "png"}}, "recorder.color_codec"),
        ({"daemon": {"min_free_gb": "lots"}}, "daemon.min_free_gb"),
        ({"session": {"kind": "spiral"}}, "session.kind"),
        ({"devices": {"bad/name": "fake+zaber://?max_speed=720&max_accel=2880"}}, "devices.bad/name"),
        ({"devices": {"tt": "/dev/ttyUSB0"}}, "devices.tt"),
        ({"wheels": {}}, "wheels"),
    ],
)
def test_invalid_values_name_the_key(data, key):
    with pytest.raises(ConfigError) as info:
        C.from_dict(data)
    assert info.value.key == key
    assert repr(key) in str(info.value)


def test_env_unknown_key_of_known_section_is_an_error():
    with pytest.raises(ConfigError, match="daemon.data_rot"):
        C.load(None, environ={"PHENORIG_DAEMON_DATA_ROT": "/x"})


def test_plate_board_round_trips_and_reads_as_the_analysis_board():
    from phenorig.analysis.reconstruct.axis import CharucoBoard

    cfg = C.from_dict({"turntable": {"charuco_squares": [8, 8], "charuco_square_m": 0.05, "charuco_marker_m": 0.037}})
    assert C.from_dict(cfg.to_dict()) == cfg
    board = CharucoBoard.from_dict(cfg.turntable.board())
    assert (board.squares_x, board.squares_y, board.marker_length_m, board.dictionary) == (8, 8, 0.037, "DICT_4X4_50")
    assert C.Config().turntable.board() is None  # no board unless the config states one


@pytest.mark.parametrize("turntable, key, match", [
    ({"charuco_squares": [8], "charuco_square_m": 0.05, "charuco_marker_m": 0.037}, "turntable.charuco_squares", r"\[nx, ny\]"),
    ({"charuco_squares": [8, 8], "charuco_square_m": 0.03, "charuco_marker_m": 0.037}, "turntable.charuco_marker_m", "got 0.037 and 0.03"),
    ({"charuco_squares": [8, 8], "charuco_square_m": 0.05, "charuco_marker_m": 0.037, "charuco_dictionary": "4x4"},
     "turntable.charuco_dictionary", "DICT_4X4_50"),
])
def test_plate_board_errors_name_the_key(turntable, key, match):
    with pytest.raises(ConfigError, match=match) as e:
        C.from_dict({"turntable": turntable})
    assert e.value.key == key


def test_missing_file_says_how_to_fix(tmp_path):
    with pytest.raises(ConfigError, match="example"):
        C.load(tmp_path / "nope.toml", environ={})


def test_example_config_loads():
    from pathlib import Path

    example = Path(__file__).parents[2] / "systemd" / "phenorig.example.toml"
    cfg = C.load(example, environ={})
    assert cfg.devices and cfg.daemon.data_root == "/var/lib/phenorig"


ROW_PLATFORM = {
    "prism_lever_m": [0.1, 0.0, 1.8],
    "cam2platform": [[0.0, 0.0, 1.0, 0.6], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 1.2], [0.0, 0.0, 0.0, 1.0]],
    "site_axes": "NEU",
}


def test_platform_section_carries_what_the_analysis_reads(tmp_path):
    f = tmp_path / "row.toml"
    f.write_text(
        '[session]\nkind = "continuous"\nplants = ["r1", "r2"]\ngenotypes = ["B73", ""]\n'
        "[platform]\nprism_lever_m = [0.1, 0.0, 1.8]\n"
        "cam2platform = [[0, 0, 1, 0.6], [-1, 0, 0, 0], [0, -1, 0, 1.2], [0, 0, 0, 1]]\nsite_axes = \"NEU\"\n"
    )
    cfg = C.load(f, environ={})
    d = cfg.to_dict()
    # the keys (and forms) the simulator writes for a row and analysis/reconstruct/platform.py reads
    assert d["platform"] == ROW_PLATFORM
    assert d["session"]["plants"] == ["r1", "r2"] and d["session"]["genotypes"] == ["B73", ""]
    assert C.from_dict(tomllib.loads(C.dumps_toml(cfg))) == cfg
    # flat row-major 16 numbers and the environment (comma-separated) give the same
    flat = [v for row in ROW_PLATFORM["cam2platform"] for v in row]
    env = {"PHENORIG_PLATFORM_PRISM_LEVER_M": "0.1,0,1.8", "PHENORIG_PLATFORM_CAM2PLATFORM": ",".join(map(str, flat)),
           "PHENORIG_PLATFORM_SITE_AXES": "NEU", "PHENORIG_SESSION_PLANTS": "r1,r2"}
    assert C.load(None, environ=env).to_dict()["platform"] == ROW_PLATFORM
    assert C.load(None, environ=env).session.plants == ("r1", "r2")
    # a turntable rig has no platform geometry: nothing the analysis would misread
    assert C.Config().to_dict()["platform"] == {"site_axes": "ENU"}


def test_lever_arm_and_boresight_resolve_to_cam2platform():
    from scipy.spatial.transform import Rotation

    cfg = C.from_dict({"platform": {"prism_lever_m": [0, 0, 2], "camera_lever_m": [0.5, 0.2, 1.0], "boresight_rpy_deg": [10, -20, 30]}})
    m = cfg.to_dict()["platform"]["cam2platform"]
    # the convention of analysis/reconstruct/platform.py: Rotation.from_euler("ZYX", [yaw, pitch, roll])
    want = Rotation.from_euler("ZYX", [30, -20, 10], degrees=True).as_matrix()
    assert max(abs(m[i][j] - want[i][j]) for i in range(3) for j in range(3)) < 1e-12
    assert [m[i][3] for i in range(3)] == [0.5, 0.2, 1.0] and m[3] == [0.0, 0.0, 0.0, 1.0]
    assert C.from_dict(cfg.to_dict()) == cfg  # the derived matrix reads back as the same config


@pytest.mark.parametrize(
    ("data", "key", "fix"),
    [
        ({"platform": {"prism_lever_m": [1, 2]}}, "platform.prism_lever_m", "3 numbers"),
        ({"platform": {"prism_lever_m": [0, 0, 1]}}, "platform.cam2platform", "cam2platform \\(4x4\\) or camera_lever_m"),
        ({"platform": {"cam2platform": ROW_PLATFORM["cam2platform"]}}, "platform.prism_lever_m", "prism's position"),
        ({"platform": {"prism_lever_m": [0, 0, 1], "camera_lever_m": [0, 0, 1]}}, "platform.boresight_rpy_deg", "go together"),
        ({"platform": {"prism_lever_m": [0, 0, 1], "cam2platform": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}},
         "platform.cam2platform", "not a rotation"),
        ({"platform": {"prism_lever_m": [0, 0, 1], "cam2platform": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]]}},
         "platform.cam2platform", "reflection"),
        ({"platform": {"prism_lever_m": [0, 0, 1], "cam2platform": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 1, 1]}},
         "platform.cam2platform", "last row"),
        ({"platform": {"prism_lever_m": [0, 0, 1], "cam2platform": [1, 0, 0]}}, "platform.cam2platform", "16 numbers"),
        ({"platform": {"site_axes": "NED"}}, "platform.site_axes", "'ENU'"),
        ({"platform": {"prism_lever_m": "up"}}, "platform.prism_lever_m[0]", "not a number"),
        ({"platform": {"prism_lever": [0, 0, 1]}}, "platform.prism_lever", "unknown key"),
        ({"session": {"plants": ["a", "a"]}}, "session.plants", "listed twice"),
        ({"session": {"plants": ["ok", "../x"]}}, "session.plants", "entry 2"),
        ({"session": {"plants": ["a", "b"], "genotypes": ["g"]}}, "session.genotypes", "one genotype per plant"),
    ],
)
def test_platform_and_plant_errors_name_the_key_and_the_fix(data, key, fix):
    with pytest.raises(ConfigError, match=fix) as ei:
        C.from_dict(data)
    assert ei.value.key == key and key in str(ei.value)
