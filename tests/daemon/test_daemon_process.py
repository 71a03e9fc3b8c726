"""The daemon as systemd runs it: a subprocess with a NOTIFY_SOCKET this test binds.

READY / STATUS / WATCHDOG / STOPPING, SIGTERM and SIGHUP, SIGKILL mid-session (then the store
checks and the committed frames are intact), the socket's permissions, a wedged main loop.
"""

from __future__ import annotations

import os
import signal
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from phenorig.daemon.control import ControlClient
from phenorig.store import SessionReader, check_store
from phenorig.store.errors import StoreError

ROOT = Path(__file__).parents[2]


class DaemonProc:
    def __init__(self, tmp_path: Path, devices: dict[str, str], *, watchdog_s: float = 0.0, extra: str = "") -> None:
        self.dir = tmp_path
        self.sock = str(tmp_path / "ctl.sock")
        self.data = tmp_path / "data"
        self.cfg = tmp_path / "phenorig.toml"
        self.write_config(devices, extra)
        self.notify_path = str(tmp_path / "notify.sock")
        self.notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.notify.bind(self.notify_path)
        self.messages: list[tuple[float, str]] = []
        self.cursor = 0
        env = {**os.environ, "NOTIFY_SOCKET": self.notify_path, "PYTHONUNBUFFERED": "1"}
        env.pop("WATCHDOG_PID", None)
        if watchdog_s:
            env["WATCHDOG_USEC"] = str(int(watchdog_s * 1e6))
        self.log = open(tmp_path / "daemon.log", "w")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "phenorig", "daemon", "--config", str(self.cfg)],
            env=env,
            stdout=self.log,
            stderr=subprocess.STDOUT,
            cwd=ROOT,
        )
        self.wait_for("READY=1", 30)

    def write_config(self, devices: dict[str, str], extra: str = "") -> None:
        lines = [
            "[daemon]",
            f'data_root = "{self.data}"',
            f'socket = "{self.sock}"',
            "min_free_gb = 0.0",
            "loop_interval_s = 0.1",
            "debug_requests = true",
            "[recorder]",
            "flush_interval_s = 0.3",
            "[supervisor]",
            "backoff_initial_s = 0.1",
            "read_timeout_s = 0.2",
            "[devices]",
            *[f'{k} = "{v}"' for k, v in devices.items()],
            extra,
        ]
        self.cfg.write_text("\n".join(lines) + "\n")

    def drain(self, timeout: float = 0.05) -> None:
        self.notify.settimeout(timeout)
        while True:
            try:
                self.messages.append((time.monotonic(), self.notify.recv(4096).decode()))
            except (TimeoutError, BlockingIOError):
                return

    def wait_for(self, text: str, timeout: float) -> float:
        """Wait for a notify message containing ``text`` after the last one waited for; returns its arrival."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.drain(0.05)
            for i in range(self.cursor, len(self.messages)):
                t, m = self.messages[i]
                if text in m:
                    self.cursor = i + 1
                    return t
            if self.proc.poll() is not None:
                break
        pytest.fail(f"no {text!r} from the daemon within {timeout} s; got {[m for _, m in self.messages][-8:]}; log:\n{self.logtext()}")

    def logtext(self) -> str:
        self.log.flush()
        return (self.dir / "daemon.log").read_text()

    def ctl(self, cmd: str, **params):
        with ControlClient(self.sock, timeout=10) as c:
            return c.request(cmd, **params)

    def wait_session(self, timeout: float = 20.0) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            st = self.ctl("status")
            if st["state"] == "recording" and st["session"] and st["session"].get("path"):
                return st
            time.sleep(0.1)
        pytest.fail(f"no session started: {st}; log:\n{self.logtext()}")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        self.notify.close()
        self.log.close()


@pytest.fixture
def daemon_factory(tmp_path):
    made: list[DaemonProc] = []

    def make(devices, **kw):
        d = DaemonProc(tmp_path, devices, **kw)
        made.append(d)
        return d

    yield make
    for d in made:
        d.close()


def test_ready_socket_watchdog_reload_and_sigterm(daemon_factory):
    d = daemon_factory({"tt": "fake+zaber://?max_speed=720&max_accel=2880"}, watchdog_s=0.6)
    st = os.stat(d.sock)
    assert stat.S_ISSOCK(st.st_mode) and stat.S_IMODE(st.st_mode) == 0o660
    assert d.ctl("status")["state"] == "idle"
    out = subprocess.run(
        [sys.executable, "-m", "phenorig", "ctl", "--socket", d.sock, "devices"], capture_output=True, text=True, timeout=30, cwd=ROOT
    )
    assert out.returncode == 0 and "tt" in out.stdout and "ok" in out.stdout

    # the watchdog is fed at half the interval while the loop runs ...
    d.drain(0.01)
    d.cursor = len(d.messages)
    t0 = d.wait_for("WATCHDOG=1", 5)
    t1 = d.wait_for("WATCHDOG=1", 5)
    assert 0.2 < t1 - t0 < 0.6
    # ... and not at all while the main loop is wedged (systemd would restart us)
    d.ctl("debug.block", seconds=2.0)
    blocked_from = time.monotonic()
    d.drain(0.05)
    d.cursor = len(d.messages)
    t2 = d.wait_for("WATCHDOG=1", 6)
    assert t2 - blocked_from > 1.5
    d.wait_for("WATCHDOG=1", 3)  # and it resumes

    # SIGHUP: the new device list is opened
    d.write_config({"tt": "fake+zaber://?max_speed=720&max_accel=2880", "imu": "fake+vectornav://?fake_rate=100"})
    d.proc.send_signal(signal.SIGHUP)
    d.wait_for("RELOADING=1", 5)
    d.wait_for("READY=1", 10)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and d.ctl("devices")["devices"].get("imu", {}).get("state") != "ok":
        time.sleep(0.1)
    assert d.ctl("devices")["devices"]["imu"]["state"] == "ok"

    # a broken config on SIGHUP keeps the running one
    d.cfg.write_text("[daemon]\nnot_a_key = 1\n")
    d.proc.send_signal(signal.SIGHUP)
    d.wait_for("reload failed", 5)
    assert set(d.ctl("status")["devices"]) == {"tt", "imu"}

    d.proc.send_signal(signal.SIGTERM)
    assert d.proc.wait(15) == 0
    d.wait_for("STOPPING=1", 2)
    assert not os.path.exists(d.sock)


def test_sigkill_mid_session_leaves_a_checkable_store(daemon_factory, recording):
    d = daemon_factory({"tt": "fake+zaber://?max_speed=720&max_accel=2880", "imu": "fake+vectornav://?fake_rate=200", "cam": f"realsense+file://{recording}?real_time=0"})
    d.ctl("record", kind="turntable", plant_id="K1", campaign="c", stops=60, step_deg=6, settle_s=0.05)
    path = d.wait_session()["session"]["path"]
    # kill once a reader sees >= 4 committed framesets and > 100 committed IMU samples (polling the
    # store, not the daemon's capture counts: on a loaded host the writer can lag the capture by
    # several framesets, and 4 framesets of a file camera can commit within 0.3 s of 200 Hz IMU)
    committed, imu_committed, deadline = 0, 0, time.monotonic() + 60
    while (committed < 4 or imu_committed <= 100) and time.monotonic() < deadline:
        time.sleep(0.2)
        try:
            reader = SessionReader(path)
            committed = len(reader.stream("cameras/cam"))
            imu_committed = len(reader.stream("imu/imu"))
        except (KeyError, StoreError):  # the store or one of its streams is not created yet
            committed, imu_committed = 0, 0
    assert committed >= 4, "the daemon committed fewer than 4 framesets in 60 s"
    assert imu_committed > 100, "the daemon committed at most 100 IMU samples in 60 s"
    d.proc.kill()
    d.proc.wait(10)
    report = check_store(path)
    assert report.ok, report.problems
    r = SessionReader(path)
    assert r.status == "open"  # never closed: readers see the committed part only
    cam = r.stream("cameras/cam")
    assert len(cam) >= committed  # nothing a reader saw committed is lost by the kill
    assert np.array_equal(cam["stop_index"][:], np.arange(len(cam)))
    depth = cam["depth"][:]
    assert np.array_equal(depth[:, 0, 0], 500 + cam["frame_number"][:] - 1)  # frames are the recorded ones
    t = r.stream("imu/imu")["t_host_ns"][:]
    assert len(t) >= imu_committed > 100 and np.all(np.diff(t) >= 0)  # nor any IMU sample


def test_sessions_over_the_socket_then_sigterm_mid_session(daemon_factory, recording):
    d = daemon_factory({"tt": "fake+zaber://?max_speed=720&max_accel=2880", "cam": f"realsense+file://{recording}?real_time=0", "imu": "fake+vectornav://?fake_rate=200"})
    with pytest.raises(Exception, match="unknown session option"):
        d.ctl("record", plantid="x")
    with pytest.raises(Exception, match="not a safe name"):
        d.ctl("record", plant_id="../etc")
    out = subprocess.run(
        [sys.executable, "-m", "phenorig", "ctl", "--socket", d.sock, "record", "--session", "turntable", "--stops", "4",
         "--step-deg", "20", "--settle", "0", "--plant", "S1", "--campaign", "c"],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "complete:" in out.stdout
    sessions = d.ctl("sessions")["sessions"]
    assert sessions[0]["status"] == "complete" and sessions[0]["plant_id"] == "S1"
    r = SessionReader(sessions[0]["path"])
    assert list(r.stream("cameras/cam")["stop_index"][:]) == [0, 1, 2, 3]

    # a second session, ended by SIGTERM; a SIGHUP during it is deferred (the session goes on)
    d.ctl("record", kind="turntable", plant_id="T1", campaign="c", stops=60, step_deg=6, settle_s=0.05)
    path = d.wait_session()["session"]["path"]
    deadline = time.monotonic() + 20
    while (d.ctl("status")["session"] or {}).get("captured", 0) < 2 and time.monotonic() < deadline:
        time.sleep(0.1)
    d.wait_for("STATUS=recording", 5)
    d.proc.send_signal(signal.SIGHUP)
    time.sleep(0.5)
    assert d.ctl("status")["state"] == "recording"
    d.proc.send_signal(signal.SIGTERM)
    assert d.proc.wait(30) == 0
    r = SessionReader(path)
    assert r.status == "interrupted" and "SIGTERM" in r.attrs["reason"]
    assert len(r.stream("imu/imu")) > 50 and len(r.stream("cameras/cam")) >= 2
    assert check_store(path).ok
