"""Campaign scaling: N simulated turntable sessions analysed with 1 and with 2 dask workers (issue 9, item 6).

Simulates ``--sessions`` plants (default 8, D435i at 640x480, 36 views; cached in ``--data`` so a
re-run only analyses), then runs :func:`phenorig.analysis.batch.run_campaign` on a LocalCluster of
1 and of 2 single-threaded worker processes (dask sets OMP/MKL threads to 1 per worker, so one
worker really is one core). The per-session analysis is
:func:`phenorig.analysis.session.analyze_session` when it is installed, else the reconstruction
stage alone (:func:`phenorig.analysis.reconstruct.pipeline.reconstruct_session`, most of the cost).

Figures: compute time (first task submitted -> last result; the cluster's start-up is reported
apart), speed-up = t(1 worker) / t(2 workers) — the target is >= 1.7 on 2 cores — and each
worker's peak RSS. The reference is the same run on 1 worker; runs alternate 1, 2, 1, 2 ... workers
and the figure is the median over ``--repeats`` of each adjacent pair's ratio.
"CPU obtained" = the workers' CPU seconds / compute time: on an idle 2-core machine it is ~1 with
one worker and ~2 with two; when other processes load the machine it shows the cores we actually
got, which bounds the speed-up whatever the orchestration does.

    python bench/campaign.py [--sessions 8] [--repeats 1] [--data DIR] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

from phenorig.analysis.batch import run_campaign

TARGET_SPEEDUP = 1.7


def simulate(data: Path, n: int, views: int, width: int, height: int) -> Path:
    """Simulated campaign directory with ``n`` sessions (reused when the same spec was cached)."""
    from phenorig.sim.spec import parse_spec
    from phenorig.sim.writers import write_session_store

    doc = {"rig": {"kind": "turntable", "views": views, "resolution": [width, height], "seed": 11},
           "plants": [{"id": f"P{i:02d}", "leaves": 4 + i % 4} for i in range(n)],
           "session": {"campaign": "bench"}}
    spec = parse_spec(doc)
    camp = data / f"campaign-n{n}-v{views}-{width}x{height}"
    manifest = camp / "manifest.json"
    if manifest.exists() and json.loads(manifest.read_text())["spec"] == spec.to_dict():
        return camp
    shutil.rmtree(camp, ignore_errors=True)
    t0 = time.perf_counter()
    write_session_store(spec, camp, workers=os.cpu_count() or 2)
    print(f"simulated {n} sessions in {time.perf_counter() - t0:.1f} s -> {camp}", file=sys.stderr)
    return camp


def reconstruct_only(store_path: str, out_dir: str) -> dict:
    """Fallback analysis while analyze_session is missing: fuse the session, write a one-row traits.csv."""
    from phenorig.analysis.reconstruct.pipeline import reconstruct_session
    from phenorig.store import SessionReader

    r = SessionReader(store_path)
    res = reconstruct_session(store_path)
    pts = res.cloud.points
    import numpy as np

    z = np.asarray(pts)[:, 2] if len(pts) else np.array([np.nan])
    pd.DataFrame([{"plant_id": r.metadata.get("plant_id", ""), "session_id": r.session_id,
                   "height_m": float(np.nanmax(z) - max(0.0, float(np.nanmin(z))))}]).to_csv(Path(out_dir) / "traits.csv", index=False)
    return {"status": "ok", "points": len(pts)}


def pick_analysis():
    try:
        from phenorig.analysis.session import analyze_session
    except ImportError:
        return reconstruct_only, "reconstruct_session (analyze_session not available yet)"
    return analyze_session, "analyze_session"


_SPIN = "import time\nt = time.process_time()\nx = 0\nfor i in range(12_000_000): x += i\n"


def machine_parallelism() -> float:
    """Speed-up two busy CPU loops get over one right now: 2.0 on an idle 2-core machine.

    The campaign's speed-up cannot beat it whatever the orchestration does, so it is printed next
    to ours (other tenants of a shared machine take cores away).
    """
    import subprocess

    def run(n: int) -> float:
        t0 = time.perf_counter()
        procs = [subprocess.Popen([sys.executable, "-c", _SPIN]) for _ in range(n)]
        for p in procs:
            p.wait()
        return time.perf_counter() - t0

    return 2 * run(1) / run(2)


def one_run(camp: Path, workers: int, analyze) -> dict:
    out = Path(tempfile.mkdtemp(prefix=f"phenorig-bench-w{workers}-"))
    try:
        t0 = time.perf_counter()
        res = run_campaign([str(camp)], out, workers=workers, analyze=analyze, resume=False, progress=False)
        wall = time.perf_counter() - t0
    finally:
        shutil.rmtree(out, ignore_errors=True)
    failed = [f"{s.name}: {s.error}" for s in res.failed]
    peaks: dict[str, int] = {}
    for s in res.sessions:
        if s.worker and s.peak_rss_bytes:
            peaks[s.worker] = max(peaks.get(s.worker, 0), s.peak_rss_bytes)
    cpu = sum(s.cpu_s for s in res.sessions)
    return {"workers": workers, "compute_s": res.compute_s, "wall_s": wall, "startup_s": wall - res.compute_s,
            "cpu_s": cpu, "cores_obtained": cpu / res.compute_s if res.compute_s else 0.0,
            "load_avg_1min": os.getloadavg()[0],
            "sessions": len(res.sessions), "failed": failed,
            "session_s_median": statistics.median(s.duration_s for s in res.sessions),
            "peak_rss_mb_per_worker": {w: round(b / 2**20, 1) for w, b in sorted(peaks.items())}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sessions", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--views", type=int, default=36)
    ap.add_argument("--resolution", default="640x480")
    ap.add_argument("--data", type=Path, default=Path(tempfile.gettempdir()) / "phenorig-bench-campaign")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.sessions < 8:
        ap.error("--sessions must be >= 8 (issue 9, item 6)")
    w, h = (int(v) for v in a.resolution.split("x"))
    camp = simulate(a.data, a.sessions, a.views, w, h)
    analyze, analysis_name = pick_analysis()
    runs: dict[int, list[dict]] = {1: [], 2: []}
    available = [machine_parallelism()]
    for _ in range(a.repeats):
        for n in (1, 2):
            runs[n].append(one_run(camp, n, analyze))
            print(f"  {n} worker(s): {runs[n][-1]['compute_s']:.1f} s", file=sys.stderr)
    available.append(machine_parallelism())
    med = {n: statistics.median(r["compute_s"] for r in rs) for n, rs in runs.items()}
    # runs alternate 1, 2, 1, 2...: the ratio of each adjacent pair sees about the same machine load,
    # so the median of the pair ratios is the figure (the ratio of the two medians is reported too)
    pair_ratios = [a["compute_s"] / b["compute_s"] for a, b in zip(runs[1], runs[2], strict=True)]
    speedup = statistics.median(pair_ratios)
    # the same analysis must have done the same work in both configurations, else the ratio is moot
    cpu = {n: statistics.median(r["cpu_s"] for r in rs) for n, rs in runs.items()}
    comparable = abs(cpu[1] - cpu[2]) <= 0.2 * max(cpu.values()) and not any(r["failed"] for rs in runs.values() for r in rs)
    result = {
        "benchmark": "campaign", "analysis": analysis_name, "sessions": a.sessions, "cores": os.cpu_count(),
        "repeats": a.repeats, "ours_2_workers_s": med[2], "reference_1_worker_s": med[1],
        "speedup": speedup, "pair_ratios": pair_ratios, "ratio_of_medians": med[1] / med[2],
        "target_speedup": TARGET_SPEEDUP, "meets_target": speedup >= TARGET_SPEEDUP,
        "cpu_s_1_worker": cpu[1], "cpu_s_2_workers": cpu[2], "comparable": comparable,
        "machine_speedup_available": available,
        "load_avg_1min": os.getloadavg()[0], "runs": runs,
    }
    if a.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"campaign of {a.sessions} simulated sessions, analysis: {analysis_name}, {os.cpu_count()} cores "
              f"(1-min load {result['load_avg_1min']:.1f})")
        for n in (1, 2):
            r = runs[n][-1]
            print(f"  {n} worker(s): compute {med[n]:.1f} s (median of {a.repeats}), cluster start {r['startup_s']:.1f} s, "
                  f"per session {r['session_s_median']:.1f} s, CPU obtained {r['cores_obtained']:.2f} cores "
                  f"(load {r['load_avg_1min']:.1f}), failed {len(r['failed'])}, "
                  f"peak RSS per worker {r['peak_rss_mb_per_worker']} MB")
        print(f"  speed-up 2 vs 1 worker (reference/ours, median of {a.repeats} adjacent pairs "
              f"{', '.join(f'{r:.2f}' for r in pair_ratios)}): {speedup:.2f}x (target >= {TARGET_SPEEDUP}) "
              f"{'OK' if result['meets_target'] else 'BELOW TARGET'}; ratio of medians {med[1] / med[2]:.2f}x")
        print(f"  speed-up this machine offered two busy loops over one (before, after): "
              f"{available[0]:.2f}x, {available[1]:.2f}x (2.0 when the 2 cores are free)")
        if not comparable:
            print(f"  NOT COMPARABLE: the analysis used {cpu[1]:.0f} CPU s with 1 worker and {cpu[2]:.0f} with 2, "
                  "or sessions failed (the analysis changed or broke between the runs)")
        for n in (1, 2):
            for f in runs[n][-1]["failed"]:
                print(f"  failed ({n} worker(s)): {f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
