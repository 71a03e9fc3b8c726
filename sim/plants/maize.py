"""Maize seedling model (3 to 16 leaves): a tapered stem with nodes and curved ribbon leaves.

Geometry follows the parametric cereal-leaf models used in openalea (midrib in a vertical plane
whose angle from vertical grows from the insertion angle to the tip angle, leaf_shape_perez) with
Dornbusch et al. 2011's width profile: narrow at the base (``klig``), widest at 0.55 of the length
from the base, tapering to the tip with form factors ``f1``/``f2``. Phyllotaxy is distichous
(alternate, 180 deg +- 15 deg). Dimensions of the growth model are set to the seedlings of the seed
papers: leaves 45-200 mm long and 10-17 mm wide at 3-4 leaves with heights 40-200 mm
(seed 001 Table 2), trefoil to jointing (3-8 leaves) in pots (seed 000 §2.1); the 3rd internode
carries the stem diameter (seed 000 §2.5.2).

Randomness comes only from the ``rng`` passed in; all dimensions given in the spec are honoured
exactly (leaf length along the midrib, max width, stem diameter at mid 3rd internode, height).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from matplotlib.colors import hsv_to_rgb
from scipy.optimize import brentq

from phenorig.sim.errors import SpecError
from phenorig.sim.plants._mesh import LABEL_STEM, MeshParts, leaf_label, ribbon, rotate_about, tube
from phenorig.sim.plants.model import LeafGeom, PlantModel, StemGeom
from phenorig.sim.spec import PlantSpec


@dataclass(frozen=True)
class MaizeParams:
    """Growth-model constants (defaults from the sources in the module docstring)."""

    leaf1_length_m: float = 0.075  # first (coleoptile-side) leaf
    leaf_length_step_m: float = 0.06  # mature length gain per rank for the seedling ranks
    leaf1_width_m: float = 0.012
    leaf_width_step_m: float = 0.0065
    expanding: tuple[float, float] = (0.55, 0.85)  # fraction of mature size of the youngest / next leaf
    vigour_sd: float = 0.10  # log-normal plant vigour (all sizes)
    leaf_sd: float = 0.06  # per-leaf log-normal variation
    klig: float = 0.45  # Dornbusch: relative width at the leaf base
    swmax: float = 0.45  # Dornbusch: distance of the widest point from the tip (0.55 from the base)
    f1: float = 0.64  # Dornbusch form factor of the distal segment
    f2: float = 0.92  # Dornbusch form factor of the proximal segment
    divergence_deg: float = 180.0
    divergence_jitter_deg: float = 15.0  # uniform +-
    insertion_low_deg: float = 45.0  # angle from vertical at the base, lowest leaf
    insertion_high_deg: float = 18.0  # ... youngest leaf
    bend_per_m_deg: float = 260.0  # total midrib bending per metre of leaf (long leaves droop)
    twist_sd_deg: float = 20.0
    wave_amplitude: float = 0.08  # margin waviness, fraction of the local half width
    wave_length_m: float = 0.035
    fold: float = 0.15  # V-fold depth of the blade, fraction of the local half width
    stem_d0_m: float = 0.0035  # base diameter = d0 + d1 * leaves
    stem_d1_m: float = 0.0017
    stem_taper: float = 0.6  # top diameter / base diameter
    node_bulge: float = 0.06  # relative radius bulge at a node
    node_bulge_width_m: float = 0.0025
    n_along: int = 48
    n_across: int = 9
    n_around: int = 32


def dornbusch_profile(u: np.ndarray, klig: float, swmax: float, f1: float, f2: float) -> np.ndarray:
    """Relative leaf width at relative length ``u`` from the base (Dornbusch et al. 2011).

    Proximal part (u < 1 - swmax): ``klig + (1 - klig) ln(1 + c2 x) / ln(1 + c2)`` with x the
    position scaled to [0, 1] and c2 fixed so that the part's mean relative width is f2; distal part: ``y ** (1/f1 - 1)``
    with y the distance from the tip scaled to [0, 1]. The maximum (1) is at u = 1 - swmax.
    """
    c1 = 1.0 / f1 - 1.0
    # mean relative width of the proximal part = f2 (openalea's sr_dornbush drops the (1 - klig) factor)
    c2 = brentq(lambda c: klig - f2 + (1 - klig) * (1 + 1.0 / c - 1.0 / np.log1p(c)), 1e-6, 1e9)
    u = np.asarray(u, float)
    us = 1.0 - swmax
    prox = klig + (1 - klig) * np.log1p(c2 * np.clip(u / us, 0, 1)) / np.log1p(c2)
    dist = np.power(np.clip((1.0 - u) / swmax, 0, 1), c1)
    return np.where(u <= us, prox, dist)


@dataclass(frozen=True)
class _Draw:
    """Every random draw of one plant, so geometry can be rebuilt for different stem scales."""

    lengths: np.ndarray
    widths: np.ndarray
    azimuth: np.ndarray
    insertion: np.ndarray
    bend: np.ndarray
    twist: np.ndarray
    wave_phase: np.ndarray
    stem_height: float
    stem_base_d: float
    hsv: np.ndarray  # (n, 3) leaf colour
    color_noise_seed: int


def growth_model(spec: PlantSpec, rng: np.random.Generator, p: MaizeParams = MaizeParams()) -> _Draw:
    """Draw leaf dimensions, angles and colours for a plant with ``spec.leaves`` leaves."""
    n = spec.leaves
    k = np.arange(1, n + 1)
    vigour = np.exp(rng.normal(0, p.vigour_sd))
    mature_len = p.leaf1_length_m + p.leaf_length_step_m * (k - 1) * (1 + 0.02 * (k - 1))
    mature_w = np.minimum(p.leaf1_width_m + p.leaf_width_step_m * (k - 1), 0.1)
    frac = np.ones(n)
    frac[-1] = p.expanding[0]
    if n >= 2:
        frac[-2] = p.expanding[1]
    leaf_var = np.exp(rng.normal(0, p.leaf_sd, n))
    lengths = mature_len * frac * vigour * leaf_var
    widths = mature_w * np.sqrt(frac) * vigour * np.exp(rng.normal(0, p.leaf_sd, n))
    if spec.leaf_length_m is not None:
        lengths = np.asarray(spec.leaf_length_m, float)
    if spec.leaf_width_m is not None:
        widths = np.asarray(spec.leaf_width_m, float)
    elif spec.leaf_length_m is not None:  # keep the drawn aspect ratio when only lengths are given
        widths = np.minimum(widths, 0.3 * lengths)
    div = np.radians(p.divergence_deg + rng.uniform(-p.divergence_jitter_deg, p.divergence_jitter_deg, n))
    div[0] = rng.uniform(0, 2 * np.pi)
    azimuth = np.cumsum(div) % (2 * np.pi)
    rel = (k - 1) / max(n - 1, 1)
    insertion = np.radians(p.insertion_low_deg + (p.insertion_high_deg - p.insertion_low_deg) * rel + rng.normal(0, 4, n))
    bend = np.radians(np.clip(p.bend_per_m_deg * lengths * np.exp(rng.normal(0, 0.2, n)), 5, 120))
    twist = np.radians(rng.normal(0, p.twist_sd_deg, n))
    stem_h = (0.015 * n + 0.0035 * max(0, n - 4) ** 2.2) * vigour * np.exp(rng.normal(0, 0.08))
    stem_d = (p.stem_d0_m + p.stem_d1_m * n) * vigour * np.exp(rng.normal(0, 0.08))
    hsv = np.stack([rng.uniform(0.22, 0.30, n), rng.uniform(0.55, 0.8, n), rng.uniform(0.32, 0.55, n)], -1)
    return _Draw(lengths, widths, azimuth, insertion, bend, twist, rng.uniform(0, 2 * np.pi, n),
                 float(stem_h), float(stem_d), hsv, int(rng.integers(2**31)))


def _node_heights(n: int, stem_h: float) -> np.ndarray:
    """Node heights bottom-up: short lower internodes, longer upper ones (acropetal elongation)."""
    z1 = min(0.008, 0.1 * stem_h)
    zn = 0.82 * stem_h
    rel = np.arange(n) / max(n - 1, 1)
    return z1 + (zn - z1) * rel**1.7


def _stem_radius(z: np.ndarray, r_base: float, top_z: float, nodes: np.ndarray, p: MaizeParams) -> np.ndarray:
    taper = 1.0 - (1.0 - p.stem_taper) * np.clip(z / top_z, 0, 1)
    bulge = 1.0 + p.node_bulge * np.exp(-(((z[:, None] - nodes[None, :]) / p.node_bulge_width_m) ** 2)).sum(1)
    return r_base * taper * bulge


def _third_internode_mid(nodes: np.ndarray, top_z: float) -> float:
    upper = nodes[3] if len(nodes) > 3 else top_z
    return 0.5 * (nodes[2] + upper)


def _midrib(base: np.ndarray, azimuth: float, insertion: float, bend: float, length: float,
            n: int, min_z: float, clearance: tuple[float, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Midrib stations (n+1, 3) spaced exactly ``length / n`` apart, and the tangents at them.

    The angle from vertical grows from ``insertion`` to ``insertion + bend`` following
    openalea's leaf_shape_perez curvature law ((1 + c) u^2 / (1 + c u^2), c = -0.2).
    Bending is reduced until the midrib stays above ``min_z`` (leaves do not enter the soil) and,
    with ``clearance = (radius, z)``, above z wherever it is farther than radius from the stem
    (leaves drape over a pot rim instead of passing through it).
    """
    ds = length / n
    u_mid = (np.arange(n) + 0.5) / n
    u_st = np.arange(n + 1) / n
    c = -0.2
    for _ in range(30):
        law = lambda u: (1 + c) * u**2 / (1 + c * u**2)  # noqa: E731
        a_mid = insertion + bend * law(u_mid)
        step = np.stack([np.sin(a_mid) * np.cos(azimuth), np.sin(a_mid) * np.sin(azimuth), np.cos(a_mid)], -1) * ds
        pts = base + np.vstack([np.zeros(3), np.cumsum(step, 0)])
        # the base itself may sit below min_z (a first node a few mm up): only the blade must clear
        # it, else no bending passes and the leaf is straightened up the stem
        ok = pts[1:, 2].min() >= min(min_z, base[2])
        if ok and clearance is not None:
            far = np.hypot(pts[:, 0], pts[:, 1]) > clearance[0]
            ok = not np.any(far & (pts[:, 2] < clearance[1]))
        if ok:
            break
        bend *= 0.8
        insertion *= 0.9
    a_st = insertion + bend * law(u_st)
    tang = np.stack([np.sin(a_st) * np.cos(azimuth), np.sin(a_st) * np.sin(azimuth), np.cos(a_st)], -1)
    return pts, tang


