"""The daemon: supervised devices, sessions on request, the control socket, systemd integration.

One main loop (``daemon.loop_interval_s``) does everything that must keep happening: it restarts
stuck readers, collects finished sessions, applies a pending reload, updates ``STATUS=`` and feeds
the systemd watchdog — only from here, so a wedged loop stops feeding and systemd restarts the
service (``WatchdogSec=`` in systemd/phenorig.service). Sessions run in their own thread; control
requests in the control server's threads.

Signals: SIGTERM (and SIGINT) end the running session cleanly — the store is closed
``interrupted`` (or ``complete`` if it was done) — and the daemon exits 0. SIGHUP reloads the
config between sessions: during a session the reload waits until it ends.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from phenorig.daemon import config as config_mod
from phenorig.daemon.config import Config
from phenorig.daemon.control import ControlServer
from phenorig.daemon.errors import ConfigError, DaemonError, SessionError
from phenorig.daemon.notify import Notifier, WatchdogFeeder
from phenorig.daemon.session import Session, SessionRequest, format_progress
from phenorig.daemon.supervisor import Opener, Rig

MAX_HISTORY = 50


class Daemon:
    """``phenorig daemon``: run until SIGTERM."""

    def __init__(
        self,
        config_path: str | None,
        *,
        overrides: Mapping[str, Any] | None = None,
        environ: Mapping[str, str] | None = None,
        opener: Opener | None = None,
        log: Callable[[str], None] | None = None,
    ) -> None:
        self.config_path = config_path
        self.overrides = dict(overrides or {})
        self.environ = environ
        self.opener = opener
        self.log = log or (lambda msg: print(msg, flush=True))
        self.config: Config = self._load()
        self.notifier = Notifier(environ)
        self.watchdog = WatchdogFeeder(self.notifier, self._healthy)
        self.rig: Rig | None = None
        self.control: ControlServer | None = None
        self.session: Session | None = None
        self._session_thread: threading.Thread | None = None
        self._session_error: str = ""
        self.history: list[dict[str, Any]] = []
        self.sessions_done = 0
        self._lock = threading.RLock()
        self._wake = threading.Event()
        self._terminate = ""
        self._reload = False
        self._block_s = 0.0
        self._status_text = ""
        self.started = time.monotonic()
        self.loops = 0

    # -- config --------------------------------------------------------------------------------
    def _load(self) -> Config:
        return config_mod.load(self.config_path, overrides=self.overrides, environ=self.environ)

    def _open_rig(self, cfg: Config) -> Rig:
        return Rig(dict(cfg.devices), config=cfg.supervisor, opener=self.opener).start()

    def _apply_reload(self) -> None:
        self._reload = False
        self.notifier.reloading()
        try:
            new = self._load()
        except ConfigError as exc:
            self.log(f"reload refused, keeping the running config: {exc}")
            self.notifier.ready(f"reload failed: {exc}")
            return
        old = self.config
        self.config = new
        if new.devices != old.devices or new.supervisor != old.supervisor:
            self.log(f"reload: devices changed ({sorted(old.devices)} -> {sorted(new.devices)}), reopening")
            if self.rig is not None:
                self.rig.close()
            self.rig = self._open_rig(new)
        if (new.daemon.socket, new.daemon.socket_mode, new.daemon.socket_group) != (
            old.daemon.socket,
            old.daemon.socket_mode,
            old.daemon.socket_group,
        ):
            self.log("reload: control socket settings changed; they take effect at the next restart")
        self.log(f"reloaded config from {self.config_path or '(defaults)'}")
        self.notifier.ready(self._status())

    # -- signals -------------------------------------------------------------------------------
    def _on_signal(self, signum: int, frame: object) -> None:
        if signum == signal.SIGHUP:
            self._reload = True
        else:
            self._terminate = signal.Signals(signum).name
        self._wake.set()

    # -- health and status ---------------------------------------------------------------------
    def _healthy(self) -> bool:
        return self.control is not None and self.control.alive

    @property
    def recording(self) -> bool:
        return self._session_thread is not None and self._session_thread.is_alive()

    def _status(self) -> str:
        rig = self.rig
        states = {n: r.state for n, r in rig.readers.items()} if rig else {}
        bad = {n: s for n, s in states.items() if s != "ok"}
        devs = f"{len(states) - len(bad)}/{len(states)} devices ok" + (f" ({', '.join(f'{n} {s}' for n, s in bad.items())})" if bad else "")
        if self.recording and self.session is not None:
            return f"recording: {format_progress(self.session.progress)}; {devs}"
        return f"idle; {devs}"

    # -- sessions ------------------------------------------------------------------------------
    def start_session(self, params: Mapping[str, Any]) -> dict[str, Any]:
        with self._lock:
            if self._terminate:
                raise SessionError("the daemon is stopping; no new session", reason="stopping")
            if self.recording:
                assert self.session is not None
                msg = f"a session is already running ({self.session.plan.kind}, plant {self.session.plan.plant_id}); stop it first"
                raise SessionError(msg, reason="busy")
            if self.rig is None:
                raise SessionError("devices are not open yet", reason="starting")
            req = SessionRequest.from_dict(dict(params))
            session = Session(self.rig, self.config, req)
            self.session = session
            self._session_error = ""
            self._session_thread = threading.Thread(target=self._run_session, args=(session,), name="session", daemon=True)
            self._session_thread.start()
        return {"plan": {"kind": session.plan.kind, "plant_id": session.plan.plant_id, "campaign": session.plan.campaign}}

    def _run_session(self, session: Session) -> None:
        try:
            result = session.run()
        except DaemonError as exc:
            self._session_error = str(exc)
            entry: dict[str, Any] = {"status": "refused", "reason": str(exc), "plant_id": session.plan.plant_id, "path": None}
        else:
            entry = {k: v for k, v in result.to_dict().items() if k != "events"}
            entry["dropped"] = sum(s.get("dropped_total", 0) for s in result.streams.values())
        self.log(f"session {entry['status']}: {entry.get('path')} {entry.get('reason') or ''}".rstrip())
        with self._lock:
            self.history = [*self.history[-MAX_HISTORY + 1 :], entry]
            self.sessions_done += 1
        self._wake.set()

    # -- control requests ----------------------------------------------------------------------
    def handle(self, req: dict[str, Any]) -> dict[str, Any]:
        cmd = req.get("cmd", "")
        params = {k: v for k, v in req.items() if k != "cmd"}
        try:
            if cmd == "status":
                return {"ok": True, **self.status_dict()}
            if cmd == "devices":
                return {"ok": True, "devices": self.rig.status() if self.rig else {}}
            if cmd == "scan":
                from phenorig.daemon.scan import scan

                return {"ok": True, "found": scan()}
            if cmd == "record":
                return {"ok": True, **self.start_session(params)}
            if cmd == "stop":
                if not self.recording or self.session is None:
                    return {"ok": False, "error": "no session is running"}
                self.session.request_stop(str(params.get("reason") or "stop requested over the control socket"))
                return {"ok": True, "stopping": self.session.plan.plant_id}
            if cmd == "sessions":
                return {"ok": True, "sessions": self.list_sessions(int(params.get("limit", 20)))}
            if cmd == "reload":
                self._reload = True
                self._wake.set()
                return {"ok": True, "deferred": self.recording}
            if cmd == "debug.block":
                if not self.config.daemon.debug_requests:
                    return {"ok": False, "error": "debug requests are disabled (daemon.debug_requests = false)"}
                self._block_s = float(params.get("seconds", 1.0))
                self._wake.set()
                return {"ok": True, "blocking_s": self._block_s}
        except DaemonError as exc:
            return {"ok": False, "error": str(exc)}
        known = "status, devices, scan, record, stop, sessions, reload"
        return {"ok": False, "error": f"unknown request {cmd!r}; known: {known}"}

    def status_dict(self) -> dict[str, Any]:
        session = self.session
        return {
            "state": "stopping" if self._terminate else ("recording" if self.recording else "idle"),
            "pid": os.getpid(),
            "uptime_s": round(time.monotonic() - self.started, 1),
            "config": self.config_path or "",
            "data_root": self.config.daemon.data_root,
            "status_line": self._status_text or self._status(),
            "session": dict(session.progress) if session is not None and self.recording else None,
            "session_error": self._session_error,
            "last_session": self.history[-1] if self.history else None,
            "sessions_done": self.sessions_done,
            "streams": session.recorder.status() if session is not None and session.recorder is not None and self.recording else {},
            "devices": {n: r.state for n, r in self.rig.readers.items()} if self.rig else {},
            "watchdog": {"enabled": self.watchdog.enabled, "period_s": self.watchdog.period_s, "fed": self.watchdog.fed},
            "loops": self.loops,
        }

    def list_sessions(self, limit: int = 20) -> list[dict[str, Any]]:
        from phenorig.store import SessionReader, StoreError

        root = Path(self.config.daemon.data_root)
        out: list[dict[str, Any]] = []
        paths = sorted(root.glob("*/*.zarr"), key=lambda p: p.name, reverse=True)[: max(limit, 1)]
        for p in paths:
            try:
                r = SessionReader(p, verify=False)
                out.append(
                    {
                        "path": str(p),
                        "status": r.status,
                        "kind": r.kind,
                        "plant_id": r.metadata.get("plant_id", ""),
                        "campaign": r.metadata.get("campaign", ""),
                        "start_utc": r.attrs.get("start_utc"),
                        "reason": r.attrs.get("reason", ""),
                    }
                )
            except (StoreError, OSError) as exc:
                out.append({"path": str(p), "status": "unreadable", "reason": str(exc)})
        return out

    # -- main loop -----------------------------------------------------------------------------
    def run(self) -> int:
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
            signal.signal(sig, self._on_signal)
        cfg = self.config
        self.control = ControlServer(
            cfg.daemon.socket, self.handle, mode=cfg.daemon.socket_mode, group=cfg.daemon.socket_group
        ).start()
        self.rig = self._open_rig(cfg)
        self.log(f"phenorig daemon {os.getpid()} listening on {cfg.daemon.socket}; devices: {', '.join(cfg.devices) or 'none'}")
        self.notifier.ready(self._status())
        stop_deadline: float | None = None
        try:
            while True:
                self._wake.wait(self.config.daemon.loop_interval_s)
                self._wake.clear()
                self.loops += 1
                if self._block_s:  # debug.block: simulate a wedged main loop (watchdog test)
                    block, self._block_s = self._block_s, 0.0
                    time.sleep(block)
                if self.rig is not None:
                    for name in self.rig.check():
                        self.log(f"reader of {name} was stuck and has been restarted")
                if self._terminate:
                    if self.recording and self.session is not None:
                        if stop_deadline is None:
                            self.log(f"{self._terminate}: ending the running session")
                            self.notifier.stopping(f"stopping ({self._terminate}): closing the session store")
                            self.session.request_stop(f"daemon stopped ({self._terminate})", status="interrupted")
                            stop_deadline = time.monotonic() + 120
                        if time.monotonic() < stop_deadline:
                            self.watchdog.tick()
                            continue
                    break
                if self._reload and not self.recording:
                    self._apply_reload()
                text = self._status()
                if text != self._status_text:
                    self._status_text = text
                    self.notifier.status(text)
                self.watchdog.tick()
        finally:
            self.notifier.stopping("stopping")
            if self.control is not None:
                self.control.close()
            if self.recording and self._session_thread is not None:
                self._session_thread.join(30)
            if self.rig is not None:
                self.rig.close()
            self.notifier.close()
        self.log("phenorig daemon stopped")
        return 0

