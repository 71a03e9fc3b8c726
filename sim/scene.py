"""Scenes around the plants: pot, soil, turntable plate with a ChArUco board, table / floor, field row.

A :class:`Scene` merges every mesh into one triangle soup in the rig frame (turntable frame:
origin on the rotation axis at the plate's top surface, z up along the axis; row frame: ground
at z = 0, x along the row) so one ``open3d.t.geometry.RaycastingScene`` renders it and a hit's
``primitive_id`` indexes the per-triangle label, material and infrared reflectance directly.

The plate's ChArUco pattern (OpenCV ``cv2.aruco.CharucoBoard``) is not tessellated: colour at a
plate hit is looked up analytically in the board image (``material == MAT_CHARUCO``), so the
markers are sharp at any resolution. Board frame (OpenCV's object points: x right, y down, z into
the board) maps to the turntable frame by ``board2turntable`` (docs/sim.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from phenorig.sim.plants._mesh import LABEL_SCENE, MeshParts, grid_triangles, tube
from phenorig.sim.plants.model import PlantModel

MAT_DEFAULT = 0
MAT_CHARUCO = 1


@dataclass(frozen=True)
class PotParams:
    """A black plastic pot; soil ``soil_drop_m`` below the rim (seed 000 used 32 x 26 cm pots; ours are seedling pots)."""

    height_m: float = 0.18
    top_radius_m: float = 0.10
    bottom_radius_m: float = 0.08
    soil_drop_m: float = 0.02
    rim_m: float = 0.006

    @property
    def soil_z(self) -> float:
        """Soil surface height above the pot bottom."""
        return self.height_m - self.soil_drop_m


@dataclass(frozen=True)
class PlateParams:
    """Turntable plate with a ChArUco board (DICT_4X4_50, 8 x 8 squares of 50 mm, 37 mm markers)."""

    radius_m: float = 0.30
    squares: int = 8
    square_m: float = 0.05
    marker_m: float = 0.037
    dictionary: str = "DICT_4X4_50"
    px_per_m: int = 4000
    table_z_m: float = -0.08

    @property
    def board_m(self) -> float:
        return self.squares * self.square_m


def charuco_board(p: PlateParams) -> Any:
    import cv2

    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, p.dictionary))
    return cv2.aruco.CharucoBoard((p.squares, p.squares), p.square_m, p.marker_m, d)


def board2turntable(p: PlateParams) -> np.ndarray:
    """4x4 transform from the ChArUco board frame (OpenCV object points) to the turntable frame."""
    half = p.board_m / 2
    m = np.eye(4)
    m[:3, :3] = np.diag([1.0, -1.0, -1.0])
    m[:3, 3] = [-half, half, 0.0]
    return m


@dataclass
class Scene:
    """Merged triangles of everything visible, in the rig frame."""

    vertices: np.ndarray
    triangles: np.ndarray
    colors: np.ndarray  # per vertex, [0, 1]
    labels: np.ndarray  # per triangle organ label (0 scene)
    plant_index: np.ndarray  # per triangle: index of the plant in the spec, -1 scene
    material: np.ndarray  # per triangle MAT_*
    reflectance: np.ndarray  # per triangle near-infrared reflectance (Kinect amplitude)
    plate: PlateParams | None = None
    board_image: np.ndarray | None = None  # uint8, board pixels (row 0 = board y 0)
    background_rgb: tuple[float, float, float] = (0.82, 0.83, 0.85)
    extra: dict[str, Any] = field(default_factory=dict)

    @cached_property
    def corner_colors(self) -> np.ndarray:
        """(M, 3, 3) float32 colours of each triangle's corners (one gather per pixel when shading)."""
        return self.colors.astype(np.float32)[self.triangles]

    @cached_property
    def raycasting(self) -> Any:
        import open3d as o3d

        s = o3d.t.geometry.RaycastingScene()
        s.add_triangles(o3d.core.Tensor(self.vertices.astype(np.float32)), o3d.core.Tensor(self.triangles.astype(np.uint32)))
        return s

    def prepare(self) -> Scene:
        """Build the ray caster and lookup tables now (before render threads share the scene)."""
        _ = self.raycasting, self.corner_colors
        return self

    def charuco_rgb(self, xy: np.ndarray) -> np.ndarray:
        """Albedo of plate points ``xy`` (turntable frame): board squares / markers, grey outside."""
        out = np.full((len(xy), 3), 0.55)
        if self.plate is None or self.board_image is None:
            return out
        p = self.plate
        half = p.board_m / 2
        col = np.floor((xy[:, 0] + half) * p.px_per_m).astype(np.int64)
        row = np.floor((half - xy[:, 1]) * p.px_per_m).astype(np.int64)
        n = self.board_image.shape[0]
        inside = (col >= 0) & (col < n) & (row >= 0) & (row < n)
        val = self.board_image[row[inside], col[inside]].astype(float) / 255.0
        out[inside] = (0.06 + 0.86 * val)[:, None]
        return out


