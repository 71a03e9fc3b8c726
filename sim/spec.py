"""Simulation spec: what to simulate, parsed from TOML into frozen dataclasses (CONVENTIONS.md 9).

A spec names one rig (``[rig]``) and one or more plants (``[[plants]]``). Several plants on a
turntable rig mean several sessions (one plant each); on a row rig they stand in one row at
``spacing_m`` (0.13 m as in seed 004 §2.2). The same spec and seed give byte-identical output
(every random draw comes from ``numpy.random.default_rng`` seeded from ``rig.seed``).

Validation is strict: an unknown key, a wrong type, a negative length or a per-leaf list whose
length differs from ``leaves`` raises :class:`~phenorig.sim.errors.SpecError` naming the key and
the plant, before anything is written. The format is documented in ``docs/sim.md``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from phenorig.sim.errors import SpecError

RIG_KINDS = ("turntable", "turntable-continuous", "row")
SENSORS = ("d435i", "kinect_v2")
SPECIES = ("maize", "sugar_beet")
#: D435i depth/colour modes the sensor model knows (width, height)
D435I_MODES = ((1280, 720), (848, 480), (640, 480))


@dataclass(frozen=True)
class RigSpec:
    """The rig and sensor. ``None`` fields take the kind's default (see :meth:`resolved`).

    Turntable defaults: camera 0.8 m from the axis, 0.5 m above the soil, 25 deg down.
    Row defaults: camera 1.1 m above the ground looking straight down (seed 003 §2.1);
    ``height_m = 0.94, tilt_deg = 45`` gives seed 004's oblique Kinect mount, and with
    ``distance_m`` > 0 and ``passes = 2`` the platform drives the row there and back, the camera on
    its side seeing the row from both sides (seed 004 §2.2).
    """

    kind: str = "turntable"
    sensor: str = "d435i"
    views: int = 36
    distance_m: float | None = None
    height_m: float | None = None
    tilt_deg: float | None = None
    speed_m_s: float = 0.3
    passes: int = 1  # row: 1 = one pass along +x; 2 = there and back, the camera seeing both sides
    noise_scale: float = 1.0
    seed: int = 7
    resolution: tuple[int, int] = (1280, 720)  # D435i depth and colour (width, height); Kinect is fixed
    fps: int = 30
    rotation_deg_s: float = 30.0  # turntable-continuous
    axis_offset_m: float = 0.004  # plate axis to pot centre (real plates are a few mm off)
    spacing_m: float = 0.13  # row: plant spacing (seed 004 §2.2)
    depth_units_m: float = 0.0001  # D435i depth unit; 100 um is Intel's setting for short range
    imu: bool = True  # D435i accel/gyro streams; row: VN-100 + total station
    imu_rate_hz: float = 100.0  # VN-100 output rate on the row rig (40-200 Hz)
    color_codec: str = "jpeg"

    def resolved(self) -> RigSpec:
        """A copy with the kind-dependent defaults filled in."""
        if self.kind == "row":
            d = dict(distance_m=0.0, height_m=1.1, tilt_deg=90.0)
        else:
            d = dict(distance_m=0.8, height_m=0.5, tilt_deg=25.0)
        vals = {k: (getattr(self, k) if getattr(self, k) is not None else v) for k, v in d.items()}
        return RigSpec(**{**asdict(self), **vals})


@dataclass(frozen=True)
class PlantSpec:
    """One plant. Optional dimensions are drawn from the species' growth model when absent."""

    id: str
    species: str = "maize"
    leaves: int = 6
    height_m: float | None = None
    stem_diameter_m: float | None = None
    leaf_length_m: tuple[float, ...] | None = None
    leaf_width_m: tuple[float, ...] | None = None
    genotype: str = ""


@dataclass(frozen=True)
class SimSpec:
    """A whole spec: the rig, the plants and the session metadata written into every store."""

    rig: RigSpec
    plants: tuple[PlantSpec, ...]
    session: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (TOML-able; ``None`` dropped) — written into each store's config."""

        def clean(d: dict[str, Any]) -> dict[str, Any]:
            return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items() if v is not None}

        rig = clean(asdict(self.rig))
        if self.rig.sensor == "kinect_v2":  # fixed modes: parse_spec refuses the key (round trip)
            rig.pop("resolution", None)
        return {
            "rig": rig,
            "plants": [clean(asdict(p)) for p in self.plants],
            "session": dict(self.session),
        }


_SESSION_KEYS = ("campaign", "operator", "notes")


