"""The daemon's configuration: frozen dataclasses, loaded from TOML, layered, validated (CONVENTIONS.md 9).

One source order, highest first: explicit overrides (command-line flags) > environment
(``PHENORIG_<SECTION>_<KEY>``, e.g. ``PHENORIG_DAEMON_DATA_ROOT``, ``PHENORIG_DEVICES_D435I``) >
the TOML file > the defaults below. The resolved config round-trips through :meth:`Config.to_dict`
and is written into every session store, so a recording says how it was made.

Defaults follow the rigs of the seed papers: 60 stops of 6 deg per turntable revolution
(seed 001 §2.1: photos every 6 deg, 60 views); a D435i at 1280x720 @ 30 Hz (seed 003 §2.1).

Every invalid value raises :class:`~phenorig.daemon.errors.ConfigError` naming its dotted key.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
import typing
from typing import Any, get_type_hints

from phenorig.daemon.errors import ConfigError

DEFAULT_CONFIG_PATH = "/etc/phenorig/phenorig.toml"
DEFAULT_SOCKET = "/run/phenorig/control.sock"
ENV_PREFIX = "PHENORIG_"
_DEVICE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
#: plant ids and campaigns become path components and output names (session.validate_name)
SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}$")
SITE_AXES = ("ENU", "NEU")


def _fail(key: str, problem: str) -> None:
    msg = f"config key {key!r}: {problem}"
    raise ConfigError(msg, key=key)


@dataclass(frozen=True)
class DaemonSection:
    """Where recordings go and how the daemon is reached."""

    data_root: str = "/var/lib/phenorig"
    socket: str = DEFAULT_SOCKET
    socket_mode: int = 0o660
    socket_group: str = "phenorig"
    #: refuse a session below this much free space, stop a running one when it falls below
    min_free_gb: float = 2.0
    disk_check_interval_s: float = 2.0
    #: main-loop period; the watchdog is fed from this loop only (issue 6: "only while healthy")
    loop_interval_s: float = 0.2
    #: enables the ``debug.block`` control request (tests of the watchdog); never in production
    debug_requests: bool = False

    def validate(self, key: str) -> None:
        if not self.data_root:
            _fail(f"{key}.data_root", "must not be empty; give the directory sessions are written to")
        if not self.socket:
            _fail(f"{key}.socket", "must not be empty; e.g. /run/phenorig/control.sock")
        if not 0 <= self.socket_mode <= 0o777:
            _fail(f"{key}.socket_mode", f"{self.socket_mode!r} is not a file mode (0..0o777, e.g. 0o660)")
        if self.min_free_gb < 0:
            _fail(f"{key}.min_free_gb", "must be >= 0")
        if self.disk_check_interval_s <= 0:
            _fail(f"{key}.disk_check_interval_s", "must be > 0")
        if not 0 < self.loop_interval_s <= 5:
            _fail(f"{key}.loop_interval_s", "must be in (0, 5] s")


@dataclass(frozen=True)
class SessionSection:
    """Defaults of a session's metadata and kind; a request overrides each."""

    kind: str = "turntable"
    campaign: str = "default"
    operator: str = ""
    genotype: str = ""
    notes: str = ""
    #: a row (continuous, moving platform) session: the plant ids in order along the row, as the
    #: analysis names the plants it splits off the row (metadata ``plants``); empty on a turntable
    plants: tuple[str, ...] = ()
    #: optional genotype per entry of ``plants`` (same length), metadata ``genotypes``
    genotypes: tuple[str, ...] = ()

    def validate(self, key: str) -> None:
        if self.kind not in ("turntable", "continuous"):
            _fail(f"{key}.kind", f"{self.kind!r} is not a session kind; use 'turntable' or 'continuous'")
        validate_plants(self.plants, self.genotypes, key)


