"""The unit passes systemd-analyze verify; tmpfiles, udev rules and the example config are sound."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

SYSTEMD = Path(__file__).parents[2] / "systemd"


def _unit() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in (SYSTEMD / "phenorig.service").read_text().splitlines():
        if "=" in line and not line.startswith("#"):
            k, v = line.split("=", 1)
            out.setdefault(k.strip(), []).append(v.strip())
    return out


def test_unit_has_the_required_settings():
    u = _unit()
    assert u["Type"] == ["notify"] and u["Restart"] == ["on-failure"]
    assert u["WatchdogSec"] and u["User"] == ["phenorig"]
    for key, value in [("ProtectSystem", "strict"), ("PrivateTmp", "yes"), ("NoNewPrivileges", "yes")]:
        assert u[key] == [value]
    assert "/var/lib/phenorig" in u["ReadWritePaths"]
    assert u["RuntimeDirectory"] == ["phenorig"]
    assert "daemon --config /etc/phenorig/phenorig.toml" in u["ExecStart"][0]


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")
def test_systemd_analyze_verify(tmp_path):
    exe = Path(sys.executable).with_name("phenorig")
    if not exe.exists():
        pytest.skip(f"{exe} is not installed (pip install -e .)")
    text = (SYSTEMD / "phenorig.service").read_text().replace("/opt/phenorig/venv/bin/phenorig", str(exe))
    unit = tmp_path / "phenorig.service"
    unit.write_text(text)
    res = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
    problems = [ln for ln in (res.stdout + res.stderr).splitlines() if "phenorig.service" in ln]
    assert res.returncode == 0 and not problems, res.stdout + res.stderr


def test_tmpfiles_entry():
    rows = [ln.split() for ln in (SYSTEMD / "phenorig.tmpfiles.conf").read_text().splitlines() if ln and ln[0] != "#"]
    by_path = {r[1]: r for r in rows}
    assert by_path["/run/phenorig"][:5] == ["d", "/run/phenorig", "0750", "phenorig", "phenorig"]
    assert "/var/lib/phenorig" in by_path


def test_udev_rules_name_the_adapters_and_cameras():
    text = (SYSTEMD / "60-phenorig.rules").read_text()
    rules = [ln for ln in text.splitlines() if ln and not ln.startswith("#")]
    for link in ("phenorig/turntable", "phenorig/imu", "phenorig/totalstation"):
        assert any(f'SYMLINK+="{link}"' in r for r in rules), link
    assert any('"8086"' in r and 'GROUP="phenorig"' in r for r in rules)  # RealSense
    assert any('"045e"' in r and "02c4" in r for r in rules)  # Kinect v2
    for r in rules:  # every clause is KEY op "value"
        for clause in r.split(", "):
            assert re.match(r'^[A-Z]+(\{[A-Za-z_]+\})?(==|\+=|=)"[^"]*"$', clause), clause
