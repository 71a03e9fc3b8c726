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


def test_missing_file_says_how_to_fix(tmp_path):
    with pytest.raises(ConfigError, match="example"):
        C.load(tmp_path / "nope.toml", environ={})


def test_example_config_loads():
    from pathlib import Path

    example = Path(__file__).parents[2] / "systemd" / "phenorig.example.toml"
    cfg = C.load(example, environ={})
    assert cfg.devices and cfg.daemon.data_root == "/var/lib/phenorig"
