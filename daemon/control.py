"""The control socket: a Unix domain stream socket speaking one JSON object per line.

Request ``{"cmd": "status"}`` -> reply ``{"ok": true, ...}`` or ``{"ok": false, "error": "..."}``.
Access control is the file's permissions (default 0660, group ``phenorig`` when that group
exists): no network listener, no authentication protocol to get wrong (ARCHITECTURE.md, Daemon).
A stale socket file left by a killed daemon is replaced; a live one is refused.
"""

from __future__ import annotations

import contextlib
import grp
import json
import os
import socket
import socketserver
import stat
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from phenorig.daemon.errors import ControlError, DaemonRunningError

Handler = Callable[[dict[str, Any]], dict[str, Any]]
MAX_REQUEST_BYTES = 1 << 20


class _Server(socketserver.ThreadingMixIn, socketserver.UnixStreamServer):
    daemon_threads = True
    allow_reuse_address = False
    handler: Handler


class _RequestHandler(socketserver.StreamRequestHandler):
    def handle(self) -> None:
        server: _Server = self.server  # type: ignore[assignment]
        while True:
            try:
                line = self.rfile.readline(MAX_REQUEST_BYTES)
            except OSError:
                return
            if not line:
                return
            try:
                request = json.loads(line)
                if not isinstance(request, dict) or not isinstance(request.get("cmd"), str):
                    msg = 'a request is a JSON object with a "cmd" string, e.g. {"cmd": "status"}'
                    raise ValueError(msg)
            except ValueError as exc:
                reply: dict[str, Any] = {"ok": False, "error": f"bad request: {exc}"}
            else:
                try:
                    reply = server.handler(request)
                except Exception as exc:  # noqa: BLE001 - one bad request must not kill the server
                    reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
            try:
                self.wfile.write((json.dumps(reply, default=str) + "\n").encode())
                self.wfile.flush()
            except OSError:
                return


def _socket_is_live(path: str) -> bool:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(0.5)
    try:
        s.connect(path)
    except OSError:
        return False
    finally:
        s.close()
    return True


class ControlServer:
    """Serves ``handler(request) -> reply`` on a Unix socket, one thread per connection."""

    def __init__(self, path: str, handler: Handler, *, mode: int = 0o660, group: str = "phenorig") -> None:
        self.path = path
        self.mode = mode
        self.group = group
        self.group_applied = ""
        p = Path(path)
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            msg = (
                f"cannot create the control socket's directory {p.parent}: {exc.strerror or exc}; under systemd "
                "RuntimeDirectory=phenorig creates /run/phenorig, otherwise pass --socket PATH (or set daemon.socket)"
            )
            raise ControlError(msg) from None
        if p.exists() or p.is_symlink():
            if _socket_is_live(path):
                msg = f"another phenorig daemon is listening on {path}; stop it (systemctl stop phenorig) first"
                raise DaemonRunningError(msg)
            if not stat.S_ISSOCK(p.lstat().st_mode):
                msg = f"{path} exists and is not a socket; remove it or set daemon.socket to another path"
                raise ControlError(msg)
            p.unlink()
        old = os.umask(0o777 & ~mode)  # never a window where the socket is wider open than asked
        try:
            self._server = _Server(path, _RequestHandler)
        except OSError as exc:
            msg = f"cannot listen on {path}: {exc.strerror or exc}; choose another daemon.socket (at most 107 bytes long)"
            raise ControlError(msg) from None
        finally:
            os.umask(old)
        self._server.handler = handler
        os.chmod(path, mode)
        if group:
            try:
                gid = grp.getgrnam(group).gr_gid
            except KeyError:
                gid = None  # no such group on this machine (development): keep the owner's group
            if gid is not None:
                with contextlib.suppress(PermissionError):
                    os.chown(path, -1, gid)
                    self.group_applied = group
        self._thread: threading.Thread | None = None

    def start(self) -> ControlServer:
        self._thread = threading.Thread(
            target=self._server.serve_forever, kwargs={"poll_interval": 0.2}, name="control", daemon=True
        )
        self._thread.start()
        return self

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def close(self) -> None:
        if self._thread is not None:
            self._server.shutdown()
            self._thread.join(timeout=5)
            self._thread = None
        self._server.server_close()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)

    def __enter__(self) -> ControlServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


class ControlClient:
    """Client side of the control socket (``phenorig ctl``)."""

    def __init__(self, path: str, *, timeout: float = 10.0) -> None:
        self.path = path
        self.timeout = timeout
        self._sock: socket.socket | None = None
        self._file: Any = None

    def _connect(self) -> None:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(self.timeout)
        try:
            s.connect(self.path)
        except FileNotFoundError:
            s.close()
            msg = f"no control socket at {self.path}: is the daemon running? (systemctl status phenorig)"
            raise ControlError(msg) from None
        except PermissionError:
            s.close()
            msg = f"permission denied on {self.path}: add your user to group 'phenorig' (usermod -aG phenorig $USER)"
            raise ControlError(msg) from None
        except OSError as exc:
            s.close()
            msg = f"cannot connect to {self.path}: {exc}; is the daemon running? (systemctl status phenorig)"
            raise ControlError(msg) from None
        self._sock = s
        self._file = s.makefile("rwb")

    def request(self, cmd: str, **params: Any) -> dict[str, Any]:
        """Send one request; returns the reply, raises :class:`ControlError` when ``ok`` is false."""
        reply = self.raw({"cmd": cmd, **params})
        if not reply.get("ok", False):
            msg = f"daemon refused {cmd!r}: {reply.get('error', 'no reason given')}"
            raise ControlError(msg)
        return reply

    def raw(self, request: dict[str, Any]) -> dict[str, Any]:
        if self._sock is None:
            self._connect()
        try:
            self._file.write((json.dumps(request) + "\n").encode())
            self._file.flush()
            line = self._file.readline(MAX_REQUEST_BYTES * 16)
        except TimeoutError:
            self.close()
            msg = f"the daemon did not answer {request.get('cmd')!r} within {self.timeout:.0f} s on {self.path}"
            raise ControlError(msg) from None
        except OSError as exc:
            self.close()
            msg = f"control socket {self.path} failed: {exc}"
            raise ControlError(msg) from None
        if not line:
            self.close()
            msg = f"the daemon closed {self.path} without answering {request.get('cmd')!r}"
            raise ControlError(msg)
        return json.loads(line)

    def close(self) -> None:
        if self._file is not None:
            with contextlib.suppress(OSError):
                self._file.close()
            self._file = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> ControlClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