def plant_list_problem(plants: tuple[str, ...], genotypes: tuple[str, ...]) -> tuple[str, str] | None:
    """(key, problem) of a row's plant list, or None: safe, unique ids; genotypes empty or one per plant."""
    seen: set[str] = set()
    for i, pid in enumerate(plants):
        if not isinstance(pid, str) or not SAFE_NAME.match(pid) or ".." in pid:
            return "plants", (f"entry {i + 1} ({pid!r}) is not a plant id: use 1-64 letters, digits, '_', '.', '+', '-', "
                              "starting with a letter or digit, e.g. plants = [\"A1\", \"A2\"]")
        if pid in seen:
            return "plants", f"plant {pid!r} is listed twice; every plant along the row needs its own id"
        seen.add(pid)
    if genotypes and len(genotypes) != len(plants):
        return "genotypes", (f"has {len(genotypes)} entries for {len(plants)} plants; give one genotype per plant, "
                             "in the order of plants (\"\" for unknown), or leave genotypes out")
    return None


def validate_plants(plants: tuple[str, ...], genotypes: tuple[str, ...], key: str = "session") -> None:
    problem = plant_list_problem(plants, genotypes)
    if problem is not None:
        _fail(f"{key}.{problem[0]}", problem[1])


def _rotation_rpy_deg(roll: float, pitch: float, yaw: float) -> list[list[float]]:
    """R = Rz(yaw) Ry(pitch) Rx(roll), the convention of analysis/reconstruct/platform.py."""
    cr, sr = math.cos(math.radians(roll)), math.sin(math.radians(roll))
    cp, sp = math.cos(math.radians(pitch)), math.sin(math.radians(pitch))
    cy, sy = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
    return [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]


