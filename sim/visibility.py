"""How much of each leaf a simulated session's camera could see at all, and how much of it its depth
frames recorded: the occlusion and sensor ceilings of the leaf traits, printed by
``bench/accuracy.py`` beside the row groups' figures (docs/sim.md).

Why: under a row's top-down or oblique camera the upper leaves hide parts of the lower ones from
every frame of the pass. No analysis can measure a blade it never saw, so the share of the true
leaf area that was visible bounds what a cloud-based estimate can reach (it does not bound a method
that models the hidden part, e.g. from a leaf's length and width, seed 004 eq. 1 ``0.75 L W``).

Method: every blade is sampled area-uniformly (``samples_per_cm2``). A sample is *seen* in a frame
when it lies inside the depth camera's image and its working range and the segment from it to the
camera centre crosses no triangle of the scene (``open3d.t.geometry.RaycastingScene.test_occlusions``,
the same triangles the sensor models render); for a stereo camera (the D435i) from its right
imager too, since a point only one imager sees has no disparity (its stereo shadow). A sample seen
in any frame counts as seen. This is geometric visibility only: it is an upper bound on what the
sensor records, which also loses grazing blades, depth-edge bands and sub-pixel slivers; with the
session store, :func:`recorded` counts those too (a sample whose depth pixel is valid and carries
the simulator's label of its own leaf) and how many frames recorded each sample.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from phenorig.sim.errors import SpecError
from phenorig.sim.plants._mesh import sample_triangles, triangle_areas
from phenorig.sim.plants.model import PlantModel


@dataclass(frozen=True)
class VisibilityParams:
    samples_per_cm2: float = 50.0  # blade samples per cm^2 of one-sided area
    frame_step: int = 3  # every k-th frame of the session (consecutive frames see nearly the same)
    offset_m: float = 0.0005  # a sample's occlusion ray starts this far towards the camera (its own triangle)
    seed: int = 0


@dataclass(frozen=True)
class LeafVisibility:
    leaf_index: int
    area_m2: float
    seen_fraction: float  # share of the blade's one-sided area seen in at least one frame
    # share the sensor recorded: in at least one frame its pixel holds valid depth and the sim's label
    # of this leaf (:func:`recorded`); None without the session store
    recorded_fraction: float | None = None
    recorded_frames: float | None = None  # median number of frames (of those looked at) that recorded a sample
    recorded_pixels: int | None = None  # valid depth pixels labelled this leaf, over the frames looked at (:func:`recorded`)


@dataclass(frozen=True)
class PlantVisibility:
    plant_id: str
    leaves: tuple[LeafVisibility, ...]

    @property
    def total_leaf_area_m2(self) -> float:
        return float(sum(lf.area_m2 for lf in self.leaves))

    @property
    def seen_leaf_area_m2(self) -> float:
        return float(sum(lf.area_m2 * lf.seen_fraction for lf in self.leaves))

    @property
    def recorded_leaf_area_m2(self) -> float | None:
        if any(lf.recorded_fraction is None for lf in self.leaves):
            return None
        return float(sum(lf.area_m2 * lf.recorded_fraction for lf in self.leaves))  # type: ignore[operator]

    def to_dict(self) -> dict[str, Any]:
        return {"plant_id": self.plant_id, "total_leaf_area_m2": self.total_leaf_area_m2, "seen_leaf_area_m2": self.seen_leaf_area_m2,
                "recorded_leaf_area_m2": self.recorded_leaf_area_m2,
                "leaves": [{"leaf_index": lf.leaf_index, "area_m2": lf.area_m2, "seen_fraction": lf.seen_fraction,
                            "recorded_fraction": lf.recorded_fraction, "recorded_frames": lf.recorded_frames,
                            "recorded_pixels": lf.recorded_pixels} for lf in self.leaves]}


def blade_samples(model: PlantModel, samples_per_cm2: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Area-uniform samples of every blade (plant frame): (points (N, 3), leaf index (N,), the blades' areas (L,))."""
    v, t = model.vertices, model.triangles
    pts, idx, areas = [], [], []
    for leaf in model.leaves:
        bt = t[leaf.blade]
        total = float(triangle_areas(v, bt).sum())
        areas.append(total)
        n = max(int(round(total * 1e4 * samples_per_cm2)), 20)
        pts.append(sample_triangles(v, bt, n, rng)[0])
        idx.append(np.full(n, leaf.leaf_index))
    return np.vstack(pts), np.concatenate(idx), np.asarray(areas)


