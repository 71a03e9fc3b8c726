"""``phenorig demo``: a simulated turntable session or row pass, recorded through the daemon, analysed."""

from __future__ import annotations

import argparse
import sys
import tempfile
import time

NAME = "demo"
HELP = "simulate a turntable session (step-and-shoot or continuous) or a row pass (--spec), record it with the daemon code, analyse it, compare with truth"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--spec", default=None, help="simulator spec TOML, [rig] kind turntable, turntable-continuous or row (default: one maize plant, 36 views, D435i 640x480)")
    parser.add_argument("--out", default=None, help="output directory (default: a new directory under /tmp)")
    parser.add_argument("--no-fixtures", action="store_true", help="delete the intermediate device recordings (.db3, transcripts) afterwards")


def run(args: argparse.Namespace) -> int:
    from phenorig.demo import comparison_rows, run_demo

    out = args.out or tempfile.mkdtemp(prefix="phenorig-demo-")
    t0 = time.monotonic()

    def log(msg: str) -> None:
        print(f"[{time.monotonic() - t0:5.1f} s] {msg}", flush=True)

    log(f"phenorig demo -> {out}")
    result = run_demo(args.spec, out, log=log, keep_fixtures=not args.no_fixtures)
    print()
    if not result.analysis_available:
        print(f"note: {result.analysis_note}")
    ok = True
    for oc in result.plants:
        print(f"plant {oc.plant_id}: recorded {oc.record_status} ({oc.frames} framesets, {oc.dropped} dropped) -> {oc.store}")
        if oc.record_status != "complete":
            ok = False
            print(f"  recording problem: {oc.record_reason}")
        if not oc.traits:
            if str(oc.analysis_status).startswith("failed"):
                ok = False  # the exit code says that a plant's analysis failed
            print(f"  traits: none ({oc.analysis_status})")
            continue
        print(f"  analysis: {oc.analysis_status}")
        rows = [("trait", "estimated", "truth", "error"), *comparison_rows(oc)]
        widths = [max(len(r[i]) for r in rows) for i in range(4)]
        for r in rows:
            print("  " + "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))))
    print()
    for k, v in result.files.items():
        print(f"{k:8s} {v}")
    print(f"done in {result.elapsed_s:.0f} s")
    if not result.plants:
        print("error: the spec has no plants", file=sys.stderr)
        return 1
    return 0 if ok else 1
