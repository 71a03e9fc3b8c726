"""The small ABCs every device driver implements (CONVENTIONS.md 1, after python-can's ``BusABC``).

The base class owns what all drivers share — host timestamping, the timeout loop, statistics,
idempotent ``close()`` and the context-manager protocol — so a subclass only talks protocol.

Records are frozen dataclasses that declare their store schema in ``FIELDS`` (field name ->
(numpy dtype, per-sample shape)) and give their values with :meth:`Record.to_fields`, so the
daemon writes any device's records into a store stream without knowing the device.
"""

from __future__ import annotations

import time
import warnings
from abc import ABC, abstractmethod
from collections import Counter
from dataclasses import dataclass
from typing import Any, ClassVar

from phenorig.drivers.errors import DeviceTimeoutError


def host_now_ns() -> int:
    """Host monotonic clock in integer nanoseconds: the time base of every sample (CONVENTIONS.md 6)."""
    return time.monotonic_ns()


@dataclass(frozen=True)
class Record:
    """One timestamped sample from a device.

    ``t_host_ns`` is the host monotonic clock when the bytes arrived; ``t_device_ns`` is the
    device's own clock (-1 when it has none); ``seq`` its sequence number (-1 when none).
    """

    FIELDS: ClassVar[dict[str, tuple[str, tuple[int, ...]]]] = {}

    t_host_ns: int

    def to_fields(self) -> dict[str, Any]:
        """Values for every name in ``FIELDS`` (plus ``t_host_ns``), ready for a store stream."""
        return {"t_host_ns": self.t_host_ns, **{name: getattr(self, name) for name in self.FIELDS}}


class Device(ABC):
    """A device opened from a URL (see :mod:`phenorig.drivers.registry`)."""

    kind: ClassVar[str] = "device"  # "turntable" | "imu" | "totalstation" | "camera"

    def __init__(self, url: str) -> None:
        self.url = url
        self.counters: Counter[str] = Counter()
        self._closed = False

    @classmethod
    @abstractmethod
    def from_url(cls, url: Any, **kwargs: Any) -> Device:
        """Open the device a parsed :class:`~phenorig.drivers.registry.DeviceURL` names."""

    def stats(self) -> dict[str, int]:
        """Counters: records, checksum_errors, bytes_skipped, drops, reconnects, timeouts, ..."""
        return dict(self.counters)

    def reconnect(self, *, attempts: int = 5, backoff_s: float = 0.5) -> None:
        """Re-open the link after a :class:`DeviceDisconnectedError`, with exponential back-off."""
        raise NotImplementedError(f"{type(self).__name__} cannot reconnect")

    def close(self) -> None:
        """Release the device; safe to call more than once."""
        if self._closed:
            return
        self._closed = True
        self._close()

    def _close(self) -> None:  # noqa: B027 - optional hook
        """Subclass hook: release the transport."""

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> Device:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        if not getattr(self, "_closed", True):
            warnings.warn(f"{type(self).__name__} {self.url!r} was not closed", ResourceWarning, stacklevel=2)


class StreamingDevice(Device):
    """A device that streams records on its own (IMU, total station).

    ``read(timeout)`` owns the timeout loop and returns every record that arrived, possibly none;
    subclasses implement ``_read_internal(timeout)``, which returns after at most ``timeout``.
    """

    record_type: ClassVar[type[Record]] = Record

    def read(self, timeout: float = 1.0) -> list[Record]:
        """Records that arrived within ``timeout`` seconds (an empty list when none did)."""
        deadline = time.monotonic() + timeout
        out: list[Record] = []
        while True:
            remaining = deadline - time.monotonic()
            out.extend(self._read_internal(max(remaining, 0.0)))
            if out or remaining <= 0:
                break
        self.counters["records"] += len(out)
        return out

    def read_one(self, timeout: float = 1.0) -> Record:
        """The next record; raises :class:`DeviceTimeoutError` when none arrives in time."""
        records = self.read(timeout)
        if not records:
            msg = f"no record from {self.url} within {timeout:.1f} s"
            raise DeviceTimeoutError(msg)
        return records[0]

    @abstractmethod
    def _read_internal(self, timeout: float) -> list[Record]:
        """Parse what arrives within ``timeout`` seconds; return the complete records."""
