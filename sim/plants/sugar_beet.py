"""Sugar beet rosette (seed 002): a crown with spirally inserted leaves, each a curved petiole and
an ovate, cupped, wavy blade.

Seed 002 (§2.1, Fig. 6) sampled beets 69-124 days after emergence with scattered or gathered
leaves; outer (older) leaves lie flatter and are larger, inner (younger) leaves stand up. The
blade length is measured from the blade base to the tip along the midrib (seed 002 §2.4.4);
the truth ``length_m``/``max_width_m``/``area_m2`` are of the blade (petiole excluded, docs/sim.md).
Phyllotaxy is spiral with the 2/5 divergence (144 deg) of beet, jittered.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from matplotlib.colors import hsv_to_rgb
from scipy.optimize import brentq

from phenorig.sim.errors import SpecError
from phenorig.sim.plants._mesh import LABEL_STEM, MeshParts, leaf_label, ribbon, rotate_about, tube
from phenorig.sim.plants.model import LeafGeom, PlantModel
from phenorig.sim.spec import PlantSpec


@dataclass(frozen=True)
class SugarBeetParams:
    blade_max_m: float = 0.08  # largest blade length = blade_max + blade_per_leaf * leaves
    blade_per_leaf_m: float = 0.011
    aspect: float = 0.68  # blade width / length (ovate)
    petiole_ratio: float = 0.95  # petiole length / blade length
    petiole_radius_m: float = 0.0035
    divergence_deg: float = 144.0
    divergence_jitter_deg: float = 12.0
    elevation_outer_deg: float = 30.0  # petiole elevation above horizontal, oldest leaf
    elevation_inner_deg: float = 72.0  # ... youngest leaf
    blade_droop_deg: float = 55.0  # blade bends down relative to the petiole over its length
    ovate_a: float = 0.75  # width profile u^a (1-u)^b, widest at a/(a+b) = 0.375 from the base
    ovate_b: float = 1.25
    cup: float = 0.2
    wave_amplitude: float = 0.12
    wave_length_m: float = 0.04
    vigour_sd: float = 0.12
    leaf_sd: float = 0.08
    n_along: int = 40
    n_across: int = 11


def _ovate(u: np.ndarray, a: float, b: float) -> np.ndarray:
    f = np.power(np.clip(u, 0, 1), a) * np.power(np.clip(1 - u, 0, 1), b)
    um = a / (a + b)
    return f / (um**a * (1 - um) ** b)


def _curve(base: np.ndarray, az: float, elev0: float, elev1: float, length: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Stations (n+1) exactly length/n apart along a planar curve whose elevation goes elev0 -> elev1."""
    ds = length / n
    um = (np.arange(n) + 0.5) / n
    e = elev0 + (elev1 - elev0) * um
    step = np.stack([np.cos(e) * np.cos(az), np.cos(e) * np.sin(az), np.sin(e)], -1) * ds
    pts = base + np.vstack([np.zeros(3), np.cumsum(step, 0)])
    es = elev0 + (elev1 - elev0) * np.arange(n + 1) / n
    tang = np.stack([np.cos(es) * np.cos(az), np.cos(es) * np.sin(az), np.sin(es)], -1)
    return pts, tang


