"""Writing simulations: phenorig session stores, ``truth.json`` and ``truth.ply`` per plant.

Output layout of ``write_session_store(spec, out_dir)`` (docs/sim.md):

    out_dir/manifest.json                 what was written, the resolved spec
    out_dir/<plant_id>/truth.json         ground truth (ARCHITECTURE.md output names) + transforms
    out_dir/<plant_id>/truth.ply          the noise-free plant mesh (plant frame, organ label per face)
    out_dir/<plant_id>/session.zarr       turntable rigs: one session per plant
    out_dir/row/session.zarr              row rig: one continuous session for the whole row

Stores are written with :class:`phenorig.store.SessionWriter`; the simulator's knowledge (camera
poses, plant placement, plate board) goes into stream attributes ``sim_truth`` so that analysis can
be scored against it — analysis must not need it. Rendering runs on a small thread pool (Open3D's
ray caster and numpy release the GIL); every view has its own random generator seeded from
``(seed, plant, view)``, so output does not depend on scheduling.
"""

from __future__ import annotations

import json
import uuid
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from phenorig.sim.errors import SimDependencyError, SimError
from phenorig.sim.plants import PlantModel, build_plant, plant_rng
from phenorig.sim.rigs import RowPlan, TurntablePlan, row_plan, turntable_plan
from phenorig.sim.scene import PlateParams, PotParams, Scene, board2turntable, row_scene, turntable_scene
from phenorig.sim.sensors import SimFrame, make_sensor
from phenorig.sim.sensors.imu import simulate_imu
from phenorig.sim.spec import SimSpec
from phenorig.sim.truth import compute_truth

#: device clock = host clock * (1 + drift) + offset (the daemon fits both; here they are known)
DEVICE_CLOCK_OFFSET_NS = 5_000_000_000
DEVICE_CLOCK_DRIFT = 25e-6
ZABER_COUNTS_PER_REV = 1_536_000


def device_time(t_host_ns: np.ndarray | int) -> np.ndarray:
    t = np.asarray(t_host_ns, np.int64)
    return (t + DEVICE_CLOCK_OFFSET_NS + np.rint(t * DEVICE_CLOCK_DRIFT).astype(np.int64)).astype(np.int64)


def _mat(m: np.ndarray) -> list[list[float]]:
    return [[float(x) for x in row] for row in np.asarray(m)]


# -- truth files -------------------------------------------------------------------------------


def write_ply(path: Path, model: PlantModel) -> None:
    """Binary PLY: double x y z, uchar red green blue per vertex; faces with an int ``label``
    (0 scene, 1 stem, leaf_index + 1). Open3D, trimesh and CloudCompare read it."""
    v = model.vertices.astype("<f8")
    c = np.clip(np.rint(model.colors * 255), 0, 255).astype(np.uint8)
    vert = np.empty(len(v), dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    vert["x"], vert["y"], vert["z"] = v[:, 0], v[:, 1], v[:, 2]
    vert["red"], vert["green"], vert["blue"] = c[:, 0], c[:, 1], c[:, 2]
    face = np.empty(len(model.triangles), dtype=[("n", "u1"), ("v", "<i4", (3,)), ("label", "<i4")])
    face["n"], face["v"], face["label"] = 3, model.triangles, model.labels
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment phenorig.sim plant mesh, plant frame, metres, z up, soil at z = 0\n"
        f"element vertex {len(v)}\nproperty double x\nproperty double y\nproperty double z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        f"element face {len(face)}\nproperty list uchar int vertex_indices\nproperty int label\nend_header\n"
    )
    with open(path, "xb") as f:
        f.write(header.encode("ascii"))
        f.write(vert.tobytes())
        f.write(face.tobytes())


