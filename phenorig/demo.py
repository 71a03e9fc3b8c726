"""``phenorig demo``: simulate a rig, record it through the real daemon code, analyse, compare with truth.

Per plant of a simulator spec (:mod:`phenorig.sim`):

1. **simulate**: build the synthetic plant and render every turntable view through the sensor
   model; write the simulator's ``truth.json`` (and ``truth.ply``) to ``DIR/truth/<plant>/``;
2. **device fixtures**: write the rendered frames as a real librealsense recording
   (``DIR/fixtures/<plant>/d435i.db3``, :func:`phenorig.drivers.realsense_record.write_recording`);
   the turntable is the Zaber driver on its protocol fake (``fake+zaber://``);
3. **record**: open those devices by URL (``realsense+file://...?real_time=0``, ``fake+zaber://``)
   under the daemon's supervisor and run the daemon's own step-and-shoot :class:`Session` into
   ``DIR/stores/<campaign>/<UTC>_<plant>.zarr`` — the same code path as a real greenhouse session;
4. **analyse**: :func:`phenorig.analysis.session.analyze_session` on the recorded store, when that
   stage is installed; otherwise the demo says so and prints no traits (never invented ones);
5. **compare**: ``DIR/traits.csv`` and ``DIR/leaves.csv`` for all plants, and a table of each
   estimated trait next to the ground truth.

Only step-and-shoot turntable specs are recorded this way: a continuous turntable or a row
platform needs replays of the total station and IMU lines with real-time pacing, which the demo
does not fake (it says so instead).
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from phenorig.daemon.config import from_dict
from phenorig.daemon.session import Session, SessionRequest
from phenorig.daemon.supervisor import Rig

#: the greenhouse default: one maize plant, D435i at 640x480 (a D435i mode, seed 003 §2.1 uses
#: 1280x720; the smaller mode keeps rendering + analysis under two minutes on two cores),
#: 36 stops of 10 deg (seed 001 uses 60 x 6 deg; `--spec` takes any other setting)
DEFAULT_SPEC: dict[str, Any] = {
    "rig": {"kind": "turntable", "sensor": "d435i", "views": 36, "resolution": [640, 480], "seed": 7},
    "plants": [{"id": "maize-01", "species": "maize", "leaves": 7, "genotype": "B73-sim"}],
    "session": {"campaign": "demo", "operator": "phenorig demo", "notes": "simulated greenhouse turntable session"},
}

#: traits compared with the simulator's truth.json (ARCHITECTURE.md, Outputs)
TRAITS = (
    "height_m",
    "stem_diameter_m",
    "stem_height_m",
    "canopy_breadth_m",
    "max_canopy_area_m2",
    "convex_hull_volume_m3",
    "projected_area_m2",
    "leaf_count",
    "total_leaf_area_m2",
    "mean_leaf_inclination_deg",
)

Log = Callable[[str], None]


@dataclass
class PlantOutcome:
    plant_id: str
    store: str = ""
    record_status: str = ""
    record_reason: str = ""
    frames: int = 0
    dropped: int = 0
    analysis_status: str = ""
    traits: dict[str, float] = field(default_factory=dict)
    truth: dict[str, Any] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)


@dataclass
class DemoResult:
    out_dir: str
    plants: list[PlantOutcome]
    analysis_available: bool
    analysis_note: str = ""
    files: dict[str, str] = field(default_factory=dict)
    elapsed_s: float = 0.0


def load_demo_spec(path: str | Path | None) -> Any:
    from phenorig.sim.spec import load_spec, parse_spec

    return load_spec(path) if path else parse_spec(DEFAULT_SPEC)


def _analysis() -> tuple[Callable[..., Any] | None, str]:
    try:
        from phenorig.analysis.session import analyze_session
    except ImportError as exc:
        return None, (
            f"the analysis stage is not available ({exc}): reconstruction, segmentation and traits "
            "were not run; the recorded stores are ready for `phenorig analyze` once it is installed"
        )
    return analyze_session, ""


def _write_fixture(sim: Any, path: Path, log: Log) -> int:
    """Render every view and write them as a librealsense recording; returns the frame count."""
    from phenorig.drivers.camera import MotionSample
    from phenorig.drivers.realsense_record import write_recording
    from phenorig.sim.writers import device_time

    n = len(sim.plan.t_ns)
    frames = []
    t0 = time.monotonic()
    for i, frame in sim.frames(2):
        t = int(device_time(int(sim.plan.t_ns[i])))
        frames.append((t, frame.color, frame.depth_raw))
        if (i + 1) % max(1, n // 6) == 0 or i + 1 == n:
            log(f"    rendered {i + 1}/{n} views ({time.monotonic() - t0:.0f} s)")
    # a still camera on a still stand: gravity on the accelerometer, no rotation on the gyro
    t_first, t_last = frames[0][0], frames[-1][0]
    motion = []
    k = 0
    for t in range(t_first, t_last + 1, 50_000_000):
        k += 1
        motion.append(MotionSample("accel", 0, t, k, (0.0, -9.80665, 0.0)))
        motion.append(MotionSample("gyro", 0, t, k, (0.0, 0.0, 0.0)))
    path.parent.mkdir(parents=True, exist_ok=True)
    write_recording(path, calibration=sim.sensor.calibration, frames=frames, motion=motion, fps=sim.spec.rig.fps)
    return n


def _record(spec: Any, plant_index: int, fixture: Path, stores: Path, log: Log) -> Any:
    """Record the fixture through the daemon's supervisor and step-and-shoot session code."""
    rig_spec = spec.rig
    pspec = spec.plants[plant_index]
    n = rig_spec.views
    cfg = from_dict(
        {
            "daemon": {"data_root": str(stores), "min_free_gb": 0.5},
            "session": {"campaign": spec.session.get("campaign", "demo"), "operator": spec.session.get("operator", "")},
            "turntable": {"stops": n, "step_deg": 360.0 / n, "settle_s": 0.0, "frames_per_stop": 1},
            "recorder": {"color_codec": rig_spec.color_codec},
            "devices": {
                "turntable": "fake+zaber://?max_speed=720&max_accel=2880",
                "d435i": f"realsense+file://{fixture}?real_time=0",
            },
        }
    )
    rig = Rig(dict(cfg.devices), config=cfg.supervisor).start()
    last = [0.0]

    def progress(p: dict[str, Any]) -> None:
        now = time.monotonic()
        if p.get("status") or now - last[0] > 3.0:
            last[0] = now
            from phenorig.daemon.session import format_progress

            log(f"    {format_progress(p)}")

    try:
        if not rig.wait_ready(30):
            states = {k: f"{v['state']} {v['last_error']}" for k, v in rig.status().items()}
            msg = f"demo devices did not come up: {states}"
            raise RuntimeError(msg)
        req = SessionRequest(
            kind="turntable",
            plant_id=pspec.id,
            genotype=pspec.genotype,
            notes=spec.session.get("notes", "") or "phenorig demo (simulated)",
        )
        return Session(rig, cfg, req, on_progress=progress).run()
    finally:
        rig.close()


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return "n/a"
        return f"{v:.4g}"
    return str(v)


