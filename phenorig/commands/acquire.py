"""``phenorig acquire``: record one session in-process, with the daemon's own session code."""

from __future__ import annotations

import argparse
import signal
import sys
import time

from phenorig.daemon.config import parse_device_args

NAME = "acquire"
HELP = "record one session (turntable or continuous) in this process and write its store"


def add_session_arguments(parser: argparse.ArgumentParser) -> None:
    """Session options shared with ``phenorig ctl record``."""
    parser.add_argument("--session", choices=("turntable", "continuous"), default=None, help="session kind")
    parser.add_argument("--plant", default="plant", help="plant id (a safe file-name component)")
    parser.add_argument("--genotype", default=None)
    parser.add_argument("--campaign", default=None, help="campaign name (sub-directory of the data root)")
    parser.add_argument("--operator", default=None)
    parser.add_argument("--notes", default=None)
    parser.add_argument("--stops", type=int, default=None, help="turntable stops (default 60)")
    parser.add_argument("--step-deg", type=float, default=None, help="degrees between stops (default 6)")
    parser.add_argument("--settle", type=float, default=None, help="seconds to wait at each stop after the turntable is idle")
    parser.add_argument("--frames-per-stop", type=int, default=None, help="framesets per camera at each stop")
    parser.add_argument("--speed", type=float, default=None, help="continuous: turntable speed in deg/s (0: none)")
    parser.add_argument("--duration", type=float, default=None, help="continuous: stop after S seconds (0: no limit)")
    parser.add_argument("--frames", type=int, default=None, help="continuous: stop after N framesets of the first camera")
    parser.add_argument("--plants", default=None, metavar="ID,ID,...",
                        help="continuous row session: plant ids in order along the row (default: [session] plants)")
    parser.add_argument("--genotypes", default=None, metavar="G,G,...", help="one genotype per --plants entry")


def request_params(args: argparse.Namespace) -> dict:
    return {
        k: v
        for k, v in {
            "kind": args.session,
            "plant_id": args.plant,
            "genotype": args.genotype,
            "campaign": args.campaign,
            "operator": args.operator,
            "notes": args.notes,
            "stops": args.stops,
            "step_deg": args.step_deg,
            "settle_s": args.settle,
            "frames_per_stop": args.frames_per_stop,
            "speed_deg_s": args.speed,
            "duration_s": args.duration,
            "frames": args.frames,
            "plants": args.plants,
            "genotypes": args.genotypes,
        }.items()
        if v is not None
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None, help="TOML config file (devices, defaults)")
    parser.add_argument("--device", action="append", metavar="NAME=URL", help="add or replace a device (repeatable)")
    parser.add_argument("--out", default=None, help="data root to write into (default: daemon.data_root)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    add_session_arguments(parser)


class ProgressPrinter:
    """Progress on one line on a terminal (a line per update elsewhere, at most every 2 s)."""

    def __init__(self, stream=None, *, min_interval_s: float = 2.0) -> None:
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.min_interval_s = 0.1 if self.tty else min_interval_s
        self._last = 0.0
        self._last_text = ""

    def __call__(self, progress: dict) -> None:
        from phenorig.daemon.session import format_progress

        text = format_progress(progress)
        now = time.monotonic()
        final = bool(progress.get("status"))
        if text == self._last_text or (now - self._last < self.min_interval_s and not final):
            return
        self._last, self._last_text = now, text
        if self.tty:
            self.stream.write("\r\033[K" + text + ("\n" if final else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


def run(args: argparse.Namespace) -> int:
    from phenorig.daemon import config as config_mod
    from phenorig.daemon.session import Session, SessionRequest
    from phenorig.daemon.supervisor import Rig

    over: dict = {}
    devices = parse_device_args(args.device)
    if devices:
        over["devices"] = devices
    cfg = config_mod.load(args.config, overrides=over)
    if not cfg.devices:
        print("error: no devices: give --device NAME=URL (e.g. --device tt=fake+zaber://) or a --config with [devices]", file=sys.stderr)
        return 2
    params = request_params(args)
    if args.out:
        params["out"] = args.out
    request = SessionRequest.from_dict(params)
    rig = Rig(dict(cfg.devices), config=cfg.supervisor).start()
    session = Session(rig, cfg, request, on_progress=None if args.quiet else ProgressPrinter())

    def stop(signum: int, frame: object) -> None:
        session.request_stop(f"stopped by {signal.Signals(signum).name}", status="interrupted")

    old = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        result = session.run()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        rig.close()
    dropped = sum(s.get("dropped_total", 0) for s in result.streams.values())
    written = ", ".join(f"{k} {v['written']}" for k, v in result.streams.items() if v["written"])
    print(f"{result.status}: {result.path}" + (f" ({result.reason})" if result.reason else ""))
    print(f"  {result.elapsed_s:.1f} s; samples: {written or 'none'}; dropped: {dropped}")
    return 0 if result.status == "complete" else 1
