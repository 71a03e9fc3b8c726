"""Plant height (ARCHITECTURE.md ``height_m``).

Three definitions from the seeds, all on a levelled z-up cloud:

* ``zrange`` — ``z_max - z_min`` after aligning the growth axis with +z (seed 001 eq. 3, seed 002 eq. 7);
* ``soil_plane`` — highest point to the fitted soil plane (seed 003 §2.4); with the levelled cloud
  the soil plane is ``z = 0`` unless a plane ``(n, d)`` is given;
* ``sphere`` — seed 000 §2.5.1: the highest point is the centre of a fitting sphere whose surface
  passes through the lowest point below it; the radius is the height (eq. 16).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phenorig.analysis.errors import TraitError

METHODS = ("soil_plane", "zrange", "sphere")


@dataclass(frozen=True)
class HeightParams:
    """``top_quantile`` guards against a single stray point above the canopy (1.0 = the true max)."""

    method: str = "soil_plane"
    top_quantile: float = 1.0
    sphere_base_radius_m: float = 0.03  # points within this horizontal distance of the top count as "below it"


def _top(z: np.ndarray, q: float) -> float:
    return float(np.quantile(z, q)) if q < 1.0 else float(z.max())


def height_zrange(points: np.ndarray, params: HeightParams = HeightParams()) -> float:
    """seed 001 eq. 3: ``h = z_max - z_min``."""
    _check(points)
    z = points[:, 2]
    return _top(z, params.top_quantile) - float(z.min())


def height_soil_plane(
    points: np.ndarray, plane: tuple[np.ndarray, float] | None = None, params: HeightParams = HeightParams()
) -> float:
    """seed 003: distance of the highest point to the soil plane ``n.x + d = 0`` (default ``z = 0``)."""
    _check(points)
    if plane is None:
        return _top(points[:, 2], params.top_quantile)
    n, d = plane
    dist = points @ (np.asarray(n) / np.linalg.norm(n)) + d / np.linalg.norm(n)
    return _top(dist, params.top_quantile)


def height_sphere(points: np.ndarray, params: HeightParams = HeightParams(), soil_z: float | None = 0.0) -> float:
    """seed 000 §2.5.1 eq. 16: radius of the sphere centred on the top point through the base point.

    The base point is the lowest point within ``sphere_base_radius_m`` of the vertical through the
    top (or the soil plane right below it when ``soil_z`` is given).
    """
    _check(points)
    top = points[np.argmax(points[:, 2])]
    horiz = np.linalg.norm(points[:, :2] - top[:2], axis=1)
    below = points[horiz < params.sphere_base_radius_m]
    if soil_z is not None:
        base = np.array([top[0], top[1], soil_z])
    elif len(below) > 1:
        base = below[np.argmin(below[:, 2])]
    else:
        base = points[np.argmin(points[:, 2])]
    return float(np.linalg.norm(top - base))  # eq. 16 d(s, P) = ||c - P||


def plant_height(points: np.ndarray, params: HeightParams = HeightParams()) -> float:
    """Height by ``params.method``."""
    if params.method == "soil_plane":
        return height_soil_plane(points, None, params)
    if params.method == "zrange":
        return height_zrange(points, params)
    if params.method == "sphere":
        return height_sphere(points, params)
    msg = f"unknown height method {params.method!r}; use one of {', '.join(METHODS)}"
    raise TraitError(msg)


def _check(points: np.ndarray) -> None:
    if len(points) < 3:
        msg = f"height needs at least 3 points, got {len(points)}; check the plant segmentation"
        raise TraitError(msg)
