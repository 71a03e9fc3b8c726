"""Speed of the simulator (issue 3 item 7): a 36-view 1280x720 D435i turntable session, depth + colour,
rendered and written as a session store, must take <= 30 s on the project machine.

Prints our figure (median wall time of ``write_session_store``), the budget, and as a reference from
the same run the bare cost of the two ``RaycastingScene.cast_rays`` calls per view (what no sensor
model can avoid), with the ratios. ``--json`` prints one JSON object.

    .venv/bin/python bench/sim_render.py [--views 36] [--repeat 1] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

BUDGET_S = 30.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=36)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    from phenorig.sim.render import cast
    from phenorig.sim.sensors.base import color_pose
    from phenorig.sim.spec import parse_spec
    from phenorig.sim.writers import simulate_turntable, write_session_store

    spec = parse_spec({"rig": {"kind": "turntable", "sensor": "d435i", "views": args.views, "resolution": [1280, 720],
                               "seed": 7}, "plants": [{"id": "A1", "species": "maize", "leaves": 6}]})
    ours, ours_cpu = [], []
    for _ in range(args.repeat):
        with tempfile.TemporaryDirectory() as tmp:
            t0, c0 = time.perf_counter(), time.process_time()
            write_session_store(spec, Path(tmp) / "out", workers=args.workers)
            ours.append(time.perf_counter() - t0)
            ours_cpu.append(time.process_time() - c0)
    sim = simulate_turntable(spec, 0)
    cal = sim.sensor.calibration
    ref, ref_cpu = [], []
    for _ in range(args.repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        for i in range(args.views):
            pose = sim.plan.cam2turntable(i)
            cast(sim.scene, cal.depth, pose)
            cast(sim.scene, cal.color, color_pose(cal, pose))
        ref.append(time.perf_counter() - t0)
        ref_cpu.append(time.process_time() - c0)
    res = {
        "benchmark": "sim_render", "views": args.views, "resolution": "1280x720", "repeat": args.repeat,
        "ours_s": round(statistics.median(ours), 2), "budget_s": BUDGET_S,
        "ratio_to_budget": round(statistics.median(ours) / BUDGET_S, 3),
        "reference_raycast_only_s": round(statistics.median(ref), 2),
        "ratio_to_raycast_only": round(statistics.median(ours) / statistics.median(ref), 2),
        "per_view_ms": round(1000 * statistics.median(ours) / args.views, 1),
        "ours_cpu_s": round(statistics.median(ours_cpu), 2),
        "reference_raycast_only_cpu_s": round(statistics.median(ref_cpu), 2),
        "cpu_ratio_to_raycast_only": round(statistics.median(ours_cpu) / statistics.median(ref_cpu), 2),
        "ok": bool(statistics.median(ours) <= BUDGET_S),
        "load_avg_1min": round(float(np.loadtxt("/proc/loadavg", usecols=0)), 2) if Path("/proc/loadavg").exists() else None,
    }
    if args.json:
        print(json.dumps(res))
    else:
        print(f"sim_render: {args.views} views 1280x720 d435i, render + write: {res['ours_s']:.1f} s "
              f"(budget {BUDGET_S:.0f} s, ratio {res['ratio_to_budget']:.2f}); "
              f"raycast-only reference {res['reference_raycast_only_s']:.1f} s (ratio {res['ratio_to_raycast_only']:.2f}); "
              f"CPU {res['ours_cpu_s']:.1f} s vs {res['reference_raycast_only_cpu_s']:.1f} s (ratio {res['cpu_ratio_to_raycast_only']:.2f}); "
              f"load {res['load_avg_1min']}")
    return 0 if res["ok"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
