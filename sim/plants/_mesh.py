"""Mesh building blocks shared by the plant models: ribbons (leaf blades), tubes (stems, petioles).

Everything is plain numpy (vertices float64 metres, triangles int32) so that the ground truth in
:mod:`phenorig.sim.truth` is computed from exactly the triangles that are rendered.

Organ labels, one per triangle (the contract with the analysis benchmarks, docs/sim.md):
``0`` scene (soil, pot, plate, floor), ``1`` stem (maize) / crown (sugar beet),
``leaf_index + 1`` for leaf ``leaf_index`` (1-based, bottom-up), i.e. ``2`` is the first leaf.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

LABEL_SCENE = 0
LABEL_STEM = 1


def leaf_label(leaf_index: int) -> int:
    """Triangle label of leaf ``leaf_index`` (1-based, bottom-up)."""
    return leaf_index + 1


@dataclass
class MeshParts:
    """An append-only triangle soup with per-vertex colour and per-triangle label."""

    vertices: list[np.ndarray] = field(default_factory=list)
    triangles: list[np.ndarray] = field(default_factory=list)
    colors: list[np.ndarray] = field(default_factory=list)
    labels: list[np.ndarray] = field(default_factory=list)
    n_vertices: int = 0
    n_triangles: int = 0

    def add(self, v: np.ndarray, t: np.ndarray, c: np.ndarray, label: int) -> slice:
        """Append a mesh; returns the slice of its triangles in the final triangle array."""
        c = np.broadcast_to(np.asarray(c, float), v.shape)
        self.vertices.append(np.asarray(v, float))
        self.triangles.append(np.asarray(t, np.int64) + self.n_vertices)
        self.colors.append(np.asarray(c, float))
        self.labels.append(np.full(len(t), label, np.int32))
        s = slice(self.n_triangles, self.n_triangles + len(t))
        self.n_vertices += len(v)
        self.n_triangles += len(t)
        return s

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        if not self.vertices:
            return np.zeros((0, 3)), np.zeros((0, 3), np.int32), np.zeros((0, 3)), np.zeros(0, np.int32)
        return (
            np.concatenate(self.vertices),
            np.concatenate(self.triangles).astype(np.int32),
            np.clip(np.concatenate(self.colors), 0.0, 1.0),
            np.concatenate(self.labels),
        )


def grid_triangles(n_rows: int, n_cols: int, *, wrap_cols: bool = False) -> np.ndarray:
    """Two triangles per cell of a (n_rows x n_cols) vertex grid in row-major order."""
    cols = n_cols if wrap_cols else n_cols - 1
    r, c = np.meshgrid(np.arange(n_rows - 1), np.arange(cols), indexing="ij")
    c1 = (c + 1) % n_cols
    a = r * n_cols + c
    b = r * n_cols + c1
    d = (r + 1) * n_cols + c
    e = (r + 1) * n_cols + c1
    t1 = np.stack([a, b, e], -1).reshape(-1, 3)
    t2 = np.stack([a, e, d], -1).reshape(-1, 3)
    return np.concatenate([t1, t2])


def triangle_areas(v: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Area of each triangle (half the cross product norm; seed 002 eq. 8 uses Heron, same value)."""
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def sample_triangles(v: np.ndarray, t: np.ndarray, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` area-uniform random points on the triangles ``t`` of vertices ``v``, and the index of
    the triangle each lies on."""
    a = triangle_areas(v, t)
    f = rng.choice(len(t), n, p=a / a.sum())
    u, w = rng.random(n), rng.random(n)
    flip = u + w > 1
    u[flip], w[flip] = 1 - u[flip], 1 - w[flip]
    p0 = v[t[f, 0]]
    return p0 + u[:, None] * (v[t[f, 1]] - p0) + w[:, None] * (v[t[f, 2]] - p0), f


def triangle_normals(v: np.ndarray, t: np.ndarray) -> np.ndarray:
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(norm > 0, norm, 1.0)


def tube(centre: np.ndarray, radius: np.ndarray, n_around: int = 32, cap_top: bool = True,
         cap_rise: float = 0.6) -> tuple[np.ndarray, np.ndarray]:
    """A generalised cylinder through ``centre`` (K,3) with per-ring ``radius`` (K,).

    Rings are perpendicular to the centre line (parallel-transported frame, no twist), so a
    straight vertical centre line gives an exact tapered cylinder. Vertices lie on circles of
    the given radius (the truth diameter is 2 r, docs/sim.md).
    """
    centre = np.asarray(centre, float)
    k = len(centre)
    tang = np.gradient(centre, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    ref = np.array([1.0, 0.0, 0.0]) if abs(tang[0, 0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.empty((k, 3))
    u0 = ref - tang[0] * (ref @ tang[0])
    u[0] = u0 / np.linalg.norm(u0)
    for i in range(1, k):  # parallel transport of the normal along the centre line
        ui = u[i - 1] - tang[i] * (u[i - 1] @ tang[i])
        u[i] = ui / np.linalg.norm(ui)
    w = np.cross(tang, u)
    ang = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    ring = np.cos(ang)[None, :, None] * u[:, None, :] + np.sin(ang)[None, :, None] * w[:, None, :]
    verts = (centre[:, None, :] + radius[:, None, None] * ring).reshape(-1, 3)
    tris = grid_triangles(k, n_around, wrap_cols=True)
    if cap_top:
        tip = len(verts)
        verts = np.vstack([verts, centre[-1] + tang[-1] * radius[-1] * cap_rise])
        base = (k - 1) * n_around
        j = np.arange(n_around)
        cap = np.stack([base + j, base + (j + 1) % n_around, np.full(n_around, tip)], -1)
        tris = np.vstack([tris, cap])
    return verts, tris


def ribbon(midrib: np.ndarray, lateral: np.ndarray, normal: np.ndarray, half_width: np.ndarray,
           offsets: np.ndarray, n_across: int = 9) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A blade surface: for each midrib station i and across coordinate t in [-1, 1],
    ``p = midrib[i] + t * half_width[i] * lateral[i] + offsets[i, j] * normal[i]``.

    ``offsets`` (K, n_across) shapes the cross-section (V-fold, margin waviness).
    Returns vertices, triangles, and the left/right margin points (K,3) for width truth.
    """
    t = np.linspace(-1.0, 1.0, n_across)
    p = (midrib[:, None, :] + (t[None, :, None] * half_width[:, None, None]) * lateral[:, None, :]
         + offsets[:, :, None] * normal[:, None, :])
    verts = p.reshape(-1, 3)
    tris = grid_triangles(len(midrib), n_across)
    return verts, tris, p[:, 0, :], p[:, -1, :]


def rotate_about(vec: np.ndarray, axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues rotation of row vectors ``vec`` about unit row vectors ``axis`` by ``angle`` (rad)."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    return vec * c + np.cross(axis, vec) * s + axis * (np.sum(axis * vec, axis=1, keepdims=True)) * (1 - c)
