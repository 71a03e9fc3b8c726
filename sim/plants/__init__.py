"""Synthetic plants with exact geometry: ``build_plant(plant_spec, rng) -> PlantModel``.

A :class:`PlantModel` lives in the plant frame (metres, z up, soil surface at z = 0, stem on the
z axis); ``model.mesh()`` gives an ``open3d.geometry.TriangleMesh`` with vertex colours and the
organ label of every triangle in ``triangle_material_ids`` (0 scene, 1 stem / crown,
``leaf_index + 1`` for leaf ``leaf_index``, 1-based bottom-up; docs/sim.md).
"""

from __future__ import annotations

import numpy as np

from phenorig.sim.plants._mesh import LABEL_SCENE, LABEL_STEM, leaf_label
from phenorig.sim.plants.maize import MaizeParams, build_maize
from phenorig.sim.plants.model import LeafGeom, PlantModel, StemGeom
from phenorig.sim.plants.sugar_beet import SugarBeetParams, build_sugar_beet
from phenorig.sim.spec import PlantSpec

__all__ = ["LABEL_SCENE", "LABEL_STEM", "LeafGeom", "MaizeParams", "PlantModel", "StemGeom", "SugarBeetParams",
           "build_plant", "leaf_label", "plant_rng"]


def plant_rng(seed: int, plant_index: int) -> np.random.Generator:
    """The generator for plant ``plant_index`` of a spec with ``rig.seed = seed`` (independent streams)."""
    return np.random.default_rng([seed, 1, plant_index])


def build_plant(spec: PlantSpec, rng: np.random.Generator, clearance: tuple[float, float] | None = None) -> PlantModel:
    """Build the plant a :class:`~phenorig.sim.spec.PlantSpec` describes.

    ``clearance = (radius_m, z_m)`` keeps leaves above ``z_m`` farther than ``radius_m`` from the
    stem (the rim of the pot on a turntable); ``None`` for plants in the ground.
    """
    if spec.species == "maize":
        return build_maize(spec, rng, clearance=clearance)
    return build_sugar_beet(spec, rng, clearance=clearance)
