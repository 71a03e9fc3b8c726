"""The plant model every species builds: a labelled, coloured triangle mesh plus the organ geometry
the ground truth is computed from (midribs, margins, stem nodes)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from phenorig.sim.plants._mesh import sample_triangles


@dataclass(frozen=True)
class LeafGeom:
    """One leaf as built: ``midrib`` (K,3) from the base (attachment on the stem / crown) to the tip,
    blade margins ``left``/``right`` (K',3) at the blade stations, and the slice of its blade
    triangles in the plant mesh (petiole triangles, sugar beet only, are in ``petiole``)."""

    leaf_index: int  # 1-based, bottom-up (maize) / oldest first (sugar beet)
    base: np.ndarray  # (3,) attachment point
    midrib: np.ndarray  # (K,3) blade midrib, base of the blade to the tip
    left: np.ndarray
    right: np.ndarray
    blade: slice
    petiole: slice | None = None


@dataclass(frozen=True)
class StemGeom:
    """Maize stem: a tapered tube on the z axis from the soil (z = 0) to ``top_z``.

    ``node_z`` are the node (leaf insertion) heights, bottom-up; the 3rd internode is between nodes
    3 and 4 (or node 3 and the stem top when the plant has 3 leaves)."""

    node_z: np.ndarray
    top_z: float
    diameter_3rd_internode: float
    tris: slice


@dataclass
class PlantModel:
    """A plant in its own frame: metres, z up, soil surface at z = 0, stem / rosette centre on the z axis."""

    plant_id: str
    species: str
    vertices: np.ndarray  # (N,3) float64
    triangles: np.ndarray  # (M,3) int32
    colors: np.ndarray  # (N,3) float64 in [0, 1]
    labels: np.ndarray  # (M,) int32, see phenorig.sim.plants._mesh
    leaves: list[LeafGeom]
    stem: StemGeom | None
    params: dict[str, Any] = field(default_factory=dict)  # the drawn / given dimensions, for the record

    def mesh(self) -> Any:
        """An ``open3d.geometry.TriangleMesh`` with vertex colours; organ labels in
        ``triangle_material_ids``."""
        import open3d as o3d

        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(self.vertices), o3d.utility.Vector3iVector(self.triangles))
        m.vertex_colors = o3d.utility.Vector3dVector(self.colors)
        m.triangle_material_ids = o3d.utility.IntVector(self.labels.astype(np.int32).tolist())
        m.compute_vertex_normals()
        return m

    def sample_surface(self, n: int, noise_m: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``n`` area-weighted uniform samples of the plant's surface (triangles labelled >= 1, i.e.
        no scene) with isotropic Gaussian noise ``noise_m``, and each sample's organ label: a cloud
        with exact organ truth for the segmentation and trait tests and benchmarks."""
        keep = self.labels >= 1
        p, f = sample_triangles(self.vertices, self.triangles[keep], n, rng)
        return p + rng.normal(0, noise_m, p.shape), self.labels[keep][f]