def _build(spec: PlantSpec, d: _Draw, stem_scale: float, p: MaizeParams,
           clearance: tuple[float, float] | None = None) -> PlantModel:
    n = spec.leaves
    parts = MeshParts()
    crng = np.random.default_rng(d.color_noise_seed)
    top_z = d.stem_height * stem_scale
    nodes = _node_heights(n, top_z)
    z_mid3 = _third_internode_mid(nodes, top_z)
    r_base = d.stem_base_d / 2
    if spec.stem_diameter_m is not None:  # honour the given diameter exactly at mid 3rd internode
        r_base = spec.stem_diameter_m / 2 / _stem_radius(np.array([z_mid3]), 1.0, top_z, nodes, p)[0]
    zs = np.unique(np.concatenate([np.linspace(0, top_z, 40), [z_mid3], (nodes[:, None] + np.linspace(-2, 2, 9) * p.node_bulge_width_m).ravel()]))
    zs = zs[(zs >= 0) & (zs <= top_z)]
    radius = _stem_radius(zs, r_base, top_z, nodes, p)
    sv, st = tube(np.stack([np.zeros_like(zs), np.zeros_like(zs), zs], -1), radius, p.n_around)
    stem_hsv = np.array([0.22, 0.45, 0.55])
    sc = hsv_to_rgb(np.clip(stem_hsv + crng.normal(0, [0.005, 0.03, 0.03], (len(sv), 3)), 0, 1))
    stem_slice = parts.add(sv, st, sc, LABEL_STEM)
    d3 = 2 * float(_stem_radius(np.array([z_mid3]), r_base, top_z, nodes, p)[0])
    stem = StemGeom(node_z=nodes, top_z=float(top_z), diameter_3rd_internode=d3, tris=stem_slice)

    leaves = []
    for i in range(n):
        L, W = float(d.lengths[i]), float(d.widths[i])
        az = float(d.azimuth[i])
        r_node = float(_stem_radius(np.array([nodes[i]]), r_base, top_z, nodes, p)[0])
        base = np.array([r_node * np.cos(az), r_node * np.sin(az), nodes[i]])
        pts, tang = _midrib(base, az, float(d.insertion[i]), float(d.bend[i]), L, p.n_along, 0.004, clearance)
        u = np.arange(p.n_along + 1) / p.n_along
        lat0 = np.tile([-np.sin(az), np.cos(az), 0.0], (len(u), 1))
        lat = rotate_about(lat0, tang, d.twist[i] * u)
        nrm = np.cross(tang, lat)
        hw = 0.5 * W * dornbusch_profile(u, p.klig, p.swmax, p.f1, p.f2)
        t = np.linspace(-1, 1, p.n_across)
        s_arc = u * L
        wave = p.wave_amplitude * np.sin(2 * np.pi * s_arc / p.wave_length_m + d.wave_phase[i]) * np.clip((u - 0.15) / 0.3, 0, 1)
        offs = hw[:, None] * (p.fold * np.abs(t)[None, :] ** 1.5 + wave[:, None] * np.abs(t)[None, :] ** 3)
        lv, lt, left, right = ribbon(pts, lat, nrm, hw, offs, p.n_across)
        h, s, v = d.hsv[i]
        uu = np.repeat(u, p.n_across)
        tt = np.tile(np.abs(t), len(u))
        hsv = np.stack([h - 0.04 * uu**3, s * (1 - 0.25 * np.exp(-((tt / 0.12) ** 2))), v * (1 + 0.25 * np.exp(-((tt / 0.12) ** 2)))], -1)
        col = hsv_to_rgb(np.clip(hsv + crng.normal(0, [0.004, 0.02, 0.02], hsv.shape), 0, 1))
        sl = parts.add(lv, lt, col, leaf_label(i + 1))
        leaves.append(LeafGeom(leaf_index=i + 1, base=base, midrib=pts, left=left, right=right, blade=sl))
    v, t, c, lab = parts.arrays()
    params = {"leaves": n, "leaf_length_m": d.lengths.tolist(), "leaf_width_m": d.widths.tolist(),
              "stem_top_m": float(top_z), "stem_diameter_3rd_internode_m": d3,
              "azimuth_deg": np.degrees(d.azimuth).tolist(), "insertion_deg": np.degrees(d.insertion).tolist(),
              "bend_deg": np.degrees(d.bend).tolist()}
    return PlantModel(spec.id, "maize", v, t, c, lab, leaves, stem, params)


def build_maize(spec: PlantSpec, rng: np.random.Generator, p: MaizeParams = MaizeParams(),
                clearance: tuple[float, float] | None = None) -> PlantModel:
    """Build a maize plant; ``spec.height_m`` (when given) is met by scaling the stem (internodes).
    ``clearance = (radius_m, z_m)``: keep midribs above z beyond that radius (a pot rim)."""
    d = growth_model(spec, rng, p)
    if spec.height_m is None:
        return _build(spec, d, 1.0, p, clearance)

    def excess(scale: float) -> float:
        return float(_build(spec, d, scale, p, clearance).vertices[:, 2].max() - spec.height_m)

    lo, hi = 0.05, 8.0
    if excess(lo) > 0 or excess(hi) < 0:
        lo_h, hi_h = excess(lo) + spec.height_m, excess(hi) + spec.height_m
        msg = (f"height_m = {spec.height_m} of plant {spec.id!r} cannot be reached with its leaves "
               f"(possible range {lo_h:.3f}-{hi_h:.3f} m); change height_m or leaf_length_m")
        raise SpecError(msg)
    scale = brentq(excess, lo, hi, xtol=1e-7)
    return _build(spec, d, scale, p, clearance)
