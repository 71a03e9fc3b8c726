"""``phenorig decode DRIVER FILE``: decode a capture with the driver's own parser.

Prints one line per record (``--json``: one JSON object per line, bad frames included as
``{"type": "error", ...}``) and a summary line: records, checksum errors, bytes skipped.
"""

from __future__ import annotations

import argparse
import json
import sys

from phenorig.drivers.decoding import ALIASES, DECODERS, DecodeSummary, decode_file, record_json

NAME = "decode"
HELP = "decode a captured serial transcript or CAN log with the real parser (records + checksum/garbage summary)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("driver", choices=sorted([*DECODERS, *ALIASES]), help="the device protocol of the capture")
    parser.add_argument("file", help="a transcript (framed .phtr or raw bytes) or, for canimu, a candump .log / .asc")
    parser.add_argument("--json", action="store_true", help="one JSON object per record, then a JSON summary")
    parser.add_argument("--date-format", choices=("mmddyy", "ddmmyy"), default="mmddyy",
                        help="date layout of NMEA PTNL sentences (Trimble writes mmddyy)")
    parser.add_argument("--errors", action="store_true", help="also print bad frames (always included with --json)")
    parser.add_argument("--limit", type=int, default=0, help="print at most N records (the summary counts all)")


def run(args: argparse.Namespace) -> int:
    summary = DecodeSummary()
    out = sys.stdout
    shown = 0
    for rec in decode_file(args.driver, args.file, date_format=args.date_format, summary=summary):
        d = record_json(rec)
        is_error = d.get("type") == "error"
        if args.limit and shown >= args.limit:
            continue
        if args.json:
            out.write(json.dumps(d, allow_nan=False) + "\n")
            shown += 1
        elif not is_error or args.errors:
            out.write(_human(d) + "\n")
            shown += 1
    s = summary.as_dict()
    if args.json:
        out.write(json.dumps({"type": "summary", **s}) + "\n")
    else:
        out.write(f"summary: {s['records']} records, {s['checksum_errors']} checksum errors, "
                  f"{s['parse_errors']} other bad frames, {s['bytes_skipped']} bytes skipped of {s['bytes']}\n")
    return 0


def _human(d: dict) -> str:
    kind = d.get("type", "?")
    def empty(v: object) -> bool:
        return v is None or (isinstance(v, list) and all(x is None for x in v))

    rest = " ".join(f"{k}={v}" for k, v in d.items() if k != "type" and not empty(v))
    return f"{kind}: {rest}"