@dataclass(frozen=True)
class PlatformSection:
    """Moving-platform geometry (seed 003 §2.1, seed 004 §2.1): what turns a total-station prism
    track and an IMU attitude into camera poses (analysis/reconstruct/platform.py,
    ``cam2world = [R_wb R_bc | p_prism + R_wb (c_b - prism_b)]``).

    Platform frame: x forward, y left, z up, origin at the reference point on the ground.
    ``prism_lever_m`` is the prism's position in it; the depth camera's pose on the platform is
    either ``cam2platform`` (4x4, row-major; camera axes x right, y down, z forward) or
    ``camera_lever_m`` + ``boresight_rpy_deg`` (roll, pitch, yaw; R = Rz Ry Rx). ``site_axes``
    says how the total station's site grid maps to a right-handed world ("ENU", or "NEU" for a
    grid with mirrored northing / easting). All empty on a turntable rig.
    """

    prism_lever_m: tuple[float, ...] = ()
    cam2platform: tuple[float, ...] = ()
    camera_lever_m: tuple[float, ...] = ()
    boresight_rpy_deg: tuple[float, ...] = ()
    site_axes: str = "ENU"

    def __post_init__(self) -> None:
        # to_dict() writes the lever arm / boresight form together with the cam2platform it implies
        # (what the analysis reads); reading that back keeps the one source form, so it round-trips
        if self.cam2platform and self.camera_lever_m and self.boresight_rpy_deg and len(self.cam2platform) == 16:
            derived = PlatformSection(camera_lever_m=self.camera_lever_m, boresight_rpy_deg=self.boresight_rpy_deg).matrix()
            if derived is not None and all(abs(a - b) <= 1e-9 for a, b in zip(self.cam2platform, [x for r in derived for x in r], strict=True)):
                object.__setattr__(self, "cam2platform", ())

    @property
    def configured(self) -> bool:
        return bool(self.prism_lever_m)

    def matrix(self) -> list[list[float]] | None:
        """The depth camera -> platform transform (4x4 nested list), from whichever form is given."""
        if self.cam2platform:
            v = self.cam2platform
            return [list(v[r * 4 : r * 4 + 4]) for r in range(4)]
        if self.camera_lever_m and self.boresight_rpy_deg:
            rot = _rotation_rpy_deg(*self.boresight_rpy_deg)
            t = self.camera_lever_m
            return [[*rot[0], t[0]], [*rot[1], t[1]], [*rot[2], t[2]], [0.0, 0.0, 0.0, 1.0]]
        return None

    def to_dict(self) -> dict[str, Any]:
        """The keys the analysis reads (``prism_lever_m``, ``cam2platform`` 4x4, ``site_axes``),
        plus the lever arm / boresight form when that is how it was given; unset keys are left out."""
        out: dict[str, Any] = {}
        if self.prism_lever_m:
            out["prism_lever_m"] = list(self.prism_lever_m)
        m = self.matrix()
        if m is not None:
            out["cam2platform"] = m
        if self.camera_lever_m:
            out["camera_lever_m"] = list(self.camera_lever_m)
        if self.boresight_rpy_deg:
            out["boresight_rpy_deg"] = list(self.boresight_rpy_deg)
        out["site_axes"] = self.site_axes
        return out

    def validate(self, key: str) -> None:  # noqa: C901 - one check per key
        for name, n in (("prism_lever_m", 3), ("camera_lever_m", 3), ("boresight_rpy_deg", 3), ("cam2platform", 16)):
            v = getattr(self, name)
            if v and (len(v) != n or not all(math.isfinite(x) for x in v)):
                what = "16 numbers (a 4x4 matrix, row-major or as 4 rows)" if n == 16 else f"{n} numbers"
                _fail(f"{key}.{name}", f"must be {what}, got {list(v)!r}")
        if self.site_axes not in SITE_AXES:
            _fail(f"{key}.site_axes", f"{self.site_axes!r}: use 'ENU' (x easting, y northing) or 'NEU' (a grid with mirrored axes)")
        if bool(self.camera_lever_m) != bool(self.boresight_rpy_deg):
            missing = "boresight_rpy_deg" if self.camera_lever_m else "camera_lever_m"
            _fail(f"{key}.{missing}", "camera_lever_m and boresight_rpy_deg go together; give both, or cam2platform instead")
        has_pose = bool(self.cam2platform) or bool(self.camera_lever_m)
        if has_pose and not self.prism_lever_m:
            _fail(f"{key}.prism_lever_m", "missing: give the prism's position on the platform [x, y, z] m (x forward, y left, z up)")
        if self.prism_lever_m and not has_pose:
            _fail(f"{key}.cam2platform", "missing: give the depth camera's pose on the platform as cam2platform (4x4) "
                  "or camera_lever_m + boresight_rpy_deg")
        if self.cam2platform:
            m = self.cam2platform
            if any(abs(a - b) > 1e-6 for a, b in zip(m[12:], (0.0, 0.0, 0.0, 1.0), strict=True)):
                _fail(f"{key}.cam2platform", f"last row must be [0, 0, 0, 1], got {list(m[12:])}")
            rows = [m[0:3], m[4:7], m[8:11]]
            for i in range(3):
                for j in range(3):
                    dot = sum(rows[i][k] * rows[j][k] for k in range(3))
                    if abs(dot - (1.0 if i == j else 0.0)) > 1e-3:
                        _fail(f"{key}.cam2platform", "the upper-left 3x3 is not a rotation (rows must be orthonormal); "
                              "check the matrix is row-major and in metres")
            det = (rows[0][0] * (rows[1][1] * rows[2][2] - rows[1][2] * rows[2][1])
                   - rows[0][1] * (rows[1][0] * rows[2][2] - rows[1][2] * rows[2][0])
                   + rows[0][2] * (rows[1][0] * rows[2][1] - rows[1][1] * rows[2][0]))
            if det < 0:
                _fail(f"{key}.cam2platform", "the rotation is a reflection (determinant -1); check the axis signs")
            if self.camera_lever_m:
                derived = PlatformSection(camera_lever_m=self.camera_lever_m, boresight_rpy_deg=self.boresight_rpy_deg).matrix()
                assert derived is not None
                if any(abs(a - b) > 1e-6 for a, b in zip(self.cam2platform, [x for r in derived for x in r], strict=True)):
                    _fail(f"{key}.cam2platform", "disagrees with camera_lever_m + boresight_rpy_deg; give one of the two forms")