def comparison_rows(outcome: PlantOutcome) -> list[tuple[str, str, str, str]]:
    """(trait, estimated, truth, relative error) for the printed table."""
    rows = []
    for name in TRAITS:
        est = outcome.traits.get(name, math.nan)
        true = outcome.truth.get(name, math.nan)
        err = ""
        if isinstance(est, (int, float)) and isinstance(true, (int, float)) and true and not math.isnan(est) and not math.isnan(true):
            err = f"{100 * (est - true) / abs(true):+.1f} %"
        rows.append((name, _fmt(est), _fmt(true), err))
    return rows


def _merge_csv(parts: list[Path], dest: Path) -> None:
    header: list[str] | None = None
    rows: list[list[str]] = []
    for p in parts:
        if not p.exists():
            continue
        with p.open(newline="") as fh:
            reader = csv.reader(fh)
            h = next(reader, None)
            if h is None:
                continue
            header = header or h
            rows.extend(reader)
    if header is not None:
        with dest.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(header)
            w.writerows(rows)


def run_demo(spec_path: str | Path | None, out_dir: str | Path, *, log: Log = print, keep_fixtures: bool = True) -> DemoResult:
    """Run the whole demo into ``out_dir`` (which must not hold a previous demo's stores)."""
    from phenorig.sim.writers import simulate_turntable, write_truth

    t_start = time.monotonic()
    spec = load_demo_spec(spec_path)
    if spec.rig.kind != "turntable":
        from phenorig.daemon.errors import SessionError

        msg = (
            f"the demo records step-and-shoot turntable specs through the daemon; this spec's rig kind is "
            f"{spec.rig.kind!r}. Use `[rig] kind = \"turntable\"`, or write a simulated store directly with the simulator"
        )
        raise SessionError(msg, reason="unsupported spec")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    analyze, note = _analysis()
    outcomes: list[PlantOutcome] = []
    traits_parts: list[Path] = []
    leaves_parts: list[Path] = []
    for i, pspec in enumerate(spec.plants):
        oc = PlantOutcome(pspec.id)
        log(f"[{i + 1}/{len(spec.plants)}] plant {pspec.id} ({pspec.species}, {pspec.leaves} leaves): simulating {spec.rig.views} views")
        t0 = time.monotonic()
        sim = simulate_turntable(spec, i)
        truth_dir = out / "truth" / pspec.id
        if (truth_dir / "truth.json").exists():
            shutil.rmtree(truth_dir)
        oc.truth = write_truth(sim.model, truth_dir, {"sim_truth": sim.sim_truth()})
        fixture = out / "fixtures" / pspec.id / "d435i.db3"
        if fixture.exists():
            fixture.unlink()
        _write_fixture(sim, fixture, log)
        oc.timings_s["simulate"] = round(time.monotonic() - t0, 1)
        log(f"  recording through the daemon session code: turntable=fake+zaber://, d435i=realsense+file://{fixture.name}")
        t0 = time.monotonic()
        res = _record(spec, i, fixture, out / "stores", log)
        oc.timings_s["record"] = round(time.monotonic() - t0, 1)
        oc.store, oc.record_status, oc.record_reason = res.path, res.status, res.reason
        cam = res.streams.get("cameras/d435i", {})
        oc.frames = int(cam.get("written", 0))
        oc.dropped = sum(int(s.get("dropped_total", 0)) for s in res.streams.values())
        log(f"  store {res.path}: {res.status}, {oc.frames} framesets, {oc.dropped} dropped")
        if not keep_fixtures:
            shutil.rmtree(fixture.parent, ignore_errors=True)
        if analyze is None:
            oc.analysis_status = "not available"
            outcomes.append(oc)
            continue
        log("  analysing the recorded store (reconstruction, segmentation, traits)")
        t0 = time.monotonic()
        ares = analyze(res.path, out / "analysis" / pspec.id)
        oc.timings_s["analyse"] = round(time.monotonic() - t0, 1)
        oc.analysis_status = ares.status
        if ares.plants:
            p = ares.plants[0]
            oc.traits = {name: getattr(p, name, math.nan) for name in TRAITS}
        traits_parts.append(out / "analysis" / pspec.id / "traits.csv")
        leaves_parts.append(out / "analysis" / pspec.id / "leaves.csv")
        log(f"  analysis: {ares.status} ({oc.timings_s['analyse']:.0f} s)")
        outcomes.append(oc)
    result = DemoResult(str(out), outcomes, analyze is not None, note)
    if traits_parts:
        _merge_csv(traits_parts, out / "traits.csv")
        _merge_csv(leaves_parts, out / "leaves.csv")
        result.files = {"traits": str(out / "traits.csv"), "leaves": str(out / "leaves.csv")}
    result.files["truth"] = str(out / "truth")
    result.files["stores"] = str(out / "stores")
    (out / "demo.json").write_text(
        json.dumps(
            {
                "spec": spec.to_dict(),
                "analysis_available": result.analysis_available,
                "analysis_note": note,
                "plants": [
                    {k: v for k, v in oc.__dict__.items() if k != "truth"} | {"truth": {t: oc.truth.get(t) for t in TRAITS}}
                    for oc in outcomes
                ],
            },
            indent=1,
            default=str,
        )
    )
    result.elapsed_s = round(time.monotonic() - t_start, 1)
    return result
