"""Free-space consistency of the points the outlier filters drop (space carving).

The statistical and radius filters (seeds 003 / 004) judge a point by how many others lie near it.
On a moving platform a surface that one or two frames saw through a gap in the canopy above it
(a seedling's lowest leaf under its neighbour's) is as sparse as noise: a D435i frame 1.1 m up
samples a blade every ~3 mm, 7-8 points in the radius filter's 5 mm, under its 12. What tells such
a surface from noise is what the other frames saw along their rays through it (Kutulakos & Seitz
2000, space carving): a flying pixel between a leaf edge and the ground lies where the other frames
looked straight through to the ground behind it, while a surface hidden from them lies behind what
they saw, and a real one seen again lies at their depth. A dropped point whose position no frame
saw through (within the depth noise, ``tolerance_rel`` of the range) goes back into the cloud,
provided ``min_neighbours`` others of the cloud or of the returned points lie within the radius
filter's radius (a frame's own patch, not a lone pixel).

Each frame's depth is looked up from its own cloud, rasterised into its colour camera at the depth
sampling's footprint (``cell_px`` colour pixels; deproject's stride): the nearest depth per cell, and
a point is "seen through" in a frame only when every cell within ``window`` cells of it saw farther
(an edge pixel of a leaf need not fall on the leaf in another frame's grid).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import minimum_filter
from scipy.spatial import cKDTree

from phenorig.analysis.deproject import StreamIntrinsics, project


@dataclass(frozen=True)
class FreeSpaceParams:
    tolerance_rel: float = 0.02  # depth noise band, fraction of the range (D435i at 1 m: ~1 %)
    tolerance_m: float = 0.005  # ... at least this
    window: int = 1  # cells either side whose depth must all lie behind the point
    max_violations: int = 0  # frames allowed to have seen through a returned point
    min_neighbours: int = 4  # within the radius filter's radius, among the kept and returned points
    # passes it applies to: "top_down" (segment.row.top_down_view: seed 003's mount) or "all"
    views: str = "top_down"

    def __post_init__(self) -> None:
        if self.views not in ("top_down", "all"):
            msg = f"FreeSpaceParams.views {self.views!r} is not one of top_down, all"
            raise ValueError(msg)


class DepthBuffers:
    """Each frame's nearest observed depth per ``cell_px`` cell of its colour image."""

    def __init__(self, clouds_cam: list[np.ndarray], intr: StreamIntrinsics, cell_px: float, window: int = 1) -> None:
        self.intr = intr
        self.cell = max(float(cell_px), 1.0)
        self.shape = (int(np.ceil(intr.height / self.cell)), int(np.ceil(intr.width / self.cell)))
        self.near: list[np.ndarray] = []  # nearest depth per cell (inf: nothing seen)
        self.win: list[np.ndarray] = []  # nearest depth within the window
        for pts in clouds_cam:
            zb = np.full(self.shape, np.inf, dtype=np.float32)
            if len(pts):
                r, c, ok = self._cells(pts)
                np.minimum.at(zb, (r[ok], c[ok]), pts[ok, 2].astype(np.float32))
            self.near.append(zb)
            self.win.append(minimum_filter(zb, size=2 * window + 1, mode="constant", cval=np.inf))

    def _cells(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        u, v = project(self.intr, pts)
        ok = np.isfinite(u) & np.isfinite(v) & (pts[:, 2] > 0)
        r = np.floor(np.where(ok, v, -1) / self.cell).astype(np.int64)
        c = np.floor(np.where(ok, u, -1) / self.cell).astype(np.int64)
        ok &= (r >= 0) & (r < self.shape[0]) & (c >= 0) & (c < self.shape[1])
        return r, c, ok

    def votes(self, world: np.ndarray, world2cam: list[np.ndarray], params: FreeSpaceParams) -> tuple[np.ndarray, np.ndarray]:
        """Per point: how many frames saw through it, and how many saw it (within the tolerance)."""
        through = np.zeros(len(world), dtype=np.int32)
        seen = np.zeros(len(world), dtype=np.int32)
        for zb, zw, T in zip(self.near, self.win, world2cam, strict=True):
            cam = world @ T[:3, :3].T + T[:3, 3]
            r, c, ok = self._cells(cam)
            if not ok.any():
                continue
            z = cam[ok, 2]
            tol = np.maximum(params.tolerance_m, params.tolerance_rel * z)
            w = zw[r[ok], c[ok]]
            n = zb[r[ok], c[ok]]
            through[np.flatnonzero(ok)[np.isfinite(w) & (w > z + tol)]] += 1
            seen[np.flatnonzero(ok)[np.isfinite(n) & (np.abs(n - z) <= tol)]] += 1
        return through, seen


def restore_unseen_through(kept: np.ndarray, dropped: np.ndarray, buffers: DepthBuffers, world2cam: list[np.ndarray],
                           radius_m: float, params: FreeSpaceParams = FreeSpaceParams()) -> np.ndarray:
    """Boolean mask over ``dropped`` (world points the outlier filters removed): the ones to put back
    (module doc). ``kept`` are the points the filters kept."""
    if not len(dropped):
        return np.zeros(0, dtype=bool)
    through, _ = buffers.votes(dropped, world2cam, params)
    ok = through <= params.max_violations
    if not ok.any():
        return ok
    pool = np.vstack([kept, dropped[ok]]) if len(kept) else dropped[ok]
    counts = cKDTree(pool).query_ball_point(dropped[ok], radius_m, return_length=True) - 1
    out = np.zeros(len(dropped), dtype=bool)
    out[np.flatnonzero(ok)[counts >= params.min_neighbours]] = True
    return out
