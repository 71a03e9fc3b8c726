"""Speed of segmentation + all traits on one fused-size plant cloud (issue 8, 6: ~300k points <= 10 s).

The clouds are simulator plants — a maize of 10 leaves and a sugar beet of 14 (its blades measured
by MLS + marching cubes, the slower leaf area) — sampled with 300k surface points, the size of a
fused 36-view turntable cloud after the 1 mm voxel grid. Timed: ``measure_plant`` (organ
segmentation + every trait) with the default ``stem_cylinder`` segmentation, and — the reference
from the same run — seed 002's pipeline (``method="region_growing"``: region growing on
normals/curvature + Euclidean recovery over the whole plant). Medians of ``--repeat`` runs.

At the fused cloud's 1 mm of noise seed 002's region growing seeds no region (every point's
curvature is above its 0.05 threshold), so it ends early with no leaves and its time is not a
like-for-like figure; the ratio is taken at ``--peer-noise-mm`` (0.3 mm, a laser scanner's, as in
seed 002), where both pipelines find the leaves. Both noise levels are printed.

    .venv/bin/python bench/traits_speed.py [--points 300000] [--repeat 3] [--species maize,sugar_beet] [--json]
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np

GOAL_S = 10.0


LEAVES = {"maize": 10, "sugar_beet": 14}


def cloud(n: int, species: str = "maize", noise_m: float = 0.001, seed: int = 8) -> np.ndarray:
    from phenorig.sim.plants import build_plant
    from phenorig.sim.spec import PlantSpec

    m = build_plant(PlantSpec(id="speed", species=species, leaves=LEAVES[species]), np.random.default_rng(seed))
    return m.sample_surface(n, noise_m, np.random.default_rng(seed))[0]


def main(argv: list[str] | None = None) -> int:
    from phenorig.analysis.segment.organs import OrganParams
    from phenorig.analysis.traits.plant import PlantParams, measure_plant

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, default=300_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--species", default="maize,sugar_beet")
    ap.add_argument("--noise-mm", type=float, default=1.0, help="noise of the fused cloud (the goal's)")
    ap.add_argument("--peer-noise-mm", type=float, default=0.3, help="noise at which seed 002's pipeline works (the ratio's)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    out: dict = {"goal_s": GOAL_S, "species": {}}
    for species in a.species.split(","):
        runs = {}
        for noise_mm in (a.noise_mm, a.peer_noise_mm):
            pts = cloud(a.points, species, noise_mm / 1000.0)
            res = {}
            for name, organs in (("ours_stem_cylinder", OrganParams()), ("seed002_region_growing", OrganParams(method="region_growing"))):
                params = replace(PlantParams(), species=species, organs=organs)
                times, leaves = [], 0
                for _ in range(a.repeat):
                    t0 = time.perf_counter()
                    leaves = measure_plant(pts, params).leaf_count
                    times.append(time.perf_counter() - t0)
                res[name] = {"median_s": float(np.median(times)), "times_s": times, "leaf_count": leaves}
            runs[f"{noise_mm:g}mm"] = res
        goal_run, peer_run = runs[f"{a.noise_mm:g}mm"], runs[f"{a.peer_noise_mm:g}mm"]
        ours = goal_run["ours_stem_cylinder"]["median_s"]
        ratio = peer_run["ours_stem_cylinder"]["median_s"] / peer_run["seed002_region_growing"]["median_s"]
        out["species"][species] = {"points": a.points, "true_leaves": LEAVES[species], "runs": runs,
                                   "ratio_ours_over_seed002_at_peer_noise": ratio, "pass": ours <= GOAL_S}
        if not a.json:
            print(f"{species}: segmentation + all traits, {a.points} points, {LEAVES[species]} leaves, median of {a.repeat}:")
            for key, res in runs.items():
                o, r = res["ours_stem_cylinder"], res["seed002_region_growing"]
                print(f"  noise {key:>6}: ours {o['median_s']:6.2f} s ({o['leaf_count']} leaves)   seed 002 {r['median_s']:6.2f} s ({r['leaf_count']} leaves)")
            print(f"  goal <= {GOAL_S:.0f} s at {a.noise_mm:g} mm: {'PASS' if ours <= GOAL_S else 'MISS'};"
                  f" ratio ours / seed 002 at {a.peer_noise_mm:g} mm: {ratio:.2f}")
    if a.json:
        print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
