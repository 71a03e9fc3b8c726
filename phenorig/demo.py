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

A **row** spec (a moving platform, seed 003 §2.1 / seed 004 §2.1) is one pass over all plants:

1. simulate the pass; ``truth/<plant>/`` per plant;
2. device fixtures in ``DIR/fixtures/row/``: the D435i recording, and the VN-100 (``$VNYMR``) and
   total-station (``$PTNL,PJK``, the local grid) transcripts written by the simulator's device-format
   writers (:mod:`phenorig.sim.devformats`) with their recorded timing;
3. record them with the daemon's *continuous* session, every device replayed at its recorded
   pace: ``realsense+file://...?real_time=1`` (the recording's message times are the frames'
   device times, drivers/realsense_record.py), ``replay+vectornav://...?rate=1`` and
   ``replay+nmea-ts://...?rate=1``. The three clocks start when the devices open, so every
   fixture begins with ``LEAD_IN_S`` of the platform standing at the row's start (the operator
   starting the recording before driving off): whatever the session misses while it starts up is
   that still lead-in, and the host timestamps of all streams line up as on a real platform;
4. analyse the one store (row split into plants) and compare each plant with its truth.

The platform geometry (prism lever arm, ``cam2platform``, site axes: what the analysis reads) is
the daemon config's ``[platform]`` section, the plants in row order the session request's
``plants`` (store metadata ``plants``/``genotypes``); the spec goes into the store's config as
provenance (``sim``, :class:`~phenorig.daemon.session.Session` ``extra_config``).

