"""Devices by URL, from a lazy registry (CONVENTIONS.md 2: pyserial ``serial_for_url``, python-can ``BACKENDS``).

A URL names the driver, the variant and the port::

    zaber:///dev/ttyUSB0?baud=115200&device=1&axis=1     a real device
    fake+zaber://?stall_after=3                          the driver against a protocol-speaking fake
    replay+vectornav:///path/transcript.bin?rate=0       recorded bytes served at their pace (rate=0: fast)
    realsense+file:///path/rec.db3                       a librealsense recording

Drivers are imported only when a URL asks for them, so a missing optional SDK fails only for its
own device, with a :class:`DeviceNotAvailableError` saying how to install it. Each driver class
implements ``from_url(url: DeviceURL)``: it validates its options (unknown ones are errors), asks
:mod:`phenorig.drivers.transports` for its transport and never opens a port itself.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import parse_qsl, unquote, urlsplit

from phenorig.drivers.errors import DeviceNotAvailableError, UnknownDeviceError

#: driver name -> "module:Class"; imported on first use.
BACKENDS: dict[str, str] = {
    "zaber": "phenorig.drivers.zaber:ZaberTurntable",
    "grbl": "phenorig.drivers.grbl:GrblTurntable",
    "vectornav": "phenorig.drivers.vectornav:VectorNavIMU",
    "nmea-ts": "phenorig.drivers.totalstation:TotalStation",
    "canimu": "phenorig.drivers.canimu:CanIMU",
    "realsense": "phenorig.drivers.realsense:RealSenseCamera",
    "kinect2": "phenorig.drivers.kinect2:Kinect2Camera",
}

#: URL prefixes that select a variant of a driver.
VARIANTS = ("fake", "replay", "file")


@dataclass(frozen=True)
class DeviceURL:
    """A parsed device URL; ``options`` are strings, validated by the driver that takes them."""

    raw: str
    driver: str
    variant: str  # "" (real device), "fake", "replay" or "file"
    host: str  # e.g. the CAN channel of canimu://can0, the serial of realsense://<serial>
    path: str  # e.g. /dev/ttyUSB0 or a recording's path
    options: dict[str, str] = field(default_factory=dict)

    def take_options(self, spec: dict[str, Any]) -> dict[str, Any]:
        """Return ``options`` converted with ``spec`` (name -> default); unknown names are errors.

        The type of each default converts the string (bool accepts 1/0/true/false/yes/no); a
        default of ``None`` keeps the string.
        """
        unknown = sorted(set(self.options) - set(spec))
        if unknown:
            msg = (
                f"unknown option(s) {', '.join(unknown)} in device URL {self.raw!r}; "
                f"{self.driver} takes: {', '.join(sorted(spec)) or 'no options'}"
            )
            raise UnknownDeviceError(msg)
        out: dict[str, Any] = {}
        for name, default in spec.items():
            if name not in self.options:
                out[name] = default
                continue
            text = self.options[name]
            try:
                out[name] = _convert(text, default)
            except ValueError:
                kind = type(default).__name__
                msg = f"option {name}={text!r} in device URL {self.raw!r} is not a valid {kind}"
                raise UnknownDeviceError(msg) from None
        return out

    @property
    def target(self) -> str:
        """The port or file this URL points at: the path, else the host."""
        return self.path or self.host


def _convert(text: str, default: Any) -> Any:
    if default is None or isinstance(default, str):
        return text
    if isinstance(default, bool):
        low = text.lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ValueError(text)
    return type(default)(text)


def parse_url(url: str) -> DeviceURL:
    """Split a device URL into driver, variant, host, path and options.

    Raises:
        UnknownDeviceError: no scheme, an unknown driver or variant, or a repeated option.
    """
    parts = urlsplit(url)
    scheme = parts.scheme.lower()
    if not scheme or "://" not in url:
        msg = f"device URL {url!r} has no scheme; write it as DRIVER://PORT, e.g. zaber:///dev/ttyUSB0"
        raise UnknownDeviceError(msg)
    variant, driver = "", scheme
    if "+" in scheme:
        head, tail = scheme.split("+", 1)
        if head in VARIANTS and head != "file":
            variant, driver = head, tail
        elif tail == "file":
            variant, driver = "file", head
        else:
            msg = f"device URL {url!r}: unknown variant in {scheme!r}; use fake+DRIVER, replay+DRIVER or DRIVER+file"
            raise UnknownDeviceError(msg)
    if driver not in BACKENDS:
        msg = f"device URL {url!r}: unknown driver {driver!r}; known drivers: {', '.join(sorted(BACKENDS))}"
        raise UnknownDeviceError(msg)
    options: dict[str, str] = {}
    for key, value in parse_qsl(parts.query, keep_blank_values=True):
        if key in options:
            msg = f"device URL {url!r} repeats option {key!r}"
            raise UnknownDeviceError(msg)
        options[key] = value
    return DeviceURL(
        raw=url, driver=driver, variant=variant, host=unquote(parts.netloc), path=unquote(parts.path), options=options
    )


def driver_class(driver: str) -> type:
    """Import and return the class registered for ``driver``.

    Raises:
        UnknownDeviceError: ``driver`` is not registered.
        DeviceNotAvailableError: the driver's module (or its SDK) cannot be imported.
    """
    try:
        target = BACKENDS[driver]
    except KeyError:
        msg = f"unknown driver {driver!r}; known drivers: {', '.join(sorted(BACKENDS))}"
        raise UnknownDeviceError(msg) from None
    module_name, class_name = target.split(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        msg = f"driver {driver!r} is not available: {exc}"
        raise DeviceNotAvailableError(msg) from exc
    return getattr(module, class_name)


def open_device(url: str, **kwargs: Any) -> Any:
    """Open the device a URL names; keyword arguments go to the driver's ``from_url``."""
    parsed = parse_url(url)
    return driver_class(parsed.driver).from_url(parsed, **kwargs)