@dataclass(frozen=True)
class PlacedSamples:
    """The blade samples of every plant of a scene (:func:`place_samples`), rig frame."""

    points: np.ndarray  # (N, 3)
    plant: np.ndarray  # (N,) index of the plant in the models list
    leaf: np.ndarray  # (N,) leaf_index
    areas: list[np.ndarray]  # per plant, its blades' one-sided areas (one per leaf, the models' order)

    def per_leaf(self, models: list[PlantModel], value: Any) -> list[list[Any]]:
        """``value(mask)`` over each plant's leaves' samples (``mask`` selects them), per plant."""
        return [[value((self.plant == k) & (self.leaf == lf.leaf_index)) for lf in m.leaves] for k, m in enumerate(models)]


def place_samples(models: list[PlantModel], plant2rig: list[np.ndarray], params: VisibilityParams = VisibilityParams()) -> PlacedSamples:
    """:func:`blade_samples` of every plant (one generator, ``params.seed``), placed in the rig frame by ``plant2rig``."""
    if len(models) != len(plant2rig):
        msg = f"visibility: {len(models)} plant models but {len(plant2rig)} placements; pass one plant2rig per model"
        raise SpecError(msg)
    rng = np.random.default_rng(params.seed)
    samples = [blade_samples(m, params.samples_per_cm2, rng) for m in models]
    return PlacedSamples(np.vstack([sm[0] @ T[:3, :3].T + T[:3, 3] for sm, T in zip(samples, plant2rig, strict=True)]),
                         np.concatenate([np.full(len(sm[0]), k) for k, sm in enumerate(samples)]),
                         np.concatenate([sm[1] for sm in samples]), [sm[2] for sm in samples])


def _in_camera(points: np.ndarray, depth2rig: np.ndarray) -> np.ndarray:
    """Rig-frame ``points`` in the frame of a camera at ``depth2rig`` (4x4)."""
    rig2cam = np.linalg.inv(depth2rig)
    return points @ rig2cam[:3, :3].T + rig2cam[:3, 3]


