"""Control socket: JSON lines, 0660 permissions, stale sockets, errors that say what to do."""

from __future__ import annotations

import grp
import os
import stat

import pytest

from phenorig.daemon.control import ControlClient, ControlServer
from phenorig.daemon.errors import ControlError, DaemonRunningError


def handler(req):
    if req["cmd"] == "echo":
        return {"ok": True, "got": req}
    if req["cmd"] == "boom":
        raise RuntimeError("kaput")
    return {"ok": False, "error": f"unknown {req['cmd']}"}


def test_round_trip_and_permissions(tmp_path):
    path = str(tmp_path / "ctl.sock")
    with ControlServer(path, handler, group="phenorig"):
        st = os.stat(path)
        assert stat.S_ISSOCK(st.st_mode) and stat.S_IMODE(st.st_mode) == 0o660
        try:
            gid = grp.getgrnam("phenorig").gr_gid
        except KeyError:
            gid = None
        if gid is not None:
            assert st.st_gid == gid
        with ControlClient(path) as c:
            assert c.request("echo", x=1)["got"] == {"cmd": "echo", "x": 1}
            assert c.request("echo", x=2)["got"]["x"] == 2  # one connection, several requests
            with pytest.raises(ControlError, match="kaput"):
                c.request("boom")
            with pytest.raises(ControlError, match="unknown nope"):
                c.request("nope")
            assert c.raw({"no": "cmd"})["ok"] is False
    assert not os.path.exists(path)


def test_live_socket_is_refused_stale_is_replaced(tmp_path):
    path = str(tmp_path / "ctl.sock")
    srv = ControlServer(path, handler).start()
    with pytest.raises(DaemonRunningError):
        ControlServer(path, handler)
    srv._server.server_close()  # simulate a SIGKILLed daemon: the file stays, nobody listens
    srv._server.shutdown()
    assert os.path.exists(path)
    with ControlServer(path, handler), ControlClient(path) as c:
        assert c.request("echo")["ok"]


def test_client_without_daemon_says_what_to_do(tmp_path):
    with pytest.raises(ControlError, match="is the daemon running"):
        ControlClient(str(tmp_path / "none.sock")).request("status")