@dataclass(frozen=True)
class TurntableSection:
    """Step-and-shoot: ``stops`` stops of ``step_deg`` each (seed 001: 60 x 6 deg)."""

    stops: int = 60
    step_deg: float = 6.0
    start_deg: float = 0.0
    settle_s: float = 0.5
    frames_per_stop: int = 1
    move_timeout_s: float = 30.0
    capture_timeout_s: float = 10.0
    #: "auto": home when the turntable says it needs it; "always"; "never"
    home: str = "auto"
    #: the plate's ChArUco board, so the analysis can calibrate the rotation axis from the views
    #: themselves (issue 7, 3); ``charuco_squares = []`` when the plate carries none. Without it the
    #: axis is estimated from the data, which is less exact on a rotationally symmetric pot.
    charuco_squares: tuple[int, ...] = ()
    charuco_square_m: float = 0.0
    charuco_marker_m: float = 0.0
    charuco_dictionary: str = "DICT_4X4_50"

    def validate(self, key: str) -> None:
        self._validate_board(key)
        if self.stops < 1:
            _fail(f"{key}.stops", "must be >= 1")
        if self.step_deg == 0:
            _fail(f"{key}.step_deg", "must not be 0")
        if self.settle_s < 0:
            _fail(f"{key}.settle_s", "must be >= 0")
        if self.frames_per_stop < 1:
            _fail(f"{key}.frames_per_stop", "must be >= 1")
        if self.move_timeout_s <= 0 or self.capture_timeout_s <= 0:
            _fail(f"{key}.move_timeout_s", "timeouts must be > 0")
        if self.home not in ("auto", "always", "never"):
            _fail(f"{key}.home", f"{self.home!r}: use 'auto', 'always' or 'never'")

    def _validate_board(self, key: str) -> None:
        if not self.charuco_squares:
            return
        if len(self.charuco_squares) != 2 or min(self.charuco_squares) < 2:
            _fail(f"{key}.charuco_squares", f"{list(self.charuco_squares)}: give the board's squares as [nx, ny], each >= 2")
        if not 0 < self.charuco_marker_m < self.charuco_square_m:
            _fail(f"{key}.charuco_marker_m", f"need 0 < charuco_marker_m < charuco_square_m (got {self.charuco_marker_m} and "
                  f"{self.charuco_square_m}); both are side lengths in metres, e.g. 0.037 and 0.05")
        if not re.fullmatch(r"DICT_\w+", self.charuco_dictionary):
            _fail(f"{key}.charuco_dictionary", f"{self.charuco_dictionary!r} is not an OpenCV ArUco dictionary name, e.g. DICT_4X4_50")

    def board(self) -> dict[str, Any] | None:
        """The board in the analysis' form (``CharucoBoard.from_dict``), None without one."""
        if not self.charuco_squares:
            return None
        nx, ny = self.charuco_squares
        return {"squares_x": nx, "squares_y": ny, "square_length_m": self.charuco_square_m,
                "marker_length_m": self.charuco_marker_m, "dictionary": self.charuco_dictionary}


@dataclass(frozen=True)
class ContinuousSection:
    """Continuous recording: turntable at ``speed_deg_s`` (0: platform, no rotation) until a limit."""

    speed_deg_s: float = 10.0
    #: 0 means no limit of that kind; a session on recordings also ends when they end
    duration_s: float = 36.0
    frames: int = 0
    turntable_poll_hz: float = 10.0

    def validate(self, key: str) -> None:
        if self.duration_s < 0:
            _fail(f"{key}.duration_s", "must be >= 0 (0: no time limit)")
        if self.frames < 0:
            _fail(f"{key}.frames", "must be >= 0 (0: no frame limit)")
        if not 0 < self.turntable_poll_hz <= 200:
            _fail(f"{key}.turntable_poll_hz", "must be in (0, 200]")


