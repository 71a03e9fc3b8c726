"""Error tree of :mod:`phenorig.drivers` (CONVENTIONS.md 7, after python-can's ``can/exceptions.py``).

::

    DriverError
     ├── DeviceNotAvailableError      optional SDK or module missing; says how to install it
     ├── DeviceInitError              opening / configuring failed
     │    ├── UnknownDeviceError      URL scheme or option not known (also ValueError)
     │    ├── NotARecordingError      a camera recording that is missing or not a recording (ValueError)
     │    ├── CameraNotFoundError     no connected camera has that serial; lists those connected
     │    └── StreamModeError         a stream mode the camera lacks; lists the modes it has (ValueError)
     ├── DeviceIOError                reading / writing failed
     │    ├── DeviceDisconnectedError the port or USB device vanished; reconnect() may help
     │    └── NoValidDataError        only garbage for N seconds ("check baud rate")
     ├── DeviceTimeoutError           a wait ran out (also TimeoutError)
     ├── EndOfRecordingError          a recording played to its end (also EOFError)
     ├── RecordingWriteError          frames / calibration a recording writer cannot write (ValueError)
     ├── DeviceRejectedError          the device answered with its own error code
     └── ParseError                   bytes that are not a record (also ValueError, carries raw)
          └── ChecksumError           a record whose checksum does not match
"""

from __future__ import annotations


class DriverError(Exception):
    """Base of every error a driver raises."""


class DeviceNotAvailableError(DriverError, ImportError):
    """An optional SDK (pylibfreenect2, pyrealsense2, ...) is not installed."""


class DeviceInitError(DriverError):
    """The device could not be opened or configured."""


class UnknownDeviceError(DeviceInitError, ValueError):
    """A device URL names an unknown scheme or option."""


class DeviceIOError(DriverError, OSError):
    """Reading from or writing to the device failed."""


class DeviceDisconnectedError(DeviceIOError):
    """The device vanished (USB unplug, pty closed): ``reconnect()`` restores the stream."""


class NoValidDataError(DeviceIOError):
    """Nothing but garbage arrived for too long, typically a wrong baud rate."""


class DeviceTimeoutError(DriverError, TimeoutError):
    """A wait for the device ran out."""


class DeviceRejectedError(DriverError):
    """The device answered a command with its own error code (``RJ``, ``error:N``, ``$VNERR``)."""

    def __init__(self, msg: str, *, code: str | int | None = None, meaning: str = "") -> None:
        super().__init__(msg)
        self.code = code
        self.meaning = meaning


class ParseError(DriverError, ValueError):
    """Bytes that do not form a valid record; ``raw`` holds them."""

    def __init__(self, msg: str, raw: bytes = b"") -> None:
        super().__init__(msg)
        self.raw = raw


class ChecksumError(ParseError):
    """A record whose checksum does not match its payload."""


# --- cameras (drivers/realsense.py, drivers/kinect2.py, drivers/realsense_record.py) ---------------


class NotARecordingError(DeviceInitError, ValueError):
    """A file given as a camera recording is missing or is not one (names the file)."""


class CameraNotFoundError(DeviceInitError):
    """No connected camera has the serial number asked for (the message lists those connected)."""


class StreamModeError(DeviceInitError, ValueError):
    """A requested stream mode (size, rate, format) is not offered; the message lists the modes that are."""


class EndOfRecordingError(DriverError, EOFError):
    """A recording played to its end: no more frames will come (not a disconnect)."""


class RecordingWriteError(DriverError, ValueError):
    """``write_recording`` / ``write_archive`` got frames or calibration it cannot write."""


class MotionError(DriverError):
    """A turntable motion did not complete: stalled, interrupted, or stopped by an alarm."""

    def __init__(self, msg: str, *, code: str | int | None = None, position_deg: float = float("nan")) -> None:
        super().__init__(msg)
        self.code = code
        self.position_deg = position_deg


class HomingRequiredError(MotionError, DeviceRejectedError):
    """The axis has no reference position (Zaber ``WR``, GRBL alarm state): call ``home()`` first.

    Also a :class:`DeviceRejectedError` when the device refused a move for that reason.
    """

    def __init__(self, msg: str, *, code: str | int | None = None, position_deg: float = float("nan"),
                 meaning: str = "no reference position: home first") -> None:
        MotionError.__init__(self, msg, code=code, position_deg=position_deg)
        self.meaning = meaning
