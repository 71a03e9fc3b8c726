"""``phenorig sim SPEC --out DIR``: simulate plants on a rig and write session stores + ground truth."""

from __future__ import annotations

import argparse
import json
import sys
import time

NAME = "sim"
HELP = "simulate plants on a rig (TOML spec) and write session stores with ground truth (docs/sim.md)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", nargs="?", help="simulation spec (TOML, see docs/sim.md)")
    parser.add_argument("--out", help="output directory (created; existing sessions are never overwritten)")
    parser.add_argument("--example", action="store_true", help="print an example spec and exit")
    parser.add_argument("--workers", type=int, default=2, help="render threads (default 2)")
    parser.add_argument("--check", action="store_true", help="only validate the spec, write nothing")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")


EXAMPLE = """\
# phenorig sim spec (docs/sim.md)
[rig]
kind = "turntable"      # turntable | turntable-continuous | row
sensor = "d435i"        # d435i | kinect_v2
views = 36              # turntable stops over 360 deg
distance_m = 0.8        # camera to rotation axis (turntable) or lateral offset (row)
height_m = 0.5          # camera above the soil surface / ground
tilt_deg = 25           # downward look angle
speed_m_s = 0.3         # row only
noise_scale = 1.0
seed = 7

[[plants]]
id = "A1"
species = "maize"       # maize | sugar_beet
leaves = 6
height_m = 0.45         # optional; drawn from the growth model when absent
stem_diameter_m = 0.012 # optional
leaf_length_m = [0.12, 0.2, 0.28, 0.3, 0.25, 0.15]   # optional, bottom-up
leaf_width_m = [0.015, 0.02, 0.03, 0.035, 0.03, 0.02] # optional
"""


def run(args: argparse.Namespace) -> int:
    from phenorig.sim.errors import SimError
    from phenorig.sim.spec import load_spec

    if args.example:
        print(EXAMPLE, end="")
        return 0
    if not args.spec or (not args.out and not args.check):
        msg = "phenorig sim needs a SPEC and --out DIR (or --check); `phenorig sim --example` prints a spec"
        raise SimError(msg)

    spec = load_spec(args.spec)  # a bad spec fails here, before anything is written
    if args.check:
        print(json.dumps(spec.to_dict(), indent=1) if args.json else f"{args.spec}: ok ({len(spec.plants)} plants, {spec.rig.kind})")
        return 0
    from phenorig.sim.writers import write_session_store

    t0 = time.perf_counter()
    stores = write_session_store(spec, args.out, workers=max(1, args.workers))
    dt = time.perf_counter() - t0
    if args.json:
        print(json.dumps({"stores": [str(s) for s in stores], "seconds": round(dt, 2)}))
    else:
        for s in stores:
            print(s)
        print(f"{len(stores)} session(s), {len(spec.plants)} plant(s) in {dt:.1f} s", file=sys.stderr)
    return 0
