"""``phenorig store info|check STORE``."""

from __future__ import annotations

import argparse
import json

from rich.console import Console
from rich.table import Table

NAME = "store"
HELP = "inspect and check session stores"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="store_command", metavar="SUBCOMMAND", required=True)
    info = sub.add_parser("info", help="streams, sample counts, rates, gaps, drops, size, compression")
    info.add_argument("store", help="path of a session store (.zarr directory)")
    info.add_argument("--json", action="store_true", help="print one JSON object")
    check = sub.add_parser("check", help="exit 0 when every committed sample reads back, 1 naming any damage")
    check.add_argument("store", help="path of a session store (.zarr directory)")
    check.add_argument("--quick", action="store_true", help="check metadata and chunk files without decoding")


def run(args: argparse.Namespace) -> int:
    if args.store_command == "info":
        return _info(args)
    return _check(args)


def _info(args: argparse.Namespace) -> int:
    from phenorig.store import store_info

    info = store_info(args.store)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    console = Console()
    md = info["metadata"]
    console.print(
        f"[bold]{info['path']}[/]  session {info['session_id']}  kind {info['kind']}  status [bold]{info['status']}[/]"
        + (f" ({info['reason']})" if info["reason"] else "")
    )
    console.print(f"start {info['start_utc']}  stop {info['stop_utc']}  host {info['host']}  phenorig {info['software_version']}")
    if md:
        console.print("metadata: " + ", ".join(f"{k}={v}" for k, v in md.items() if v not in ("", None)))
    table = Table("stream", "samples", "duration s", "rate Hz", "gaps", "dropped", "MB on disk", "ratio")
    for s in info["streams"]:
        table.add_row(
            s["stream"],
            str(s["samples"]),
            f"{s['duration_s']:.2f}",
            f"{s['rate_hz']:.1f}" if s["rate_hz"] else "-",
            str(s["gaps"]),
            str(s["dropped"]),
            f"{s['bytes_on_disk'] / 1e6:.2f}",
            f"{s['compression_ratio']:.1f}" if s["compression_ratio"] else "-",
        )
    console.print(table)
    ratio = info["compression_ratio"]
    console.print(f"total {info['bytes_on_disk'] / 1e6:.1f} MB on disk" + (f", compression {ratio:.1f}x" if ratio else ""))
    return 0


def _check(args: argparse.Namespace) -> int:
    from phenorig.store import check_store

    report = check_store(args.store, decode=not args.quick)
    for note in report.notes:
        print(f"note: {note}")
    if report.ok:
        total = sum(report.samples.values())
        print(f"ok: {report.path}: {len(report.samples)} streams, {total} committed samples, status {report.status}")
        return 0
    for problem in report.problems:
        print(f"damaged: {report.path}: {problem}")
    return 1