def build_sugar_beet(spec: PlantSpec, rng: np.random.Generator, p: SugarBeetParams = SugarBeetParams(),
                     clearance: tuple[float, float] | None = None) -> PlantModel:
    """Build a rosette; ``spec.height_m`` (when given) is met by scaling the petiole elevations.
    ``clearance = (radius_m, z_m)``: blades lie on a pot rim rather than pass through it."""
    if spec.stem_diameter_m is not None:
        msg = f"stem_diameter_m of plant {spec.id!r} applies to maize only; sugar beet has no stem"
        raise SpecError(msg)
    n = spec.leaves
    k = np.arange(n)
    vigour = np.exp(rng.normal(0, p.vigour_sd))
    rel = k / max(n - 1, 1)  # 0 oldest (outer) .. 1 youngest (inner)
    size = np.interp(rel, [0, 0.35, 1], [0.75, 1.0, 0.3])
    lengths = (p.blade_max_m + p.blade_per_leaf_m * n) * size * vigour * np.exp(rng.normal(0, p.leaf_sd, n))
    widths = lengths * p.aspect * np.exp(rng.normal(0, 0.06, n))
    if spec.leaf_length_m is not None:
        lengths = np.asarray(spec.leaf_length_m, float)
        widths = lengths * p.aspect
    if spec.leaf_width_m is not None:
        widths = np.asarray(spec.leaf_width_m, float)
    petiole = lengths * p.petiole_ratio * np.exp(rng.normal(0, 0.1, n))
    az = (rng.uniform(0, 2 * np.pi) + np.cumsum(np.radians(p.divergence_deg + rng.uniform(-p.divergence_jitter_deg, p.divergence_jitter_deg, n)))) % (2 * np.pi)
    elev = np.radians(p.elevation_outer_deg + (p.elevation_inner_deg - p.elevation_outer_deg) * rel + rng.normal(0, 5, n))
    droop = np.radians(p.blade_droop_deg * (1.2 - 0.6 * rel) * np.exp(rng.normal(0, 0.2, n)))
    twist = np.radians(rng.normal(0, 15, n))
    phase = rng.uniform(0, 2 * np.pi, n)
    hsv = np.stack([rng.uniform(0.24, 0.32, n), rng.uniform(0.5, 0.75, n), rng.uniform(0.3, 0.5, n)], -1)
    cseed = int(rng.integers(2**31))

    def build(scale: float) -> PlantModel:
        crng = np.random.default_rng(cseed)
        parts = MeshParts()
        # crown: a low dome of the beet root top at the soil surface
        zc = np.linspace(0, 0.018, 8)
        rc = 0.028 * np.sqrt(np.clip(1 - (zc / 0.018) ** 2, 0.02, 1))
        cv, ct = tube(np.stack([0 * zc, 0 * zc, zc], -1), rc, 32)
        parts.add(cv, ct, hsv_to_rgb(np.array([0.12, 0.35, 0.55])), LABEL_STEM)
        leaves = []
        for i in range(n):
            e0 = np.clip(elev[i] * scale, np.radians(8), np.radians(85))
            base = np.array([0.012 * np.cos(az[i]), 0.012 * np.sin(az[i]), 0.014])
            ppts, ptang = _curve(base, az[i], e0, e0 - np.radians(15), petiole[i], 16)
            pv, pt = tube(ppts, np.full(len(ppts), p.petiole_radius_m) * np.linspace(1.2, 0.8, len(ppts)), 10, cap_top=False)
            pcol = hsv_to_rgb(np.array([0.2, 0.35, 0.7]))
            psl = parts.add(pv, pt, pcol, leaf_label(i + 1))
            e_b0 = e0 - np.radians(15)
            e_b1 = e_b0 - droop[i]
            bpts, btang = _curve(ppts[-1], az[i], e_b0, e_b1, lengths[i], p.n_along)
            low = bpts[:, 2].min()
            if low < 0.005:  # leaves rest on the soil rather than entering it
                bpts[:, 2] = np.maximum(bpts[:, 2], 0.005 + 0.002 * np.arange(len(bpts)) / len(bpts))
            if clearance is not None:
                far = np.hypot(bpts[:, 0], bpts[:, 1]) > clearance[0]
                bpts[:, 2] = np.where(far, np.maximum(bpts[:, 2], clearance[1]), bpts[:, 2])
            u = np.arange(p.n_along + 1) / p.n_along
            lat0 = np.tile([-np.sin(az[i]), np.cos(az[i]), 0.0], (len(u), 1))
            lat = rotate_about(lat0, btang, twist[i] * u)
            nrm = np.cross(btang, lat)
            hw = 0.5 * widths[i] * _ovate(u, p.ovate_a, p.ovate_b)
            t = np.linspace(-1, 1, p.n_across)
            wave = p.wave_amplitude * np.sin(2 * np.pi * (u * lengths[i])[:, None] / p.wave_length_m + phase[i] + 3 * t[None, :])
            offs = hw[:, None] * (p.cup * t[None, :] ** 2 + wave * np.abs(t)[None, :] ** 2)
            lv, lt, left, right = ribbon(bpts, lat, nrm, hw, offs, p.n_across)
            h, s, v = hsv[i]
            tt = np.tile(np.abs(t), len(u))
            hs = np.stack([np.full(len(lv), h), s * (1 - 0.3 * np.exp(-((tt / 0.1) ** 2))), v * (1 + 0.3 * np.exp(-((tt / 0.1) ** 2)))], -1)
            col = hsv_to_rgb(np.clip(hs + crng.normal(0, [0.004, 0.02, 0.02], hs.shape), 0, 1))
            sl = parts.add(lv, lt, col, leaf_label(i + 1))
            leaves.append(LeafGeom(leaf_index=i + 1, base=base, midrib=bpts, left=left, right=right, blade=sl, petiole=psl))
        v, t, c, lab = parts.arrays()
        params = {"leaves": n, "leaf_length_m": lengths.tolist(), "leaf_width_m": widths.tolist(),
                  "petiole_length_m": petiole.tolist(), "azimuth_deg": np.degrees(az).tolist(),
                  "elevation_deg": np.degrees(np.clip(elev * scale, np.radians(8), np.radians(85))).tolist()}
        return PlantModel(spec.id, "sugar_beet", v, t, c, lab, leaves, None, params)

    if spec.height_m is None:
        return build(1.0)

    def excess(scale: float) -> float:
        return float(build(scale).vertices[:, 2].max() - spec.height_m)

    lo, hi = 0.1, 3.0
    if excess(lo) > 0 or excess(hi) < 0:
        msg = (f"height_m = {spec.height_m} of plant {spec.id!r} cannot be reached with its leaves "
               f"(possible range {excess(lo) + spec.height_m:.3f}-{excess(hi) + spec.height_m:.3f} m); "
               f"change height_m or leaf_length_m")
        raise SpecError(msg)
    return build(brentq(excess, lo, hi, xtol=1e-7))
