"""``phenorig ctl``: talk to the running daemon over its control socket (no network)."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

from phenorig.commands.acquire import ProgressPrinter, add_session_arguments, request_params

NAME = "ctl"
HELP = "control the running daemon: status, devices, scan, record, stop, sessions"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--socket", default=None, help="control socket (default: daemon.socket of --config, else /run/phenorig/control.sock)")
    parser.add_argument("--config", default=None, help="read the socket path from this config file")
    parser.add_argument("--json", action="store_true", help="print the daemon's JSON replies")
    parser.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for each reply")
    sub = parser.add_subparsers(dest="ctl_cmd", metavar="REQUEST", required=True)
    p = sub.add_parser("status", help="daemon state, the running session's progress, device health")
    p.add_argument("--watch", action="store_true", help="repeat until interrupted (or the session ends)")
    sub.add_parser("devices", help="every device: state, reconnects, counters")
    sub.add_parser("scan", help="list serial adapters and cameras plugged in, as device URLs")
    p = sub.add_parser("record", help="start a session, then follow its progress")
    add_session_arguments(p)
    p.add_argument("--no-wait", action="store_true", help="return once the session has started")
    p = sub.add_parser("stop", help="end the running session cleanly")
    p.add_argument("--reason", default=None)
    p = sub.add_parser("sessions", help="the latest session stores under the data root")
    p.add_argument("--limit", type=int, default=20)


def socket_path(args: argparse.Namespace) -> str:
    if args.socket:
        return args.socket
    from phenorig.daemon import config as config_mod

    if args.config:
        return config_mod.load(args.config).daemon.socket
    return os.environ.get("PHENORIG_DAEMON_SOCKET", config_mod.DEFAULT_SOCKET)


def _print_status(reply: dict) -> None:
    print(f"daemon {reply['state']} (pid {reply['pid']}, up {reply['uptime_s']:.0f} s): {reply.get('status_line', '')}")
    for name, state in reply.get("devices", {}).items():
        print(f"  {name:16s} {state}")
    streams = reply.get("streams") or {}
    for name, s in streams.items():
        print(f"  {name:24s} written {s['written']:7d}  queued {s['queued']:4d}/{s['queue_max']}  dropped {s['dropped_total']}")
    last = reply.get("last_session")
    if last and reply["state"] != "recording":
        print(f"  last session: {last.get('status')} {last.get('path') or ''} {last.get('reason') or ''}".rstrip())


def _follow(client, printer: ProgressPrinter, *, done_before: int, interval: float = 0.5) -> int:
    """Poll status until the session started after ``done_before`` sessions ends; 0 when complete."""
    while True:
        st = client.request("status")
        if st.get("session"):
            printer(st["session"])
        if st.get("sessions_done", 0) > done_before and st["state"] != "recording":
            last = st.get("last_session") or {}
            if last.get("status") == "refused":
                print(f"error: session refused: {last.get('reason')}", file=sys.stderr)
                return 1
            print(f"{last.get('status')}: {last.get('path')}" + (f" ({last['reason']})" if last.get("reason") else ""))
            print(f"  {last.get('elapsed_s', 0):.1f} s, dropped: {last.get('dropped', 0)}")
            return 0 if last.get("status") == "complete" else 1
        time.sleep(interval)


def run(args: argparse.Namespace) -> int:
    from phenorig.daemon.control import ControlClient

    path = socket_path(args)
    with ControlClient(path, timeout=args.timeout) as client:
        cmd = args.ctl_cmd
        if cmd == "record":
            done_before = client.request("status").get("sessions_done", 0)
            reply = client.request("record", **request_params(args))
            if args.json:
                print(json.dumps(reply, indent=2))
            else:
                plan = reply["plan"]
                print(f"recording {plan['kind']} session of plant {plan['plant_id']} (campaign {plan['campaign']})")
            if args.no_wait:
                return 0
            return _follow(client, ProgressPrinter(sys.stdout), done_before=done_before)
        params = {}
        if cmd == "stop" and args.reason:
            params["reason"] = args.reason
        if cmd == "sessions":
            params["limit"] = args.limit
        while True:
            reply = client.request(cmd, **params)
            if args.json:
                print(json.dumps({k: v for k, v in reply.items() if k != "ok"}, indent=2, default=str))
            elif cmd == "status":
                _print_status(reply)
            elif cmd == "devices":
                for name, d in reply["devices"].items():
                    err = f"  ({d['last_error']})" if d["last_error"] and d["state"] != "ok" else ""
                    print(f"{name:16s} {d['state']:12s} {d['url']}  reconnects {d['reconnects']} restarts {d['restarts']}{err}")
            elif cmd == "scan":
                for item in reply["found"]:
                    print("  ".join(f"{k}={v}" for k, v in item.items() if v))
                if not reply["found"]:
                    print("nothing found")
            elif cmd == "stop":
                print(f"stopping the session of plant {reply['stopping']}")
            elif cmd == "sessions":
                for s in reply["sessions"]:
                    print(f"{s.get('start_utc') or '':26s} {s['status']:12s} {s.get('kind', ''):11s} {s.get('plant_id', ''):12s} {s['path']}")
            if not (cmd == "status" and getattr(args, "watch", False)):
                return 0
            time.sleep(1.0)