class _Builder:
    def __init__(self) -> None:
        self.parts = MeshParts()
        self.plant_index: list[np.ndarray] = []
        self.material: list[np.ndarray] = []
        self.refl: list[np.ndarray] = []

    def add(self, v: np.ndarray, t: np.ndarray, c: Any, *, label: int = LABEL_SCENE, plant: int = -1,
            material: int = MAT_DEFAULT, reflectance: float | np.ndarray = 0.3) -> None:
        self.parts.add(v, t, c, label)
        self.plant_index.append(np.full(len(t), plant, np.int32))
        self.material.append(np.full(len(t), material, np.int32))
        self.refl.append(np.broadcast_to(np.asarray(reflectance, np.float32), (len(t),)).copy())

    def add_plant(self, model: PlantModel, plant2rig: np.ndarray, plant: int) -> None:
        v = model.vertices @ plant2rig[:3, :3].T + plant2rig[:3, 3]
        self.parts.vertices.append(v)
        self.parts.triangles.append(model.triangles.astype(np.int64) + self.parts.n_vertices)
        self.parts.colors.append(model.colors)
        self.parts.labels.append(model.labels)
        self.parts.n_vertices += len(v)
        self.parts.n_triangles += len(model.triangles)
        n = len(model.triangles)
        self.plant_index.append(np.full(n, plant, np.int32))
        self.material.append(np.full(n, MAT_DEFAULT, np.int32))
        self.refl.append(np.full(n, 0.5, np.float32))  # leaves reflect strongly in the NIR

    def scene(self, **kw: Any) -> Scene:
        v, t, c, lab = self.parts.arrays()
        return Scene(v, t, c, lab, np.concatenate(self.plant_index), np.concatenate(self.material),
                     np.concatenate(self.refl), **kw)