A **turntable-continuous** spec (the plate turning at ``rotation_deg_s``, frames at ``fps``) is
recorded per plant with the daemon's continuous session: ``fake+zaber://`` (the Zaber driver on its
protocol fake, which turns only when the session commands ``move vel``) and the rendered views as
a real-time recording (``realsense+file://...?real_time=1&motion=0``). The session waits until
the turntable turns at the commanded speed, then plays the recording from its first frame
(:meth:`~phenorig.daemon.supervisor.CameraReader.restart_recording`): the recorded views turn at
that speed from their first frame on, so the angle stream the session polls, interpolated at each
frame's host time, is the angle the frame was rendered at (up to the start offset the analysis
removes by using angles relative to the first view, and the host's frame-arrival jitter).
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

import numpy as np

from phenorig.analysis.columns import PLANT_TRAIT_NAMES
from phenorig.daemon.config import Config, from_dict
from phenorig.daemon.session import Session, SessionRequest
from phenorig.daemon.supervisor import Rig

#: seconds of a still platform at the start of every row fixture: longer than the rig needs from
#: opening the devices (when the replays' clocks start) to the session's first read
LEAD_IN_S = 2.0
#: camera frame rate during the lead-in (still views; fewer frames, a smaller recording)
LEAD_IN_FPS = 2

#: the greenhouse default: one maize plant, D435i at 640x480 (a D435i mode, seed 003 §2.1 uses
#: 1280x720; the smaller mode keeps rendering + analysis under two minutes on two cores),
#: 36 stops of 10 deg (seed 001 uses 60 x 6 deg; `--spec` takes any other setting)
DEFAULT_SPEC: dict[str, Any] = {
    "rig": {"kind": "turntable", "sensor": "d435i", "views": 36, "resolution": [640, 480], "seed": 7},
    "plants": [{"id": "maize-01", "species": "maize", "leaves": 7, "genotype": "B73-sim"}],
    "session": {"campaign": "demo", "operator": "phenorig demo", "notes": "simulated greenhouse turntable session"},
}

#: traits compared with the simulator's truth.json (ARCHITECTURE.md, Outputs)
TRAITS = PLANT_TRAIT_NAMES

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


def plate_board(plate: Any) -> dict[str, Any]:
    """The ``[turntable]`` keys of the simulated plate's ChArUco board (sim/scene.py PlateParams),
    as a real rig's config states its plate, so the analysis calibrates the axis from the views."""
    return {"charuco_squares": [plate.squares, plate.squares], "charuco_square_m": plate.square_m,
            "charuco_marker_m": plate.marker_m, "charuco_dictionary": plate.dictionary}


def _record(spec: Any, plant_index: int, fixture: Path, stores: Path, log: Log, plate: Any) -> Any:
    """Record the fixture through the daemon's supervisor and step-and-shoot session code."""
    rig_spec = spec.rig
    pspec = spec.plants[plant_index]
    n = rig_spec.views
    cfg = from_dict(
        {
            "daemon": {"data_root": str(stores), "min_free_gb": 0.5},
            "session": {"campaign": spec.session.get("campaign", "demo"), "operator": spec.session.get("operator", "")},
            "turntable": {"stops": n, "step_deg": 360.0 / n, "settle_s": 0.0, "frames_per_stop": 1, **plate_board(plate)},
            "recorder": {"color_codec": rig_spec.color_codec},
            "devices": {
                "turntable": "fake+zaber://?max_speed=720&max_accel=2880",
                "d435i": f"realsense+file://{fixture}?real_time=0",
            },
        }
    )
    req = SessionRequest(
        kind="turntable",
        plant_id=pspec.id,
        genotype=pspec.genotype,
        notes=spec.session.get("notes", "") or "phenorig demo (simulated)",
    )
    return _run_session(cfg, req, log, extra_config={"sim": spec.to_dict()})


def _write_continuous_fixture(sim: Any, path: Path, log: Log) -> int:
    """Render the views of a continuous turn and write them as a recording paced at the frame rate
    (message time = the frame's device time); no camera IMU (a still camera, nothing to learn)."""
    from phenorig.drivers.realsense_record import write_recording
    from phenorig.sim.writers import device_time

    n = len(sim.plan.t_ns)
    frames = []
    t0 = time.monotonic()
    for i, frame in sim.frames(2):
        frames.append((int(device_time(int(sim.plan.t_ns[i]))), frame.color, frame.depth_raw))
        if (i + 1) % max(1, n // 6) == 0 or i + 1 == n:
            log(f"    rendered {i + 1}/{n} views ({time.monotonic() - t0:.0f} s)")
    info = sim.sensor.info
    path.parent.mkdir(parents=True, exist_ok=True)
    write_recording(path, calibration=sim.sensor.calibration, frames=frames, fps=sim.spec.rig.fps,
                    serial=info.serial, name=info.model, firmware=info.firmware)
    return n


def continuous_config(spec: Any, fixture: Path, stores: Path, plate: Any) -> Config:
    """The daemon config of a ``turntable-continuous`` demo session (module doc)."""
    rig = spec.rig
    speed = float(rig.rotation_deg_s)
    turn_s = 360.0 / speed
    return from_dict(
        {
            "daemon": {"data_root": str(stores), "min_free_gb": 0.5},
            "session": {"campaign": spec.session.get("campaign", "demo"), "operator": spec.session.get("operator", "")},
            # a safety limit only: the session ends when the camera recording does
            "continuous": {"speed_deg_s": speed, "duration_s": round(turn_s + 20.0, 1), "turntable_poll_hz": 20.0},
            "turntable": {"move_timeout_s": 30.0, **plate_board(plate)},
            "recorder": {"color_codec": rig.color_codec},
            "devices": {
                # the stage accelerates at 8x the speed per second: at speed in 1/8 s
                "turntable": f"fake+zaber://?max_speed={max(90.0, 2 * speed):g}&max_accel={max(180.0, 8 * speed):g}",
                "d435i": f"realsense+file://{fixture}?real_time=1&motion=0",
            },
        }
    )


def _record_continuous(spec: Any, plant_index: int, fixture: Path, stores: Path, log: Log, plate: Any) -> Any:
    """Record a continuous turn through the daemon's continuous session (fake Zaber + real-time recording)."""
    pspec = spec.plants[plant_index]
    req = SessionRequest(
        kind="continuous",
        plant_id=pspec.id,
        genotype=pspec.genotype,
        notes=spec.session.get("notes", "") or "phenorig demo (simulated continuous turntable)",
    )
    return _run_session(continuous_config(spec, fixture, stores, plate), req, log, extra_config={"sim": spec.to_dict()})


def _run_session(cfg: Config, req: SessionRequest, log: Log, extra_config: dict[str, Any] | None = None) -> Any:
    """Open ``cfg.devices`` under the daemon's supervisor and run one daemon :class:`Session`."""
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
        session = Session(rig, cfg, req, on_progress=progress, extra_config=extra_config)
        return session.run()
    finally:
        rig.close()


def _write_row_fixtures(sim: Any, fixtures: Path, log: Log) -> dict[str, Path]:
    """The row pass in the devices' own formats, each starting with ``LEAD_IN_S`` standing still."""
    from phenorig.drivers.realsense_record import write_recording
    from phenorig.sim.devformats import write_totalstation_transcript, write_vn100_transcript
    from phenorig.sim.writers import device_time

    spec, plan = sim.spec, sim.plan
    fixtures.mkdir(parents=True, exist_ok=True)
    paths = {"d435i": fixtures / "d435i.db3", "vn100": fixtures / "vn100.transcript", "totalstation": fixtures / "totalstation.transcript"}
    for p in paths.values():
        if p.exists():
            p.unlink()
    write_vn100_transcript(paths["vn100"], spec, lead_in_s=LEAD_IN_S)
    # a robotic total station tracking the prism reports the local grid ($PTNL,PJK) only; a GNSS
    # $GPGGA on the same line would interleave a second, differently referenced track
    write_totalstation_transcript(paths["totalstation"], spec, lead_in_s=LEAD_IN_S, sentences=("PJK",))
    n = len(plan.t_ns)
    t_pass = device_time(plan.t_ns)
    frames: list[tuple[int, np.ndarray, np.ndarray]] = []
    t0 = time.monotonic()
    n_lead = int(LEAD_IN_S * LEAD_IN_FPS)
    for i, frame in sim.frames(2):
        if i == 0:  # the still platform at the row's start: the first view, every 1/LEAD_IN_FPS s
            for k in range(n_lead, 0, -1):
                frames.append((int(t_pass[0]) - int(k * 1e9 / LEAD_IN_FPS), frame.color, frame.depth_raw))
        frames.append((int(t_pass[i]), frame.color, frame.depth_raw))
        if (i + 1) % max(1, n // 4) == 0 or i + 1 == n:
            log(f"    rendered {i + 1}/{n} views of the pass ({time.monotonic() - t0:.0f} s)")
    info = sim.sensor.info
    # no camera IMU: the platform's attitude is the VN-100's; the D435i's own IMU polled at the
    # frame rate from a real-time playback loses most samples (counted as device frame gaps)
    write_recording(paths["d435i"], calibration=sim.sensor.calibration, frames=frames, fps=spec.rig.fps,
                    serial=info.serial, name=info.model, firmware=info.firmware)
    return paths


def _record_row(spec: Any, sim: Any, paths: dict[str, Path], stores: Path, log: Log) -> Any:
    """Record the row fixtures with the daemon's continuous session, every device replayed in real time."""
    plan = sim.plan
    pp = plan.params
    pass_s = (int(plan.t_ns[-1]) - int(plan.t_ns[0])) / 1e9
    cfg = from_dict(
        {
            "daemon": {"data_root": str(stores), "min_free_gb": 0.5},
            # the rig's mount: prism and depth camera on the platform, as a real row rig's config states it
            "platform": {"prism_lever_m": list(pp.prism_lever_m), "cam2platform": np.asarray(plan.cam2platform).tolist(), "site_axes": "ENU"},
            "session": {"campaign": spec.session.get("campaign", "demo"), "operator": spec.session.get("operator", "")},
            # a safety limit only: the session ends when the camera recording does
            "continuous": {"speed_deg_s": 0.0, "duration_s": round(LEAD_IN_S + pass_s + 20.0, 1)},
            "recorder": {"color_codec": spec.rig.color_codec},
            "devices": {
                "d435i": f"realsense+file://{paths['d435i']}?real_time=1&motion=0",
                "vn100": f"replay+vectornav://{paths['vn100']}?rate=1",
                "totalstation": f"replay+nmea-ts://{paths['totalstation']}?rate=1",
            },
        }
    )
    req = SessionRequest(
        kind="continuous",
        plant_id="row",
        plants=[p.id for p in spec.plants],
        genotypes=[p.genotype for p in spec.plants] if any(p.genotype for p in spec.plants) else None,
        notes=spec.session.get("notes", "") or "phenorig demo (simulated row pass)",
    )
    return _run_session(cfg, req, log, extra_config={"sim": spec.to_dict()})


@dataclass
class _FailedAnalysis:
    """What the demo reports when the analysis stage raised instead of returning a result."""

    status: str
    plants: list[Any] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)


def _analyze_safely(analyze: Callable[..., Any], store: str | Path, out_dir: Path) -> Any:
    """Run the analysis; an exception it raises (a stage still being built, a store it cannot
    handle yet) becomes a reported failure: the recording and the other plants stay usable."""
    try:
        return analyze(store, out_dir)
    except Exception as exc:  # noqa: BLE001 - the demo reports any analysis failure instead of crashing
        status = f"failed: {type(exc).__name__}: {exc}"
        return _FailedAnalysis(status, problems=[status])


def continuous_summary(store: str | Path, speed_deg_s: float) -> str:
    """One line about a continuous turntable store: frames, angle trace speed, angle span of the frames."""
    from phenorig.store import SessionReader

    r = SessionReader(store)
    if "turntable" not in r.streams or not any(n.startswith("cameras/") for n in r.streams):
        return f"continuous store without turntable or camera stream ({', '.join(r.streams)})"
    tt = r.stream("turntable")
    cam = r.stream(next(n for n in r.streams if n.startswith("cameras/") and n.count("/") == 1))
    t_tt, ang = tt["t_host_ns"][:], np.unwrap(tt["angle_deg"][:].astype(float), period=360.0)
    t_cam = cam["t_host_ns"][:]
    if len(t_cam) < 2 or len(t_tt) < 2:
        return f"{len(t_cam)} frames, {len(t_tt)} turntable samples"
    inside = (t_tt >= t_cam[0]) & (t_tt <= t_cam[-1])
    speed = np.polyfit((t_tt[inside] - t_tt[inside][0]) / 1e9, ang[inside], 1)[0] if inside.sum() >= 2 else math.nan
    a = np.interp(t_cam, t_tt, ang)
    return (f"{len(t_cam)} frames over {(t_cam[-1] - t_cam[0]) / 1e9:.1f} s, turntable {speed:.2f} deg/s "
            f"(commanded {speed_deg_s:g}), frames span {a[-1] - a[0]:.1f} deg of rotation")


def stream_host_ranges(store: str | Path) -> dict[str, tuple[int, int, int]]:
    """(first, last host time ns, samples) of every non-empty stream of a store but events."""
    from phenorig.store import SessionReader

    r = SessionReader(store)
    out = {}
    for name in r.streams:
        if name == "events":
            continue
        s = r.stream(name)
        if len(s):
            t = s["t_host_ns"][:]
            out[name] = (int(t[0]), int(t[-1]), len(s))
    return out


def _run_row(spec: Any, out: Path, analyze: Callable[..., Any] | None, log: Log, keep_fixtures: bool) -> tuple[list[PlantOutcome], list[Path]]:
    from phenorig.sim.writers import simulate_row, write_truth

    ids = [p.id for p in spec.plants]
    log(f"row pass over {len(ids)} plants ({', '.join(ids)}) at {spec.rig.speed_m_s} m/s: simulating")
    t0 = time.monotonic()
    sim = simulate_row(spec)
    outcomes = []
    for i, pspec in enumerate(spec.plants):
        truth_dir = out / "truth" / pspec.id
        if (truth_dir / "truth.json").exists():
            shutil.rmtree(truth_dir)
        oc = PlantOutcome(pspec.id)
        oc.truth = write_truth(sim.models[i], truth_dir, {"plant2row": np.asarray(sim.plan.plant2row[i]).tolist()})
        outcomes.append(oc)
    fixtures = out / "fixtures" / "row"
    paths = _write_row_fixtures(sim, fixtures, log)
    t_sim = round(time.monotonic() - t0, 1)
    log(f"  recording through the daemon's continuous session: d435i=realsense+file://{paths['d435i'].name}?real_time=1, "
        f"vn100=replay+vectornav://{paths['vn100'].name}?rate=1, totalstation=replay+nmea-ts://{paths['totalstation'].name}?rate=1")
    t0 = time.monotonic()
    res = _record_row(spec, sim, paths, out / "stores", log)
    t_rec = round(time.monotonic() - t0, 1)
    frames = int(res.streams.get("cameras/d435i", {}).get("written", 0))
    dropped = sum(int(s.get("dropped_total", 0)) for s in res.streams.values())
    log(f"  store {res.path}: {res.status}, {frames} framesets, {dropped} dropped")
    ranges = stream_host_ranges(res.path)
    if ranges:
        origin = min(a for a, _b, _n in ranges.values())
        for name, (a, b, k) in sorted(ranges.items()):
            log(f"    {name:28s} {k:6d} samples, host time {(a - origin) / 1e9:6.2f} .. {(b - origin) / 1e9:6.2f} s")
    if not keep_fixtures:
        shutil.rmtree(fixtures, ignore_errors=True)
    for oc in outcomes:
        oc.store, oc.record_status, oc.record_reason = res.path, res.status, res.reason
        oc.frames, oc.dropped = frames, dropped
        oc.timings_s = {"simulate": t_sim, "record": t_rec}
    if analyze is None:
        for oc in outcomes:
            oc.analysis_status = "not available"
        return outcomes, []
    log("  analysing the recorded store (poses from total station + IMU, row split, segmentation, traits)")
    t0 = time.monotonic()
    adir = out / "analysis" / "row"
    ares = _analyze_safely(analyze, res.path, adir)
    t_an = round(time.monotonic() - t0, 1)
    found = {p.plant_id: p for p in ares.plants}
    for oc in outcomes:
        oc.timings_s["analyse"] = t_an
        p = found.get(oc.plant_id)
        oc.analysis_status = ares.status if p is not None else f"{ares.status}; plant not found in the row"
        if p is not None:
            oc.traits = {name: getattr(p, name, math.nan) for name in TRAITS}
    log(f"  analysis: {ares.status} ({t_an:.0f} s)" + (f"; problems: {'; '.join(ares.problems)}" if ares.problems else ""))
    return outcomes, [adir]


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
    kind = spec.rig.kind
    if kind not in ("turntable", "turntable-continuous", "row"):
        from phenorig.daemon.errors import SessionError

        msg = (
            f"the demo records turntable, turntable-continuous and row specs through the daemon; this spec's rig kind is "
            f"{kind!r}. Use `[rig] kind = \"turntable\"`, `\"turntable-continuous\"` or `\"row\"`"
        )
        raise SessionError(msg, reason="unsupported spec")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    analyze, note = _analysis()
    outcomes: list[PlantOutcome] = []
    traits_parts: list[Path] = []
    leaves_parts: list[Path] = []
    if kind == "row":
        outcomes, adirs = _run_row(spec, out, analyze, log, keep_fixtures)
        traits_parts = [d / "traits.csv" for d in adirs]
        leaves_parts = [d / "leaves.csv" for d in adirs]
    continuous = kind == "turntable-continuous"
    for i, pspec in enumerate(spec.plants if kind != "row" else ()):
        oc = PlantOutcome(pspec.id)
        what = (f"a continuous turn at {spec.rig.rotation_deg_s:g} deg/s, {spec.rig.fps} fps" if continuous
                else f"{spec.rig.views} views")
        log(f"[{i + 1}/{len(spec.plants)}] plant {pspec.id} ({pspec.species}, {pspec.leaves} leaves): simulating {what}")
        t0 = time.monotonic()
        sim = simulate_turntable(spec, i)
        truth_dir = out / "truth" / pspec.id
        if (truth_dir / "truth.json").exists():
            shutil.rmtree(truth_dir)
        oc.truth = write_truth(sim.model, truth_dir, {"sim_truth": sim.sim_truth()})
        fixture = out / "fixtures" / pspec.id / "d435i.db3"
        if fixture.exists():
            fixture.unlink()
        if continuous:
            _write_continuous_fixture(sim, fixture, log)
        else:
            _write_fixture(sim, fixture, log)
        oc.timings_s["simulate"] = round(time.monotonic() - t0, 1)
        t0 = time.monotonic()
        if continuous:
            log(f"  recording through the daemon's continuous session: turntable=fake+zaber:// turning at "
                f"{spec.rig.rotation_deg_s:g} deg/s, d435i=realsense+file://{fixture.name}?real_time=1")
            res = _record_continuous(spec, i, fixture, out / "stores", log, sim.plate)
        else:
            log(f"  recording through the daemon session code: turntable=fake+zaber://, d435i=realsense+file://{fixture.name}")
            res = _record(spec, i, fixture, out / "stores", log, sim.plate)
        oc.timings_s["record"] = round(time.monotonic() - t0, 1)
        oc.store, oc.record_status, oc.record_reason = res.path, res.status, res.reason
        cam = res.streams.get("cameras/d435i", {})
        oc.frames = int(cam.get("written", 0))
        oc.dropped = sum(int(s.get("dropped_total", 0)) for s in res.streams.values())
        log(f"  store {res.path}: {res.status}, {oc.frames} framesets, {oc.dropped} dropped")
        if continuous:
            log(f"    {continuous_summary(res.path, float(spec.rig.rotation_deg_s))}")
        if not keep_fixtures:
            shutil.rmtree(fixture.parent, ignore_errors=True)
        if analyze is None:
            oc.analysis_status = "not available"
            outcomes.append(oc)
            continue
        log("  analysing the recorded store (reconstruction, segmentation, traits)")
        t0 = time.monotonic()
        adir = out / "analysis" / pspec.id
        ares = _analyze_safely(analyze, res.path, adir)
        oc.timings_s["analyse"] = round(time.monotonic() - t0, 1)
        oc.analysis_status = ares.status
        found = {p.plant_id: p for p in ares.plants}
        p = found.get(pspec.id) or (ares.plants[0] if len(ares.plants) == 1 else None)
        if p is not None:
            oc.traits = {name: getattr(p, name, math.nan) for name in TRAITS}
        elif ares.plants:
            oc.analysis_status = f"{ares.status}; {len(ares.plants)} plants found, none is {pspec.id}"
        traits_parts.append(adir / "traits.csv")
        leaves_parts.append(adir / "leaves.csv")
        log(f"  analysis: {oc.analysis_status} ({oc.timings_s['analyse']:.0f} s)"
            + (f"; problems: {'; '.join(ares.problems)}" if getattr(ares, "problems", None) else ""))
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