def _pixels(pc: np.ndarray, intr: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(column, row, inside) of camera-frame points ``pc`` in the depth image, with its lens
    distortion (the renderer undistorts pixel centres, so the images carry the distortion the
    intrinsics declare)."""
    import cv2

    front = pc[:, 2] > 1e-3
    uv = np.full((len(pc), 2), -1.0)
    coeffs = np.asarray(intr.coeffs, float) if intr.model != "none" and any(intr.coeffs) else np.zeros(5)
    k = np.asarray(intr.matrix, float)
    if front.any() and np.any(coeffs):
        # the distortion polynomial folds points far outside the field of view back into the image
        # (1 + k1 r^2 + k2 r^4 turns negative for k2 < 0) and overflows for grazing ones: only points
        # within the image corners' undistorted radius, plus a tenth, are projected
        corners = np.array([[0.0, 0.0], [intr.width, 0.0], [0.0, intr.height], [intr.width, intr.height]])
        und = cv2.undistortPoints(corners.reshape(-1, 1, 2), k, coeffs).reshape(-1, 2)
        r_lim = 1.1 * float(np.max(np.hypot(und[:, 0], und[:, 1])))
        z = np.where(front, pc[:, 2], 1.0)
        front &= np.hypot(pc[:, 0] / z, pc[:, 1] / z) <= r_lim
    if front.any():
        proj, _ = cv2.projectPoints(pc[front].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), k, coeffs)
        uv[front] = proj.reshape(-1, 2)
    u, v = np.floor(uv[:, 0] + 0.5).astype(np.int64), np.floor(uv[:, 1] + 0.5).astype(np.int64)
    inside = front & (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
    return u, v, inside


def seen_from(raycasting: Any, points: np.ndarray, depth2rig: np.ndarray, intr: Any, z_range: tuple[float, float],
              offset_m: float) -> np.ndarray:
    """(N,) bool: which rig-frame ``points`` a depth camera at ``depth2rig`` (4x4) sees: inside its
    image (``intr``) and ``z_range``, with nothing of the scene between them and its centre."""
    import open3d as o3d

    pc = _in_camera(points, depth2rig)
    cand = _pixels(pc, intr)[2] & (pc[:, 2] >= z_range[0]) & (pc[:, 2] <= z_range[1])
    out = np.zeros(len(points), dtype=bool)
    if not cand.any():
        return out
    p = points[cand]
    d = depth2rig[:3, 3][None, :] - p
    dist = np.linalg.norm(d, axis=1, keepdims=True)
    rays = np.hstack([p + d / dist * offset_m, d]).astype(np.float32)
    # the direction spans the whole way to the camera: t in (0, 1) is between the sample and the lens
    blocked = raycasting.test_occlusions(o3d.core.Tensor(rays), tnear=0.0, tfar=1.0).numpy().astype(bool)
    out[np.flatnonzero(cand)[~blocked]] = True
    return out


def recorded(frames: Any, models: list[PlantModel], plant2rig: list[np.ndarray], depth2rig: np.ndarray, intr: Any,
             params: VisibilityParams = VisibilityParams(), samples: PlacedSamples | None = None) -> list[list[tuple[float, float, int]]]:
    """Per plant, per leaf: (the share of the blade the sensor *recorded*: in at least one frame the
    sample's depth pixel is valid and the simulator's label says this plant's leaf; the median
    number of frames that recorded a sample: a blade recorded once is a sparse, noisy sheet in the
    fused cloud, one recorded in 20 frames a dense one; the valid depth pixels that carry the
    leaf's label, summed over the frames: how many points the pass gave the analysis to find it
    with, before any filter). ``frames`` yields ``(frame index, depth (H, W), label (H, W), plant
    (H, W))`` (a store's ``cameras/<name>`` depth and ``sim/<name>_labels``); ``depth2rig`` holds
    every frame's pose; ``samples``: :func:`place_samples`' (computed here when None)."""
    sm = samples if samples is not None else place_samples(models, plant2rig, params)
    label_of = sm.leaf + 1  # the sim's labels: leaf_index + 1
    got = np.zeros(len(sm.points), dtype=np.int64)
    pixels: dict[tuple[int, int], int] = {}
    for i, depth, label, plant in frames:
        u, v, inside = _pixels(_in_camera(sm.points, depth2rig[i]), intr)
        t, u, v = np.flatnonzero(inside), u[inside], v[inside]
        ok = (depth[v, u] > 0) & (label[v, u] == label_of[t]) & (plant[v, u] == sm.plant[t])
        got[t[ok]] += 1
        px = (np.asarray(depth) > 0) & (np.asarray(label) >= 2)  # labels >= 2: the leaves (docs/sim.md)
        keys, n = np.unique(np.asarray(plant)[px].astype(np.int64) * 1000 + np.asarray(label)[px], return_counts=True)
        for key, c in zip(keys.tolist(), n.tolist(), strict=True):
            pixels[(key // 1000, key % 1000 - 1)] = pixels.get((key // 1000, key % 1000 - 1), 0) + c
    share = sm.per_leaf(models, lambda m: (float((got[m] > 0).mean()), float(np.median(got[m]))))
    return [[(r, f, pixels.get((k, lf.leaf_index), 0)) for (r, f), lf in zip(rs, m.leaves, strict=True)]
            for k, (m, rs) in enumerate(zip(models, share, strict=True))]


def visibility(models: list[PlantModel], plant2rig: list[np.ndarray], raycasting: Any, depth2rig: np.ndarray,
               intr: Any, z_range: tuple[float, float], params: VisibilityParams = VisibilityParams(),
               baseline_m: float = 0.0, samples: PlacedSamples | None = None) -> list[PlantVisibility]:
    """Per plant and leaf, the share of the blade area seen by the depth camera poses ``depth2rig``
    (F, 4, 4) in a scene whose ``raycasting`` holds every plant placed by ``plant2rig``. A stereo
    camera (``baseline_m`` > 0: its right imager that far along the depth frame's +x) measures a
    point only where both imagers see it. ``samples``: :func:`place_samples`' (computed here when None)."""
    sm = samples if samples is not None else place_samples(models, plant2rig, params)
    seen = np.zeros(len(sm.points), dtype=bool)
    for pose in np.asarray(depth2rig)[:: max(int(params.frame_step), 1)]:
        todo = np.flatnonzero(~seen)
        if not len(todo):
            break
        ok = seen_from(raycasting, sm.points[todo], pose, intr, z_range, params.offset_m)
        if baseline_m > 0 and ok.any():
            right = pose.copy()
            right[:3, 3] = pose[:3, 3] + baseline_m * pose[:3, 0]
            ok[ok] = seen_from(raycasting, sm.points[todo[ok]], right, intr, z_range, params.offset_m)
        seen[todo[ok]] = True
    fractions = sm.per_leaf(models, lambda m: float(seen[m].mean()))
    return [PlantVisibility(m.plant_id, tuple(LeafVisibility(lf.leaf_index, float(a), f) for lf, a, f in zip(m.leaves, areas, fr, strict=True)))
            for m, areas, fr in zip(models, sm.areas, fractions, strict=True)]


def row_visibility(spec: Any, params: VisibilityParams = VisibilityParams(), store: str | Path | None = None) -> list[PlantVisibility]:
    """:func:`visibility` of every plant of a row session spec, seen from every ``frame_step``-th
    frame of its pass(es), as the simulator renders them; with the session ``store`` the simulator
    wrote from this spec, also what its depth frames :func:`recorded`."""
    from phenorig.sim.writers import simulate_row

    if spec.rig.kind != "row":
        msg = f"row_visibility needs a row rig spec, got rig kind {spec.rig.kind!r}"
        raise SpecError(msg)
    sim = simulate_row(spec)
    p = sim.sensor.params
    intr = sim.sensor.calibration.depth
    samples = place_samples(sim.models, sim.plan.plant2row, params)
    vis = visibility(sim.models, sim.plan.plant2row, sim.scene.raycasting, sim.plan.cam2row, intr,
                     (p.min_z_m, p.max_z_m), params, baseline_m=float(getattr(p, "baseline_m", 0.0)), samples=samples)
    if store is None:
        return vis
    rec = recorded(_store_frames(store, sim.sensor.name, len(sim.plan.cam2row), params.frame_step), sim.models,
                   sim.plan.plant2row, sim.plan.cam2row, intr, params, samples=samples)
    return [replace(pv, leaves=tuple(replace(lf, recorded_fraction=r, recorded_frames=n, recorded_pixels=px)
                                     for lf, (r, n, px) in zip(pv.leaves, rs, strict=True)))
            for pv, rs in zip(vis, rec, strict=True)]


def _store_frames(store: str | Path, camera: str, n_frames: int, step: int) -> Iterator[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """Every ``step``-th frame of a simulated store: (index, depth, sim label, sim plant index)."""
    from phenorig.store import SessionReader

    r = SessionReader(store)
    cam, lab = r.stream(f"cameras/{camera}"), r.stream(f"sim/{camera}_labels")
    if not (len(cam) == len(lab) == n_frames):
        msg = (f"{store}: {len(cam)} depth frames and {len(lab)} label frames, but the spec plans {n_frames};"
               " pass the spec the simulator wrote this store from (its manifest.json)")
        raise SpecError(msg)
    for i in range(0, n_frames, max(int(step), 1)):
        yield i, cam["depth"][i], lab["label"][i], lab["plant"][i]
