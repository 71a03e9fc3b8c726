"""Speed of segmentation + all traits on one fused-size plant cloud (issue 8, 6: ~300k points <= 10 s).

The cloud is a simulator maize plant (10 leaves) sampled with 300k surface points and 1 mm noise,
the size of a fused 36-view turntable cloud after the 1 mm voxel grid. Timed: ``measure_plant``
(organ segmentation + every trait) with the default ``stem_cylinder`` segmentation, and — the
reference from the same run — seed 002's pipeline (``method="region_growing"``: region growing on
normals/curvature + Euclidean recovery over the whole plant). Medians of ``--repeat`` runs.

    .venv/bin/python bench/traits_speed.py [--points 300000] [--repeat 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np

GOAL_S = 10.0


def cloud(n: int, leaves: int = 10, seed: int = 8) -> np.ndarray:
    from phenorig.sim.plants import build_plant
    from phenorig.sim.spec import PlantSpec

    m = build_plant(PlantSpec(id="speed", leaves=leaves), np.random.default_rng(seed))
    return m.sample_surface(n, 0.001, np.random.default_rng(seed))[0]


def main(argv: list[str] | None = None) -> int:
    from phenorig.analysis.segment.organs import OrganParams
    from phenorig.analysis.traits.plant import PlantParams, measure_plant

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, default=300_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    pts = cloud(a.points)
    res = {}
    for name, params in (("ours_stem_cylinder", PlantParams()),
                         ("seed002_region_growing", replace(PlantParams(), organs=OrganParams(method="region_growing")))):
        times, leaves = [], 0
        for _ in range(a.repeat):
            t0 = time.perf_counter()
            pt = measure_plant(pts, params)
            times.append(time.perf_counter() - t0)
            leaves = pt.leaf_count
        res[name] = {"median_s": float(np.median(times)), "times_s": times, "leaf_count": leaves}
    ours, ref = res["ours_stem_cylinder"]["median_s"], res["seed002_region_growing"]["median_s"]
    out = {"points": len(pts), "goal_s": GOAL_S, **res, "ratio_ours_over_seed002": ours / ref, "pass": ours <= GOAL_S}
    if a.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"segmentation + all traits, {len(pts)} points, median of {a.repeat}:")
        print(f"  ours (stem_cylinder)        {ours:6.2f} s  leaves {res['ours_stem_cylinder']['leaf_count']}  goal <= {GOAL_S:.0f} s: {'PASS' if ours <= GOAL_S else 'MISS'}")
        print(f"  seed 002 (region growing)   {ref:6.2f} s  leaves {res['seed002_region_growing']['leaf_count']}")
        print(f"  ratio ours / seed 002       {ours / ref:6.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