@dataclass(frozen=True)
class RecorderSection:
    """Queues between readers and store writers (issue 6: nothing dropped silently)."""

    #: per-camera queue bound, in framesets: 4 s of 30 Hz frames
    camera_queue: int = 120
    #: ... and at most this many MB of raw frames queued over *all* cameras together (RSS stays
    #: bounded, issue 6 bench); shared, so the camera whose encoder falls behind may use what the
    #: others do not (each camera can always queue 4 framesets)
    camera_queue_mb: float = 800.0
    stream_queue: int = 20000
    flush_interval_s: float = 1.0
    color_codec: str = "jpeg"
    jpeg_quality: int = 90

    def validate(self, key: str) -> None:
        if self.camera_queue < 1:
            _fail(f"{key}.camera_queue", "must be >= 1")
        if self.camera_queue_mb <= 0:
            _fail(f"{key}.camera_queue_mb", "must be > 0")
        if self.stream_queue < 1:
            _fail(f"{key}.stream_queue", "must be >= 1")
        if self.flush_interval_s <= 0:
            _fail(f"{key}.flush_interval_s", "must be > 0")
        if self.color_codec not in ("jpeg", "lossless"):
            _fail(f"{key}.color_codec", f"{self.color_codec!r}: use 'jpeg' or 'lossless'")
        if not 1 <= self.jpeg_quality <= 100:
            _fail(f"{key}.jpeg_quality", "must be in 1..100")


@dataclass(frozen=True)
class SupervisorSection:
    """Reader supervision: reconnect with exponential back-off, restart readers stuck in a call."""

    backoff_initial_s: float = 0.5
    backoff_max_s: float = 10.0
    #: consecutive failed reconnects before a device is ``failed`` (it is still retried, slowly)
    max_attempts: int = 10
    #: a reader inside one driver call for longer than this is declared stuck and restarted
    stuck_timeout_s: float = 10.0
    read_timeout_s: float = 0.5
    #: no record for this long marks a streaming device ``degraded``
    silence_s: float = 3.0

    def validate(self, key: str) -> None:
        if self.backoff_initial_s <= 0 or self.backoff_max_s < self.backoff_initial_s:
            _fail(f"{key}.backoff_max_s", "need 0 < backoff_initial_s <= backoff_max_s")
        if self.max_attempts < 1:
            _fail(f"{key}.max_attempts", "must be >= 1")
        if self.read_timeout_s <= 0 or self.stuck_timeout_s <= self.read_timeout_s:
            _fail(f"{key}.stuck_timeout_s", "need 0 < read_timeout_s < stuck_timeout_s")
        if self.silence_s <= 0:
            _fail(f"{key}.silence_s", "must be > 0")


_SECTIONS: dict[str, type] = {
    "daemon": DaemonSection,
    "session": SessionSection,
    "turntable": TurntableSection,
    "continuous": ContinuousSection,
    "recorder": RecorderSection,
    "supervisor": SupervisorSection,
    "platform": PlatformSection,
}


