"""RANSAC soil / ground plane and levelling to z-up by Rodrigues' rotation (seed 002 §2.2.2, eq. 1-6).

Output frame of :func:`level_to_plane` (the "plant frame" every later stage uses): right-handed,
metres, z = the plane's upward normal, the plane itself at z = 0, and (when an ``origin`` is given,
e.g. the turntable axis or the stem foot) that point at x = y = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from phenorig.analysis.filters._util import points_of


@dataclass(frozen=True)
class Plane:
    """The plane a x + b y + c z + d = 0 (seed 002 eq. 1) with (a, b, c) a unit normal."""

    a: float
    b: float
    c: float
    d: float

    @property
    def normal(self) -> np.ndarray:
        return np.array([self.a, self.b, self.c])

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (m) of (N, 3) points, positive on the normal's side."""
        return np.asarray(points, float) @ self.normal + self.d

    def flipped(self) -> Plane:
        return Plane(-self.a, -self.b, -self.c, -self.d)

    def transformed(self, T: np.ndarray) -> Plane:
        """The same plane expressed in the frame that the 4x4 rigid ``T`` maps points into."""
        n = T[:3, :3] @ self.normal
        p0 = T[:3, :3] @ (-self.d * self.normal) + T[:3, 3]
        return Plane(float(n[0]), float(n[1]), float(n[2]), float(-n @ p0))

    def to_dict(self) -> dict[str, float]:
        return {"a": self.a, "b": self.b, "c": self.c, "d": self.d}


def rodrigues_rotation(m: np.ndarray, n: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """The 3x3 rotation taking direction ``m`` onto ``n`` (seed 002 eq. 2-5).

    theta = acos(m.n / |m||n|) (eq. 3), axis d = (m x n) / |m x n| (eq. 4),
    R = E cos(theta) + (1 - cos(theta)) d d^T + sin(theta) [d]_x (eq. 5).
    """
    m = np.asarray(m, float) / np.linalg.norm(m)
    n = np.asarray(n, float) / np.linalg.norm(n)
    cos_t = float(np.clip(m @ n, -1.0, 1.0))  # seed 002 eq. 2-3
    c = np.cross(m, n)  # seed 002 eq. 4
    s = float(np.linalg.norm(c))
    if s < 1e-12:
        if cos_t > 0:
            return np.eye(3)
        # antiparallel: any axis perpendicular to m, rotation by pi
        helper = np.array([1.0, 0.0, 0.0]) if abs(m[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        d = np.cross(m, helper)
        d /= np.linalg.norm(d)
        return 2 * np.outer(d, d) - np.eye(3)
    d = c / s
    skew = np.array([[0.0, -d[2], d[1]], [d[2], 0.0, -d[0]], [-d[1], d[0], 0.0]])
    return np.eye(3) * cos_t + (1 - cos_t) * np.outer(d, d) + s * skew  # seed 002 eq. 5


def fit_plane_ransac(
    cloud: o3d.geometry.PointCloud,
    distance_threshold: float = 0.005,
    ransac_n: int = 3,
    num_iterations: int = 1000,
    normal_hint: np.ndarray | None = None,
    max_angle_deg: float = 30.0,
    max_planes: int = 3,
    min_inliers: int = 200,
    prefer: str = "largest",
    seed: int = 0,
) -> tuple[Plane, np.ndarray]:
    """RANSAC plane (seed 002 eq. 1, seed 003 §2.3, seed 004 §2.2) and its inlier mask.

    Seed 004 uses half the inter-plant distance (6.5 cm) as the inlier distance for field rows; 5 mm
    suits a pot's soil seen by a D435i. With ``normal_hint`` (the expected up direction) the normal is
    oriented towards it and planes tilted by more than ``max_angle_deg`` are skipped; up to
    ``max_planes`` are tried and ``prefer`` picks "largest" (seed 002's RANSAC choice) or "highest"
    along the hint (the soil inside a pot sits above the plate it stands on; seed 002 §4 notes the
    largest plane is not always the right one). Raises ValueError when no plane qualifies.
    """
    pts = points_of(cloud)
    if len(pts) < max(ransac_n, min_inliers):
        msg = f"plane fit needs >= {max(ransac_n, min_inliers)} points, cloud has {len(pts)}; check earlier filters"
        raise ValueError(msg)
    o3d.utility.random.seed(seed)
    hint = None if normal_hint is None else np.asarray(normal_hint, float) / np.linalg.norm(normal_hint)
    remaining = np.arange(len(pts))
    candidates: list[tuple[Plane, np.ndarray]] = []
    for _ in range(max_planes):
        if len(remaining) < max(ransac_n, min_inliers):
            break
        sub = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[remaining]))
        model, inl = sub.segment_plane(distance_threshold, ransac_n, num_iterations)
        inl = np.asarray(inl, dtype=np.int64)
        if len(inl) < min_inliers:
            break
        plane = Plane(*(float(v) for v in model))
        if hint is not None and plane.normal @ hint < 0:
            plane = plane.flipped()
        ok = hint is None or np.degrees(np.arccos(np.clip(plane.normal @ hint, -1, 1))) <= max_angle_deg
        if ok:
            mask = np.zeros(len(pts), dtype=bool)
            mask[remaining[inl]] = True
            candidates.append((plane, mask))
        remaining = np.delete(remaining, inl)
        if hint is None or prefer == "largest" and ok:
            break
    if not candidates:
        msg = f"no plane within {max_angle_deg} deg of the up direction found; widen max_angle_deg or check the up axis"
        raise ValueError(msg)
    if prefer == "highest" and hint is not None:
        # height along the hint where the vertical through the cloud's centroid meets each plane
        c = pts.mean(axis=0)

        def height(pm: tuple[Plane, np.ndarray]) -> float:
            n = pm[0].normal
            return float(c @ hint - (n @ c + pm[0].d) / (n @ hint))

        return max(candidates, key=height)
    return max(candidates, key=lambda pm: int(pm[1].sum()))


def level_to_plane(
    cloud: o3d.geometry.PointCloud, plane: Plane, origin: np.ndarray | None = None
) -> tuple[o3d.geometry.PointCloud, np.ndarray]:
    """Rotate ``cloud`` so ``plane``'s normal is +z (seed 002 eq. 5-6) and shift the plane to z = 0.

    Returns the levelled cloud and the 4x4 ``world2plant`` transform that was applied (input frame ->
    plant frame; see the module doc). ``origin`` (input frame) lands at x = y = 0 when given.
    """
    R = rodrigues_rotation(plane.normal)  # seed 002 eq. 5
    T = np.eye(4)
    T[:3, :3] = R
    # after the rotation the plane reads z = -d (its normal is +z and unit)
    shift = np.array([0.0, 0.0, plane.d])
    if origin is not None:
        o = R @ np.asarray(origin, float)
        shift[:2] = -o[:2]
    T[:3, 3] = shift
    out = o3d.geometry.PointCloud(cloud)
    out.transform(T)  # seed 002 eq. 6
    return out, T