def read_ply_labels(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Read a ``truth.ply`` back: (vertices, triangles, colours 0-1, labels)."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    head = data[:end].decode("ascii").splitlines()
    nv = int(next(h for h in head if h.startswith("element vertex")).split()[-1])
    nf = int(next(h for h in head if h.startswith("element face")).split()[-1])
    vdt = np.dtype([("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    fdt = np.dtype([("n", "u1"), ("v", "<i4", (3,)), ("label", "<i4")])
    vert = np.frombuffer(data, vdt, nv, end)
    face = np.frombuffer(data, fdt, nf, end + nv * vdt.itemsize)
    xyz = np.stack([vert["x"], vert["y"], vert["z"]], -1)
    col = np.stack([vert["red"], vert["green"], vert["blue"]], -1) / 255.0
    return xyz, face["v"].astype(np.int32), col, face["label"].astype(np.int32)


def write_truth(model: PlantModel, plant_dir: Path, transforms: dict[str, Any], session_id: str = "") -> dict[str, Any]:
    """Write ``truth.json`` and ``truth.ply`` into ``plant_dir``; returns the truth dict.
    ``session_id`` is the store the plant was recorded in (the key of ``traits.csv`` rows)."""
    truth = {"session_id": session_id, **compute_truth(model)}
    truth["transforms"] = transforms
    plant_dir.mkdir(parents=True, exist_ok=True)
    with open(plant_dir / "truth.json", "x") as f:
        json.dump(truth, f, indent=1)
    write_ply(plant_dir / "truth.ply", model)
    return truth


# -- simulations (no files) ----------------------------------------------------------------------


def render_in_order(render: Callable[[int], SimFrame], n: int, workers: int) -> Iterator[tuple[int, SimFrame]]:
    """``(i, render(i))`` for i in 0..n-1 in order, with up to ``workers`` renders in flight."""
    with ThreadPoolExecutor(max_workers=workers) as pool:
        window = workers + 1
        futures: list[Any] = [pool.submit(render, i) for i in range(min(window, n))]
        for i in range(n):
            frame = futures[i].result()
            futures[i] = None  # drop the frame once handed out
            if i + window < n:
                futures.append(pool.submit(render, i + window))
            yield i, frame


@dataclass
class TurntableSim:
    """Everything about one simulated turntable session, before writing."""

    plant_index: int
    model: PlantModel
    plan: TurntablePlan
    scene: Scene
    sensor: Any
    spec: SimSpec
    plate: PlateParams = field(default_factory=PlateParams)

    def frames(self, workers: int = 2) -> Iterator[tuple[int, SimFrame]]:
        """Render every view (in order), ``workers`` at a time."""
        rig = self.spec.rig

        def one(i: int) -> SimFrame:
            rng = np.random.default_rng([rig.seed, 2, self.plant_index, i])
            return self.sensor.capture(self.scene, self.plan.cam2turntable(i), rng, rig.noise_scale)

        self.scene.prepare()
        yield from render_in_order(one, len(self.plan.t_ns), workers)

    def sim_truth(self) -> dict[str, Any]:
        p = self.plan
        return {
            "plant_id": self.model.plant_id,
            "frames": "cam2* are the depth camera's pose (x right, y down, z forward); world = turntable frame at angle 0",
            "cam2world": _mat(p.cam2world),
            "plant2turntable": _mat(p.plant2turntable),
            "board2turntable": _mat(board2turntable(self.plate)),
            "true_angle_deg": [float(a) for a in p.true_deg],
            "cam2turntable": [_mat(p.cam2turntable(i)) for i in range(len(p.t_ns))],
            "charuco": {"squares": self.plate.squares, "square_m": self.plate.square_m, "marker_m": self.plate.marker_m,
                        "dictionary": self.plate.dictionary},
        }


def simulate_turntable(spec: SimSpec, plant_index: int) -> TurntableSim:
    rig = spec.rig
    pspec = spec.plants[plant_index]
    pot = PotParams()
    rim = (pot.top_radius_m - pot.rim_m - 0.004, pot.soil_drop_m + 0.008)  # the pot is centred on the stem
    model = build_plant(pspec, plant_rng(rig.seed, plant_index), clearance=rim)
    rng = np.random.default_rng([rig.seed, 3, plant_index])
    plan = turntable_plan(rig, pot.soil_z, rng)
    scene = turntable_scene(model, plan.plant2turntable, rng, pot)
    return TurntableSim(plant_index, model, plan, scene, make_sensor(rig), spec)


@dataclass
class RowSim:
    models: list[PlantModel]
    plan: RowPlan
    scene: Scene
    sensor: Any
    spec: SimSpec

    def frames(self, workers: int = 2) -> Iterator[tuple[int, SimFrame]]:
        rig = self.spec.rig

        def one(i: int) -> SimFrame:
            rng = np.random.default_rng([rig.seed, 4, i])
            return self.sensor.capture(self.scene, self.plan.cam2row[i], rng, rig.noise_scale)

        self.scene.prepare()
        yield from render_in_order(one, len(self.plan.t_ns), workers)


def simulate_row(spec: SimSpec) -> RowSim:
    rig = spec.rig
    models = [build_plant(p, plant_rng(rig.seed, i)) for i, p in enumerate(spec.plants)]
    rng = np.random.default_rng([rig.seed, 5])
    plan = row_plan(rig, len(models), rng)
    scene = row_scene(models, plan.plant2row, rng, plan.length_m)
    return RowSim(models, plan, scene, make_sensor(rig), spec)


# -- stores ----------------------------------------------------------------------------------------


def _session_writer() -> Any:
    try:
        from phenorig.store import SessionWriter
    except ImportError as exc:
        msg = f"phenorig.store is not importable ({exc}); the simulator writes sessions through it"
        raise SimDependencyError(msg) from exc
    return SessionWriter


def _session_id(spec: SimSpec, what: str) -> str:
    key = json.dumps(spec.to_dict(), sort_keys=True) + "|" + what
    return uuid.uuid5(uuid.NAMESPACE_URL, "phenorig-sim:" + key).hex


def _metadata(spec: SimSpec, plant_id: str, genotype: str = "", **extra: Any) -> dict[str, Any]:
    return {"plant_id": plant_id, "genotype": genotype, "campaign": spec.session.get("campaign", "sim"),
            "operator": spec.session.get("operator", "phenorig sim"), "notes": spec.session.get("notes", ""),
            "simulated": True, **extra}


def _add_motion(w: Any, cam_name: str, pose_fn: Callable[[np.ndarray], np.ndarray], t0: int, t1: int,
                rng: np.random.Generator, noise_scale: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Camera IMU streams ``cameras/<name>/accel`` (250 Hz) and ``/gyro`` (200 Hz); returns the samples."""
    out = {}
    for kind, rate in (("accel", 250.0), ("gyro", 200.0)):
        t = (t0 + np.arange(int((t1 - t0) * rate / 1e9) + 1) * (1e9 / rate)).astype(np.int64)
        xyz = simulate_imu(pose_fn, t, rate, kind, rng, noise_scale)
        s = w.add_stream(f"cameras/{cam_name}/{kind}", {"t_device_ns": ("i8", ()), "frame_number": ("i8", ()), "xyz": ("f8", (3,))},
                         attrs={"units": "m/s^2" if kind == "accel" else "rad/s", "rate_hz": rate,
                                "frame": "depth camera axes (x right, y down, z forward)"})
        s.extend(t_host_ns=t, t_device_ns=device_time(t), frame_number=np.arange(1, len(t) + 1, dtype=np.int64), xyz=xyz)
        out[kind] = (t, xyz)
    return out


def _add_labels(w: Any, sensor: Any) -> Any:
    """``sim/<camera>_labels``: per depth pixel the organ label hit (-1 nothing, 0 scene, 1 stem,
    leaf_index + 1) — truth for scoring segmentation; analysis must not need it."""
    return w.add_stream(f"sim/{sensor.name}_labels", {"frame_number": ("i8", ()), "label": ("i1", sensor.depth_shape),
                                                      "plant": ("i1", sensor.depth_shape)},
                        attrs={"sim_truth": True, "labels": "-1 nothing, 0 scene, 1 stem/crown, leaf_index + 1; depth pixels",
                               "plant": "index of the plant in the spec's [[plants]], -1 nothing / scene"},
                        chunks={"label": 4, "plant": 4}, role="sim_truth")


def write_turntable_session(sim: TurntableSim, store_path: Path, *, workers: int = 2) -> None:
    """Write one simulated turntable session as a phenorig session store."""
    from phenorig.drivers.turntable import TurntableSample

    SessionWriter = _session_writer()
    spec, rig, plan, sensor = sim.spec, sim.spec.rig, sim.plan, sim.sensor
    pspec = spec.plants[sim.plant_index]
    kind = "continuous" if plan.continuous else "turntable"
    # the rig's own calibration as a real rig config carries it (analysis reads config, never sim_truth)
    plate = sim.plate
    charuco = {"squares_x": plate.squares, "squares_y": plate.squares, "square_length_m": plate.square_m,
               "marker_length_m": plate.marker_m, "dictionary": plate.dictionary}
    config = {"sim": spec.to_dict(), "session": {"kind": rig.kind, "plant_id": pspec.id}, "charuco": charuco}
    with SessionWriter(store_path, kind=kind, metadata=_metadata(spec, pspec.id, pspec.genotype), config=config,
                       session_id=_session_id(spec, pspec.id), fsync=False) as w:
        cal = sensor.calibration
        ir_shape = sensor.depth_shape if cal.ir is not None else None
        cam = w.add_camera(sensor.name, color_shape=sensor.color_shape, depth_shape=sensor.depth_shape, ir_shape=ir_shape,
                           calibration=cal.to_dict(), info=sensor.info.to_dict(), color_codec=rig.color_codec,
                           extra_fields={"angle_deg": ("f8", ()), "stop_index": ("i4", ())},
                           attrs={"sim_truth": sim.sim_truth(), "fps": rig.fps})
        tt = w.add_stream("turntable", TurntableSample.FIELDS, attrs={"device": "fake zaber X-RSW60A (simulated)",
                                                                      "counts_per_rev": ZABER_COUNTS_PER_REV})
        if plan.continuous:
            tts = np.arange(plan.t_ns[0], plan.t_ns[-1] + 1, 100_000_000, dtype=np.int64)  # 10 Hz position polls
            ang = np.interp(tts, plan.t_ns, plan.reported_deg)
            tt.extend(t_host_ns=tts, angle_deg=ang, commanded_deg=np.full(len(tts), np.nan), busy=np.ones(len(tts), bool))
        else:
            prev = np.concatenate([[0.0], plan.reported_deg[:-1]])
            t_move = plan.t_ns - 450_000_000
            t_idle = plan.t_ns - 50_000_000
            tt.extend(t_host_ns=np.ravel(np.column_stack([t_move, t_idle])),
                      angle_deg=np.ravel(np.column_stack([(prev + plan.reported_deg) / 2, plan.reported_deg])),
                      commanded_deg=np.repeat(plan.commanded_deg, 2),
                      busy=np.ravel(np.column_stack([np.ones(len(prev), bool), np.zeros(len(prev), bool)])))
        w.event("session", f"simulated {rig.kind} session of plant {pspec.id}", plant_id=pspec.id, views=len(plan.t_ns))
        labels = _add_labels(w, sensor)
        for i, frame in sim.frames(workers):
            t = int(plan.t_ns[i])
            values = dict(t_host_ns=t, t_device_ns=int(device_time(t)), frame_number=i + 1, color=frame.color,
                          depth=frame.depth_raw, angle_deg=float(plan.reported_deg[i]), stop_index=int(plan.stop_index[i]))
            if ir_shape is not None:
                values["ir"] = frame.ir
            cam.append(**values)
            labels.append(t_host_ns=t, frame_number=i + 1, label=frame.labels, plant=frame.plants)
        if rig.imu and sensor.name == "d435i":
            cam2world = plan.cam2world

            def pose(t: np.ndarray) -> np.ndarray:
                return np.repeat(cam2world[None], len(t), axis=0)

            _add_motion(w, sensor.name, pose, int(plan.t_ns[0]) - 500_000_000, int(plan.t_ns[-1]),
                        np.random.default_rng([rig.seed, 6, sim.plant_index]), rig.noise_scale)


def _site_transform() -> np.ndarray:
    """row2site: the total station's local site frame (easting, northing, elevation) vs the row frame:
    the row runs east (+x = easting); the site origin is far away as on a real local grid."""
    m = np.eye(4)
    m[:3, 3] = [1000.0, 2000.0, 300.0]
    return m


def write_row_session(sim: RowSim, store_path: Path, *, workers: int = 2) -> None:
    """Write a simulated row session (continuous; one pass or there and back): camera, total
    station, VN-100, camera IMU."""
    SessionWriter = _session_writer()
    spec, rig, plan, sensor = sim.spec, sim.spec.rig, sim.plan, sim.sensor
    ids = [p.id for p in spec.plants]
    pp = plan.params
    site = _site_transform()
    # lever arms and boresight as the rig's config states them (the depth camera's mount)
    platform = {"prism_lever_m": list(pp.prism_lever_m), "cam2platform": _mat(plan.cam2platform), "site_axes": "ENU"}
    config = {"sim": spec.to_dict(), "session": {"kind": "row", "plants": ids}, "platform": platform}
    truth = {
        "frames": "cam2row: depth camera pose in the row frame (ground z = 0, row along +x)",
        "cam2row": [_mat(m) for m in plan.cam2row],
        "cam2platform": _mat(plan.cam2platform),
        "plant2row": {pid: _mat(m) for pid, m in zip(ids, plan.plant2row, strict=True)},
        "prism_lever_m": list(pp.prism_lever_m), "imu_lever_m": list(pp.imu_lever_m),
        "row2site": _mat(site), "speed_m_s": rig.speed_m_s, "passes": rig.passes,
    }
    with SessionWriter(store_path, kind="continuous", metadata=_metadata(spec, "", plants=ids), config=config,
                       session_id=_session_id(spec, "row"), fsync=False) as w:
        cal = sensor.calibration
        ir_shape = sensor.depth_shape if cal.ir is not None else None
        cam = w.add_camera(sensor.name, color_shape=sensor.color_shape, depth_shape=sensor.depth_shape, ir_shape=ir_shape,
                           calibration=cal.to_dict(), info=sensor.info.to_dict(), color_codec=rig.color_codec,
                           attrs={"sim_truth": truth, "fps": rig.fps})
        t0, t1 = int(plan.t_ns[0]), int(plan.t_ns[-1])
        rng = np.random.default_rng([rig.seed, 7])
        # total station: prism position at 20 Hz in the site frame, mm noise
        tts = np.arange(t0, t1 + 1, int(1e9 / pp.total_station_hz), dtype=np.int64)
        prism = plan.platform2row(tts) @ np.array([*pp.prism_lever_m, 1.0])
        site_xyz = (prism @ site.T)[:, :3] + rng.normal(0, pp.total_station_sigma_m, (len(tts), 3)) * rig.noise_scale
        ts = w.add_stream("totalstation", {"t_device_ns": ("i8", ()), "northing_m": ("f8", ()), "easting_m": ("f8", ()),
                                           "elevation_m": ("f8", ())},
                          attrs={"device": "Trimble SPS930 (simulated)", "target": "MT900 prism", "rate_hz": pp.total_station_hz})
        ts.extend(t_host_ns=tts, t_device_ns=device_time(tts), northing_m=site_xyz[:, 1], easting_m=site_xyz[:, 0],
                  elevation_m=site_xyz[:, 2])
        # VN-100 attitude (yaw, pitch, roll of the platform) + body accel / rates
        rate = rig.imu_rate_hz
        ti = np.arange(t0, t1 + 1, int(1e9 / rate), dtype=np.int64)
        yaw, pitch, roll = plan.attitude(ti)
        att_sd = np.radians([0.5, 0.1, 0.1]) * rig.noise_scale

        def imu_pose(t: np.ndarray) -> np.ndarray:
            m = plan.platform2row(t)
            m[:, :3, 3] += m[:, :3, :3] @ np.asarray(pp.imu_lever_m)
            return m

        acc = simulate_imu(imu_pose, ti, rate, "accel", rng, rig.noise_scale)
        gyr = simulate_imu(imu_pose, ti, rate, "gyro", rng, rig.noise_scale)
        vn = w.add_stream("imu/vn100", {"t_device_ns": ("i8", ()), "yaw_deg": ("f8", ()), "pitch_deg": ("f8", ()),
                                        "roll_deg": ("f8", ()), "accel_m_s2": ("f8", (3,)), "gyro_rad_s": ("f8", (3,))},
                          attrs={"device": "VectorNav VN-100 (simulated)", "rate_hz": rate,
                                 "frame": "platform body axes x forward, y left, z up; yaw about z from the row's +x"})
        vn.extend(t_host_ns=ti, t_device_ns=device_time(ti),
                  yaw_deg=np.degrees(yaw + rng.normal(0, att_sd[0], len(ti))),
                  pitch_deg=np.degrees(pitch + rng.normal(0, att_sd[1], len(ti))),
                  roll_deg=np.degrees(roll + rng.normal(0, att_sd[2], len(ti))), accel_m_s2=acc, gyro_rad_s=gyr)
        what = "row pass" if rig.passes == 1 else "row there and back (2 passes)"
        w.event("session", f"simulated {what} over {len(ids)} plants", plants=ids, frames=len(plan.t_ns), passes=rig.passes)
        labels = _add_labels(w, sensor)
        for i, frame in sim.frames(workers):
            t = int(plan.t_ns[i])
            values = dict(t_host_ns=t, t_device_ns=int(device_time(t)), frame_number=i + 1, color=frame.color, depth=frame.depth_raw)
            if ir_shape is not None:
                values["ir"] = frame.ir
            cam.append(**values)
            labels.append(t_host_ns=t, frame_number=i + 1, label=frame.labels, plant=frame.plants)
        if rig.imu and sensor.name == "d435i":
            def cam_pose(t: np.ndarray) -> np.ndarray:
                return plan.platform2row(t) @ plan.cam2platform

            _add_motion(w, sensor.name, cam_pose, t0, t1, np.random.default_rng([rig.seed, 8]), rig.noise_scale)


def _check_free(paths: list[Path]) -> None:
    for p in paths:
        if p.exists():
            msg = f"{p} exists; the simulator never overwrites — choose another --out or remove it"
            raise SimError(msg)


def write_session_store(spec: SimSpec, out_dir: str | Path, *, workers: int = 2) -> list[Path]:
    """Simulate ``spec`` and write its session store(s), truth files and ``manifest.json``.

    Returns the store paths. Refuses to overwrite anything (nothing is written then).
    """
    out = Path(out_dir)
    rig = spec.rig
    plant_dirs = [out / p.id for p in spec.plants]
    stores = [d / "session.zarr" for d in plant_dirs] if rig.kind != "row" else [out / "row" / "session.zarr"]
    _check_free([out / "manifest.json", *plant_dirs, *stores])
    # build every plant and scene first: a spec that fails there (an unreachable height_m) writes nothing
    sims_t = [simulate_turntable(spec, i) for i in range(len(spec.plants))] if rig.kind != "row" else []
    sim_r = simulate_row(spec) if rig.kind == "row" else None
    out.mkdir(parents=True, exist_ok=True)
    truths: dict[str, Any] = {}
    for i, sim in enumerate(sims_t):
        pspec = spec.plants[i]
        tr = write_truth(sim.model, plant_dirs[i], {
            "plant2turntable": _mat(sim.plan.plant2turntable),
            "turntable2world_at_angle": "Rz(true_angle_deg) about the turntable z axis",
            "cam2world": _mat(sim.plan.cam2world),
            "board2turntable": _mat(board2turntable(sim.plate)),
        }, session_id=_session_id(spec, pspec.id))
        truths[pspec.id] = {k: tr[k] for k in ("height_m", "leaf_count", "total_leaf_area_m2")}
        write_turntable_session(sim, stores[i], workers=workers)
    if sim_r is not None:
        for i, (pspec, model) in enumerate(zip(spec.plants, sim_r.models, strict=True)):
            tr = write_truth(model, plant_dirs[i], {"plant2row": _mat(sim_r.plan.plant2row[i])}, session_id=_session_id(spec, "row"))
            truths[pspec.id] = {k: tr[k] for k in ("height_m", "leaf_count", "total_leaf_area_m2")}
        stores[0].parent.mkdir(parents=True, exist_ok=True)
        write_row_session(sim_r, stores[0], workers=workers)
    manifest = {"spec": spec.to_dict(), "stores": [str(s.relative_to(out)) for s in stores],
                "plants": {p.id: {"truth": f"{p.id}/truth.json", "mesh": f"{p.id}/truth.ply", **truths[p.id]} for p in spec.plants}}
    with open(out / "manifest.json", "x") as f:
        json.dump(manifest, f, indent=1)
    return stores