@dataclass(frozen=True)
class Config:
    """The resolved configuration. ``devices`` maps a device name to its URL (drivers/registry.py)."""

    daemon: DaemonSection = field(default_factory=DaemonSection)
    session: SessionSection = field(default_factory=SessionSection)
    turntable: TurntableSection = field(default_factory=TurntableSection)
    continuous: ContinuousSection = field(default_factory=ContinuousSection)
    recorder: RecorderSection = field(default_factory=RecorderSection)
    supervisor: SupervisorSection = field(default_factory=SupervisorSection)
    platform: PlatformSection = field(default_factory=PlatformSection)
    devices: Mapping[str, str] = field(default_factory=dict)
    #: where the file layer came from ("" when none); not part of to_dict()
    source: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        for name in _SECTIONS:
            getattr(self, name).validate(name)
        object.__setattr__(self, "devices", dict(self.devices))
        for name, url in self.devices.items():
            validate_device(name, url)

    @property
    def min_free_bytes(self) -> int:
        return int(self.daemon.min_free_gb * 1e9)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (TOML/JSON-able) of every value; :func:`from_dict` inverts it."""
        out: dict[str, Any] = {}
        for name in _SECTIONS:
            section = getattr(self, name)
            if hasattr(section, "to_dict"):
                out[name] = section.to_dict()
            else:
                out[name] = {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(section).items()}
        out["devices"] = dict(self.devices)
        return out

    def replace(self, **sections: Any) -> Config:
        """A copy with some sections or ``devices`` replaced (values: dataclasses or dicts of overrides)."""
        return from_dict(merge(self.to_dict(), sections), source=self.source)


def validate_device(name: str, url: str) -> None:
    """Device names are store group names: letters, digits, ``_.-``; URLs must name a scheme."""
    key = f"devices.{name}"
    if not _DEVICE_NAME.match(name):
        _fail(key, "a device name is 1-64 letters, digits, '_', '.' or '-' and starts with a letter or digit")
    if not isinstance(url, str) or "://" not in url:
        _fail(key, f"{url!r} is not a device URL; write DRIVER://PORT, e.g. zaber:///dev/phenorig/turntable")


def _flatten(value: Any) -> list[Any]:
    out: list[Any] = []
    for v in value:
        if isinstance(v, list | tuple):
            out.extend(_flatten(v))
        else:
            out.append(v)
    return out


def _coerce_tuple(key: str, value: Any, item: Any) -> tuple[Any, ...]:
    """A TOML array (nested arrays are flattened: a 4x4 matrix as 4 rows), or a comma-separated
    string (environment variables: ``PHENORIG_PLATFORM_PRISM_LEVER_M="0.1,0,1.5"``)."""
    if isinstance(value, str):
        value = [v.strip() for v in value.split(",")] if value.strip() else []
    if not isinstance(value, list | tuple):
        _fail(key, f"{value!r} is not a list; write e.g. {key.rsplit('.', 1)[-1]} = [...]")
    return tuple(_coerce(f"{key}[{i}]", v, item) for i, v in enumerate(_flatten(value)))


def _coerce(key: str, value: Any, typ: Any) -> Any:
    if typing.get_origin(typ) is tuple:
        return _coerce_tuple(key, value, typing.get_args(typ)[0])
    if typ is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("1", "true", "yes", "on", "0", "false", "no", "off"):
            return value.lower() in ("1", "true", "yes", "on")
        _fail(key, f"{value!r} is not a boolean (true/false)")
    if typ is int:
        if isinstance(value, bool):
            _fail(key, f"{value!r} is not an integer")
        if isinstance(value, int):
            return value
        if isinstance(value, str):
            try:
                return int(value, 0)
            except ValueError:
                _fail(key, f"{value!r} is not an integer")
        _fail(key, f"{value!r} is not an integer")
    if typ is float:
        if isinstance(value, bool):
            _fail(key, f"{value!r} is not a number")
        if isinstance(value, int | float):
            return float(value)
        if isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                _fail(key, f"{value!r} is not a number")
        _fail(key, f"{value!r} is not a number")
    if typ is str:
        if isinstance(value, str):
            return value
        _fail(key, f"{value!r} is not a string")
    return value


def _section_from_dict(name: str, data: Any) -> Any:
    cls = _SECTIONS[name]
    if not isinstance(data, Mapping):
        _fail(name, f"must be a table, got {type(data).__name__}")
    hints = get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        _fail(f"{name}.{unknown[0]}", f"unknown key; [{name}] takes: {', '.join(sorted(names))}")
    kwargs = {k: _coerce(f"{name}.{k}", v, hints[k]) for k, v in data.items()}
    return cls(**kwargs)


def from_dict(data: Mapping[str, Any], *, source: str = "") -> Config:
    """Build and validate a :class:`Config`; unknown sections and keys are errors naming the key."""
    unknown = sorted(set(data) - set(_SECTIONS) - {"devices"})
    if unknown:
        _fail(unknown[0], f"unknown section; known: {', '.join([*_SECTIONS, 'devices'])}")
    kwargs: dict[str, Any] = {name: _section_from_dict(name, data[name]) for name in _SECTIONS if name in data}
    devices = data.get("devices", {})
    if not isinstance(devices, Mapping):
        _fail("devices", "must be a table of NAME = URL")
    return Config(**kwargs, devices={str(k): v for k, v in devices.items()}, source=source)


def merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """Deep merge of nested dicts: values of ``over`` win; dataclass values are turned into dicts."""
    out = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in base.items()}
    for k, v in over.items():
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            v = dataclasses.asdict(v)
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out


def env_layer(environ: Mapping[str, str] | None = None) -> dict[str, Any]:
    """Overrides from ``PHENORIG_<SECTION>_<KEY>`` variables (``PHENORIG_DEVICES_<NAME>`` adds a device).

    Unknown keys of a known section are errors; variables that match no section (``PHENORIG_DEBUG``)
    belong to someone else and are left alone.
    """
    environ = os.environ if environ is None else environ
    out: dict[str, Any] = {}
    for var, value in environ.items():
        if not var.startswith(ENV_PREFIX):
            continue
        rest = var[len(ENV_PREFIX) :].lower()
        for section in [*_SECTIONS, "devices"]:
            if rest.startswith(section + "_") and len(rest) > len(section) + 1:
                out.setdefault(section, {})[rest[len(section) + 1 :]] = value
                break
    return out


def load_file(path: str | Path) -> dict[str, Any]:
    """Parse a TOML config file into a dict (not yet validated)."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        msg = f"config file {p} does not exist; copy systemd/phenorig.example.toml there or pass --config"
        raise ConfigError(msg, key="") from None
    except tomllib.TOMLDecodeError as exc:
        msg = f"config file {p} is not valid TOML: {exc}"
        raise ConfigError(msg, key="") from None