def _where(plant: str | None) -> str:
    return f" of plant {plant!r}" if plant else " in [rig]"


def _check_keys(table: dict[str, Any], allowed: set[str], section: str, plant: str | None = None) -> None:
    where = {"rig": " in [rig]", "plants": f" of plant {plant!r}", "top": " at the top level of the spec"}[section]
    for k in table:
        if k not in allowed:
            msg = f"unknown key {k!r}{where}; known keys: {', '.join(sorted(allowed))}"
            raise SpecError(msg)


def _num(v: Any, key: str, plant: str | None, *, positive: bool = True, allow_zero: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
        msg = f"{key}{_where(plant)} must be a number, got {v!r}"
        raise SpecError(msg)
    v = float(v)
    if positive and (v < 0 or (v == 0 and not allow_zero)):
        msg = f"{key}{_where(plant)} must be {'>= 0' if allow_zero else '> 0'}, got {v}"
        raise SpecError(msg)
    return v


def _int(v: Any, key: str, plant: str | None, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        msg = f"{key}{_where(plant)} must be an integer, got {v!r}"
        raise SpecError(msg)
    if not lo <= v <= hi:
        msg = f"{key}{_where(plant)} must be between {lo} and {hi}, got {v}"
        raise SpecError(msg)
    return v


def _choice(v: Any, key: str, choices: tuple[str, ...], plant: str | None) -> str:
    if v not in choices:
        msg = f"{key}{_where(plant)} must be one of {', '.join(choices)}, got {v!r}"
        raise SpecError(msg)
    return str(v)


def _parse_rig(t: dict[str, Any]) -> RigSpec:
    allowed = {f.name for f in fields(RigSpec)}
    _check_keys(t, allowed, "rig")
    kw: dict[str, Any] = {}
    for k, v in t.items():
        if k == "kind":
            kw[k] = _choice(v, k, RIG_KINDS, None)
        elif k == "sensor":
            kw[k] = _choice(v, k, SENSORS, None)
        elif k == "color_codec":
            kw[k] = _choice(v, k, ("jpeg", "lossless"), None)
        elif k in ("views", "fps"):
            kw[k] = _int(v, k, None, 1, 3600)
        elif k == "passes":
            kw[k] = _int(v, k, None, 1, 2)
        elif k == "seed":
            kw[k] = _int(v, k, None, 0, 2**63 - 1)
        elif k == "imu":
            if not isinstance(v, bool):
                msg = f"imu in [rig] must be true or false, got {v!r}"
                raise SpecError(msg)
            kw[k] = v
        elif k == "resolution":
            if not (isinstance(v, list) and len(v) == 2) or tuple(v) not in D435I_MODES:
                modes = ", ".join(f"[{w}, {h}]" for w, h in D435I_MODES)
                msg = f"resolution in [rig] must be one of {modes}, got {v!r}"
                raise SpecError(msg)
            kw[k] = (int(v[0]), int(v[1]))
        elif k in ("tilt_deg",):
            kw[k] = _num(v, k, None, positive=False)
            if not -90.0 <= kw[k] <= 90.0:
                msg = f"tilt_deg in [rig] must be between -90 and 90 (90 = looking straight down), got {v}"
                raise SpecError(msg)
        elif k in ("noise_scale", "axis_offset_m", "distance_m"):
            kw[k] = _num(v, k, None, allow_zero=True)
        else:
            kw[k] = _num(v, k, None)
    rig = RigSpec(**kw).resolved()
    if rig.sensor == "kinect_v2" and "resolution" in t:
        msg = "resolution in [rig] applies to the d435i only; the Kinect v2 has fixed 512x424 depth and 1920x1080 colour"
        raise SpecError(msg)
    if rig.passes != 1 and rig.kind != "row":
        msg = f"passes in [rig] applies to kind = \"row\" only (a platform driving the row there and back), got kind = {rig.kind!r}"
        raise SpecError(msg)
    if not 1.0 <= rig.imu_rate_hz <= 200.0:
        msg = f"imu_rate_hz in [rig] must be between 1 and 200 Hz (the VN-100's async rates), got {rig.imu_rate_hz}"
        raise SpecError(msg)
    if rig.depth_units_m * 65535 < 3.0:
        msg = f"depth_units_m in [rig] = {rig.depth_units_m} cannot encode 3 m in uint16; use >= 0.0001"
        raise SpecError(msg)
    return rig


def _parse_plant(t: dict[str, Any], index: int) -> PlantSpec:
    pid = t.get("id")
    if not isinstance(pid, str) or not pid:
        msg = f"[[plants]] entry {index + 1} needs an id (a non-empty string), got {pid!r}"
        raise SpecError(msg)
    allowed = {f.name for f in fields(PlantSpec)}
    _check_keys(t, allowed, "plants", pid)
    kw: dict[str, Any] = {"id": pid}
    for k, v in t.items():
        if k == "id":
            continue
        if k == "species":
            kw[k] = _choice(v, k, SPECIES, pid)
        elif k == "genotype":
            kw[k] = str(v)
        elif k == "leaves":
            kw[k] = _int(v, k, pid, 1, 24)
        elif k in ("leaf_length_m", "leaf_width_m"):
            if not isinstance(v, list) or not v:
                msg = f"{k} of plant {pid!r} must be a non-empty list of lengths in metres, got {v!r}"
                raise SpecError(msg)
            kw[k] = tuple(_num(x, f"{k}[{i}]", pid) for i, x in enumerate(v))
        else:
            kw[k] = _num(v, k, pid)
    p = PlantSpec(**kw)
    species_limits = {"maize": (3, 16), "sugar_beet": (4, 24)}[p.species]
    if not species_limits[0] <= p.leaves <= species_limits[1]:
        lo, hi = species_limits
        msg = f"leaves of plant {pid!r} must be between {lo} and {hi} for {p.species}, got {p.leaves}"
        raise SpecError(msg)
    for k in ("leaf_length_m", "leaf_width_m"):
        vals = getattr(p, k)
        if vals is not None and len(vals) != p.leaves:
            more = "more" if len(vals) > p.leaves else "fewer"
            msg = f"{k} of plant {pid!r} has {len(vals)} values, {more} than leaves = {p.leaves}; give one per leaf, bottom-up"
            raise SpecError(msg)
    if p.leaf_length_m and p.leaf_width_m:
        for i, (ln, w) in enumerate(zip(p.leaf_length_m, p.leaf_width_m, strict=True)):
            if w >= ln:
                msg = f"leaf_width_m[{i}] = {w} of plant {pid!r} is not smaller than its leaf_length_m = {ln}"
                raise SpecError(msg)
    if p.height_m is not None and not 0.03 <= p.height_m <= 2.5:
        msg = f"height_m of plant {pid!r} must be between 0.03 and 2.5 m, got {p.height_m}"
        raise SpecError(msg)
    if p.stem_diameter_m is not None and not 0.001 <= p.stem_diameter_m <= 0.05:
        msg = f"stem_diameter_m of plant {pid!r} must be between 0.001 and 0.05 m, got {p.stem_diameter_m}"
        raise SpecError(msg)
    return p


def parse_spec(doc: dict[str, Any]) -> SimSpec:
    """Validate a spec given as a dict (the parsed TOML)."""
    _check_keys(doc, {"rig", "plants", "session"}, "top")
    rig_t = doc.get("rig", {})
    if not isinstance(rig_t, dict):
        msg = "[rig] must be a table"
        raise SpecError(msg)
    rig = _parse_rig(rig_t)
    plants_t = doc.get("plants")
    if not isinstance(plants_t, list) or not plants_t:
        msg = "the spec needs at least one [[plants]] table"
        raise SpecError(msg)
    plants = tuple(_parse_plant(t, i) for i, t in enumerate(plants_t))
    if len(plants) > 127:
        msg = f"a spec holds at most 127 [[plants]] (per-pixel plant labels are int8), got {len(plants)}"
        raise SpecError(msg)
    ids = [p.id for p in plants]
    dup = {i for i in ids if ids.count(i) > 1}
    if dup:
        msg = f"plant ids must be unique; repeated: {', '.join(sorted(dup))}"
        raise SpecError(msg)
    session = doc.get("session", {})
    if not isinstance(session, dict):
        msg = "[session] must be a table"
        raise SpecError(msg)
    for k in session:
        if k not in _SESSION_KEYS:
            msg = f"unknown key {k!r} in [session]; known keys: {', '.join(_SESSION_KEYS)}"
            raise SpecError(msg)
    return SimSpec(rig=rig, plants=plants, session={k: str(v) for k, v in session.items()})


def load_spec(path: str | Path) -> SimSpec:
    """Read and validate a TOML spec file."""
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text())
    except FileNotFoundError:
        msg = f"spec file {p} does not exist"
        raise SpecError(msg) from None
    except tomllib.TOMLDecodeError as e:
        msg = f"spec file {p} is not valid TOML: {e}"
        raise SpecError(msg) from None
    return parse_spec(doc)