def _disc(radius: float, z: float, n_r: int, n_a: int, bump: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    r = np.linspace(0, radius, n_r)
    a = np.linspace(0, 2 * np.pi, n_a, endpoint=False)
    rr, aa = np.meshgrid(r[1:], a, indexing="ij")
    v = np.vstack([[0.0, 0.0, z], np.stack([rr * np.cos(aa), rr * np.sin(aa), np.full(rr.shape, z)], -1).reshape(-1, 3)])
    if bump is not None:
        v[:, 2] += bump(v[:, 0], v[:, 1])
    rings = grid_triangles(n_r - 1, n_a, wrap_cols=True) + 1
    j = np.arange(n_a)
    fan = np.stack([np.zeros(n_a, int), 1 + j, 1 + (j + 1) % n_a], -1)
    return v, np.vstack([fan, rings])


def _soil_bumps(rng: np.random.Generator, amp: float, scale: float):
    k = rng.normal(0, 1 / scale, (6, 2))
    ph = rng.uniform(0, 2 * np.pi, 6)

    def f(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return amp / np.sqrt(6) * np.sum(np.sin(np.outer(x, k[:, 0]) + np.outer(y, k[:, 1]) + ph), axis=1)

    return f


def _soil_colors(n: int, rng: np.random.Generator) -> np.ndarray:
    base = np.array([0.36, 0.25, 0.16])
    return np.clip(base * rng.uniform(0.7, 1.25, (n, 1)) + rng.normal(0, 0.015, (n, 3)), 0, 1)


def _flip(t: np.ndarray) -> np.ndarray:
    return t[:, ::-1]


def turntable_scene(model: PlantModel, plant2turntable: np.ndarray, rng: np.random.Generator,
                    pot: PotParams = PotParams(), plate: PlateParams = PlateParams()) -> Scene:
    """One potted plant on the turntable plate, on a table. ``plant2turntable`` places the plant
    frame (soil surface z = 0) in the turntable frame; its translation z must be ``pot.soil_z``."""
    import cv2

    b = _Builder()
    b.add_plant(model, plant2turntable, 0)
    cx, cy = plant2turntable[0, 3], plant2turntable[1, 3]
    c = np.array([cx, cy, 0.0])
    # soil surface, slightly rough around z = soil_z (mean exactly soil_z)
    r_soil = pot.top_radius_m - (pot.top_radius_m - pot.bottom_radius_m) * pot.soil_drop_m / pot.height_m - 0.002
    sv, st = _disc(r_soil, pot.soil_z, 24, 96, _soil_bumps(rng, 0.0008, 0.02))
    b.add(sv + c, st, _soil_colors(len(sv), rng), reflectance=0.25)
    # pot: outer wall, rim, inner wall down to the soil
    z = np.linspace(0, pot.height_m, 12)
    r_out = pot.bottom_radius_m + (pot.top_radius_m - pot.bottom_radius_m) * z / pot.height_m
    ov, ot = tube(np.stack([0 * z, 0 * z, z], -1), r_out, 96, cap_top=False)
    pot_col = np.array([0.1, 0.1, 0.11])
    b.add(ov + c, ot, pot_col, reflectance=0.08)
    zi = np.linspace(pot.soil_z - 0.004, pot.height_m, 4)
    r_in = pot.bottom_radius_m + (pot.top_radius_m - pot.bottom_radius_m) * zi / pot.height_m - pot.rim_m
    iv, it = tube(np.stack([0 * zi, 0 * zi, zi], -1), r_in, 96, cap_top=False)
    b.add(iv + c, _flip(it), pot_col, reflectance=0.08)
    a = np.linspace(0, 2 * np.pi, 96, endpoint=False)
    rim = np.vstack([np.stack([r * np.cos(a), r * np.sin(a), np.full(96, pot.height_m)], -1) for r in (pot.top_radius_m - pot.rim_m, pot.top_radius_m)])
    b.add(rim + c, grid_triangles(2, 96, wrap_cols=True), np.array([0.16, 0.16, 0.17]), reflectance=0.08)
    # plate (ChArUco albedo looked up per hit), its edge, the turntable body and the table
    pv, pt = _disc(plate.radius_m, 0.0, 8, 128)
    b.add(pv, pt, np.array([0.55, 0.55, 0.55]), material=MAT_CHARUCO, reflectance=0.6)
    ze = np.array([-0.012, 0.0])
    ev, et = tube(np.stack([0 * ze, 0 * ze, ze], -1), np.full(2, plate.radius_m), 128, cap_top=False)
    b.add(ev, et, np.array([0.3, 0.3, 0.32]), reflectance=0.3)
    zb = np.array([plate.table_z_m, -0.012])
    bv, bt = tube(np.stack([0 * zb, 0 * zb, zb], -1), np.full(2, 0.16), 64, cap_top=False)
    b.add(bv, bt, np.array([0.2, 0.2, 0.22]), reflectance=0.2)
    g = np.linspace(-1.5, 1.5, 31)
    gx, gy = np.meshgrid(g, g)
    tv = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, plate.table_z_m)], -1)
    b.add(tv, grid_triangles(31, 31), np.array([0.62, 0.58, 0.52]), reflectance=0.4)
    board = charuco_board(plate)
    n_px = int(round(plate.board_m * plate.px_per_m))
    img = board.generateImage((n_px, n_px), marginSize=0, borderBits=1)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    return b.scene(plate=plate, board_image=img, extra={"pot": pot})


def row_scene(models: list[PlantModel], plant2row: list[np.ndarray], rng: np.random.Generator,
              length_m: float) -> Scene:
    """Plants standing in one row on field soil (ground z = 0, row along +x from x = 0)."""
    b = _Builder()
    for i, (m, tf) in enumerate(zip(models, plant2row, strict=True)):
        b.add_plant(m, tf, i)
    # field soil: 1 cm cells near the row, 2.5 m to either side and 1.5 m beyond its ends
    xs = np.arange(-1.5, length_m + 1.5 + 1e-9, 0.01)
    ys = np.concatenate([np.arange(-2.5, -0.6, 0.02), np.arange(-0.6, 0.6, 0.01), np.arange(0.6, 2.5 + 1e-9, 0.02)])
    nx, ny = len(xs), len(ys)
    gx, gy = np.meshgrid(xs, ys)
    bump = _soil_bumps(rng, 0.002, 0.05)
    gv = np.stack([gx.ravel(), gy.ravel(), bump(gx.ravel(), gy.ravel())], -1)
    # lower the ground a little around each plant so the soil never covers a stem base
    for tf in plant2row:
        d = np.hypot(gv[:, 0] - tf[0, 3], gv[:, 1] - tf[1, 3])
        gv[:, 2] = np.where(d < 0.03, np.minimum(gv[:, 2], 0.0), gv[:, 2])
    b.add(gv, grid_triangles(ny, nx), _soil_colors(len(gv), rng), reflectance=0.25)
    return b.scene(background_rgb=(0.55, 0.62, 0.75))
