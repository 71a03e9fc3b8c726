"""The IMU record every IMU driver emits (VectorNav serial, CAN IMU): store stream ``imu/<name>``.

Quantities a sensor's output type lacks are NaN (a ``$VNYMR`` has no quaternion, a CAN IMU no
magnetometer), so every IMU writes the same schema. Units: degrees for yaw-pitch-roll (3-2-1
Euler, VectorNav convention), quaternion ``(x, y, z, w)`` scalar last (VectorNav order; also
``scipy.spatial.transform.Rotation.from_quat``), rad/s, m/s^2, gauss, deg C, kPa.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from phenorig.drivers.base import Record

NAN3 = (math.nan,) * 3
NAN4 = (math.nan,) * 4


@dataclass(frozen=True)
class ImuSample(Record):
    """One IMU sample; ``t_device_ns`` is the sensor's clock (-1 if it has none), ``seq`` its counter (-1)."""

    FIELDS: ClassVar[dict[str, tuple[str, tuple[int, ...]]]] = {
        "t_device_ns": ("i8", ()),
        "seq": ("i8", ()),
        "ypr_deg": ("f8", (3,)),
        "quat": ("f8", (4,)),
        "gyro_rad_s": ("f8", (3,)),
        "accel_m_s2": ("f8", (3,)),
        "mag_gauss": ("f8", (3,)),
        "temp_c": ("f8", ()),
        "pressure_kpa": ("f8", ()),
    }

    t_device_ns: int = -1
    seq: int = -1
    ypr_deg: tuple[float, float, float] = NAN3
    quat: tuple[float, float, float, float] = NAN4
    gyro_rad_s: tuple[float, float, float] = NAN3
    accel_m_s2: tuple[float, float, float] = NAN3
    mag_gauss: tuple[float, float, float] = NAN3
    temp_c: float = math.nan
    pressure_kpa: float = math.nan
    source: str = ""  # e.g. "VNYMR", "binary", "can"; not stored

    def to_json(self) -> dict[str, Any]:
        """Plain JSON (NaN -> null) for ``phenorig decode``."""

        def clean(v: Any) -> Any:
            if isinstance(v, tuple):
                return [clean(x) for x in v]
            if isinstance(v, float) and math.isnan(v):
                return None
            return v

        return {"type": "imu", "source": self.source, "t_host_ns": self.t_host_ns,
                **{name: clean(getattr(self, name)) for name in self.FIELDS}}


def quat_from_ypr(yaw_deg: float, pitch_deg: float, roll_deg: float) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of a 3-2-1 (yaw, pitch, roll) rotation, body to NED."""
    cy, sy = math.cos(math.radians(yaw_deg) / 2), math.sin(math.radians(yaw_deg) / 2)
    cp, sp = math.cos(math.radians(pitch_deg) / 2), math.sin(math.radians(pitch_deg) / 2)
    cr, sr = math.cos(math.radians(roll_deg) / 2), math.sin(math.radians(roll_deg) / 2)
    w = cr * cp * cy + sr * sp * sy
    x = sr * cp * cy - cr * sp * sy
    y = cr * sp * cy + sr * cp * sy
    z = cr * cp * sy - sr * sp * cy
    return (x, y, z, w)
