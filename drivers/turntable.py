"""One turntable interface over two protocols (Zaber ASCII rotary stages, GRBL 1.1 CNC shields).

The daemon's step-and-shoot session calls ``home()`` once, then ``move_to(angle)`` and
``wait_idle()`` per stop; a continuous session calls ``rotate(deg_per_s)`` and ``stop()``. Every
position the device reports becomes a :class:`TurntableSample` with its host arrival time, kept in
a bounded buffer that :meth:`Turntable.drain_samples` hands to the recorder (the angle trace of a
move, not only its end point).
"""

from __future__ import annotations

import collections
import math
import time
from abc import abstractmethod
from dataclasses import dataclass
from typing import ClassVar

from phenorig.drivers.base import Device, Record
from phenorig.drivers.errors import DeviceTimeoutError, MotionError


@dataclass(frozen=True)
class TurntableSample(Record):
    """A reported axis position (store stream ``turntable``).

    ``angle_deg`` is the reported position, ``commanded_deg`` the last commanded target (NaN during
    continuous rotation and before any move), ``busy`` whether the axis was moving.
    """

    FIELDS: ClassVar[dict[str, tuple[str, tuple[int, ...]]]] = {
        "angle_deg": ("f8", ()),
        "commanded_deg": ("f8", ()),
        "busy": ("bool", ()),
    }

    angle_deg: float
    commanded_deg: float = math.nan
    busy: bool = False
    flags: str = ""


@dataclass(frozen=True)
class MotionLimits:
    """Motion parameters a driver applies (deg/s, deg/s^2) and its stall watchdog.

    ``stall_s``: a busy axis whose position changes by less than ``stall_tol_deg`` for this long
    is declared stalled (open-loop steppers never report a stall themselves).
    """

    speed_deg_s: float = 30.0
    accel_deg_s2: float = 60.0
    stall_s: float = 2.0
    stall_tol_deg: float = 0.01
    poll_s: float = 0.02


class Turntable(Device):
    """Common API of the turntable drivers; subclasses talk protocol."""

    kind: ClassVar[str] = "turntable"

    def __init__(self, url: str, limits: MotionLimits) -> None:
        super().__init__(url)
        self.limits = limits
        self.commanded_deg = math.nan
        self._samples: collections.deque[TurntableSample] = collections.deque(maxlen=100_000)

    # --- the API ------------------------------------------------------------------------------

    @abstractmethod
    def home(self, timeout: float = 60.0) -> TurntableSample:
        """Find the reference position and wait until idle there."""

    @abstractmethod
    def move_to(self, deg: float) -> None:
        """Start an absolute move (returns at once; :meth:`wait_idle` waits)."""

    @abstractmethod
    def move_by(self, deg: float) -> None:
        """Start a relative move."""

    @abstractmethod
    def rotate(self, deg_per_s: float) -> None:
        """Rotate continuously at ``deg_per_s`` (sign = direction) until :meth:`stop`."""

    @abstractmethod
    def stop(self) -> TurntableSample:
        """Decelerate to a stop, keep the position reference, wait until idle."""

    @abstractmethod
    def position(self) -> TurntableSample:
        """Ask the device for its position now."""

    @abstractmethod
    def needs_homing(self) -> bool:
        """True if the axis has no reference position (moves would be rejected or meaningless)."""

    def wait_idle(self, timeout: float = 30.0) -> TurntableSample:
        """Poll until the axis is idle; return the final sample.

        Raises:
            DeviceTimeoutError: still busy after ``timeout`` s.
            MotionError: the axis stalled (no progress for ``limits.stall_s``) or stopped short.
        """
        deadline = time.monotonic() + timeout
        last_pos = math.nan
        last_move = time.monotonic()
        while True:
            s = self._poll_status()
            if not s.busy:
                self._check_arrival(s)
                return s
            now = time.monotonic()
            if math.isnan(last_pos) or abs(s.angle_deg - last_pos) > self.limits.stall_tol_deg:
                last_pos, last_move = s.angle_deg, now
            elif now - last_move > self.limits.stall_s:
                msg = (
                    f"turntable {self.url} stalled at {s.angle_deg:.3f} deg (target {self.commanded_deg:.3f} deg): "
                    f"no motion for {self.limits.stall_s:.1f} s while busy; check for a jam, then home()"
                )
                raise MotionError(msg, code="stall", position_deg=s.angle_deg)
            if now > deadline:
                msg = f"turntable {self.url} still moving after {timeout:.1f} s (at {s.angle_deg:.3f} deg); raise the timeout or the speed"
                raise DeviceTimeoutError(msg)
            time.sleep(self.limits.poll_s)

    def drain_samples(self) -> list[TurntableSample]:
        """Every sample reported since the last call (oldest first)."""
        out: list[TurntableSample] = []
        while self._samples:  # popleft is atomic: a sample recorded meanwhile is never lost
            out.append(self._samples.popleft())
        return out

    # --- for subclasses -----------------------------------------------------------------------

    @abstractmethod
    def _poll_status(self) -> TurntableSample:
        """One status query: position and busy flag (records the sample)."""

    def _check_arrival(self, s: TurntableSample) -> None:  # noqa: B027 - optional hook
        """Raise :class:`MotionError` if an idle axis stopped away from its target."""

    def _record(self, s: TurntableSample) -> TurntableSample:
        self._samples.append(s)
        self.counters["samples"] += 1
        return s
