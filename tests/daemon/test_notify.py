"""sd_notify over a datagram socket the test binds; the watchdog is fed only while healthy."""

from __future__ import annotations

import socket

from phenorig.daemon.notify import Notifier, WatchdogFeeder, watchdog_interval_s


def _listener(tmp_path):
    path = str(tmp_path / "notify.sock")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    s.settimeout(1.0)
    return s, path


def test_ready_status_watchdog_reach_the_socket(tmp_path):
    s, path = _listener(tmp_path)
    n = Notifier({"NOTIFY_SOCKET": path})
    assert n.ready("idle")
    msg = s.recv(4096).decode()
    assert "READY=1" in msg and "STATUS=idle" in msg and "MAINPID=" in msg
    n.status("recording\nplant A1")
    assert s.recv(4096).decode() == "STATUS=recording plant A1"
    n.close()
    s.close()


def test_abstract_namespace_address():
    name = f"phenorig-test-{id(object())}"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind("\0" + name)
    s.settimeout(1.0)
    assert Notifier({"NOTIFY_SOCKET": "@" + name}).watchdog()
    assert s.recv(100) == b"WATCHDOG=1"
    s.close()


def test_no_socket_is_a_noop():
    n = Notifier({})
    assert not n.enabled and not n.ready() and n.watchdog_interval_s == 0


def test_watchdog_interval_respects_pid():
    assert watchdog_interval_s({"WATCHDOG_USEC": "4000000"}) == 4.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "4000000", "WATCHDOG_PID": "1"}) == 0.0


def test_feeder_half_interval_and_only_when_healthy(tmp_path):
    s, path = _listener(tmp_path)
    healthy = [True]
    n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"})
    f = WatchdogFeeder(n, lambda: healthy[0])
    assert f.period_s == 1.0
    assert f.tick(now=100.0)
    assert not f.tick(now=100.5)  # not due yet
    assert f.tick(now=101.0)
    healthy[0] = False
    assert not f.tick(now=102.5) and f.withheld == 1
    assert f.fed == 2
    assert [s.recv(100), s.recv(100)] == [b"WATCHDOG=1", b"WATCHDOG=1"]
    s.close()