def load(
    path: str | Path | None = None,
    *,
    overrides: Mapping[str, Any] | None = None,
    environ: Mapping[str, str] | None = None,
) -> Config:
    """Resolve the layered config: ``overrides`` > environment > file at ``path`` (if any) > defaults."""
    data: dict[str, Any] = load_file(path) if path else {}
    data = merge(data, env_layer(environ))
    if overrides:
        data = merge(data, overrides)
    try:
        return from_dict(data, source=str(path or ""))
    except ConfigError as exc:
        where = f" (from {path}, environment {ENV_PREFIX}* and command line)" if path else ""
        raise ConfigError(f"{exc}{where}", key=exc.key) from None


def dumps_toml(config: Config) -> str:
    """The config as TOML text (the inverse of :func:`load` for what :meth:`Config.to_dict` holds)."""
    lines: list[str] = []
    for section, values in config.to_dict().items():
        lines.append(f"[{section}]")
        for k, v in values.items():
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
        lines.append("")
    return "\n".join(lines)


def _toml_key(k: str) -> str:
    return k if re.match(r"^[A-Za-z0-9_-]+$", k) else '"' + k.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _toml_value(v: Any) -> str:
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    s = str(v).replace("\\", "\\\\").replace('"', '\\"')
    return f'"{s}"'


def parse_device_args(items: list[str] | None) -> dict[str, str]:
    """``--device NAME=URL`` flags as a ``devices`` mapping (a repeated name is an error)."""
    out: dict[str, str] = {}
    for item in items or []:
        name, sep, url = item.partition("=")
        name = name.strip()
        if not sep or not name or not url:
            msg = f"--device {item!r}: write NAME=URL, e.g. --device turntable=fake+zaber://"
            raise ConfigError(msg, key="devices")
        if name in out:
            msg = f"--device {name} is given twice"
            raise ConfigError(msg, key=f"devices.{name}")
        validate_device(name, url)
        out[name] = url
    return out
