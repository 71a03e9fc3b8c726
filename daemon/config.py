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
import os
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_type_hints

from phenorig.daemon.errors import ConfigError

DEFAULT_CONFIG_PATH = "/etc/phenorig/phenorig.toml"
DEFAULT_SOCKET = "/run/phenorig/control.sock"
ENV_PREFIX = "PHENORIG_"
_DEVICE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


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

    def validate(self, key: str) -> None:
        if self.kind not in ("turntable", "continuous"):
            _fail(f"{key}.kind", f"{self.kind!r} is not a session kind; use 'turntable' or 'continuous'")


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

    def validate(self, key: str) -> None:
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

    #: per-stream queue bound, in samples; ~4 s of 30 Hz frames for cameras
    camera_queue: int = 120
    #: ... and at most this many MB of raw frames per camera queue (RSS stays bounded, issue 6 bench)
    camera_queue_mb: float = 400.0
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
        out: dict[str, Any] = {name: dataclasses.asdict(getattr(self, name)) for name in _SECTIONS}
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


def _coerce(key: str, value: Any, typ: Any) -> Any:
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
