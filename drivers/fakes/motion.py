"""Axis kinematics for the turntable fakes: velocity and acceleration limits, stall, stop.

The fake integrates a trapezoidal profile at its tick: accelerate at ``accel`` towards the
largest speed from which it can still stop at the target (``sqrt(2 a d)``, capped at ``vmax``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class Axis:
    """One simulated rotary axis in degrees."""

    vmax: float = 30.0  # deg/s
    accel: float = 60.0  # deg/s^2
    pos: float = 0.0
    vel: float = 0.0
    mode: str = "idle"  # idle | pos | vel | stop
    target: float = 0.0
    vel_target: float = 0.0
    stall_at: float | None = None  # a position where the next motion jams
    stalled: bool = False

    @property
    def busy(self) -> bool:
        return self.mode != "idle"

    def move_to(self, target: float) -> None:
        self.mode, self.target, self.stalled = "pos", float(target), False

    def move_vel(self, v: float) -> None:
        self.mode, self.vel_target, self.stalled = "vel", float(v), False

    def stop(self) -> None:
        if self.mode != "idle":
            self.mode = "stop"

    def halt(self) -> None:
        """Instant stop (reset while moving: steps are lost)."""
        self.mode, self.vel = "idle", 0.0

    def step(self, dt: float) -> None:
        if self.mode == "idle" or dt <= 0:
            return
        a = self.accel
        if self.mode == "pos":
            d = self.target - self.pos
            if abs(d) < 1e-9 and abs(self.vel) < a * dt:
                self.pos, self.vel, self.mode = self.target, 0.0, "idle"
                return
            v_des = math.copysign(min(self.vmax, math.sqrt(2.0 * a * abs(d))), d)
        elif self.mode == "vel":
            v_des = self.vel_target
        else:  # stop
            v_des = 0.0
            if abs(self.vel) <= a * dt:
                self.vel, self.mode = 0.0, "idle"
                return
        self.vel += max(-a * dt, min(a * dt, v_des - self.vel))
        new = self.pos + self.vel * dt
        if self.stall_at is not None and min(self.pos, new) <= self.stall_at <= max(self.pos, new):
            self.pos, self.vel, self.mode, self.stalled, self.stall_at = self.stall_at, 0.0, "idle", True, None
            return
        if self.mode == "pos" and (self.target - new) * (self.target - self.pos) <= 0:
            self.pos, self.vel, self.mode = self.target, 0.0, "idle"
            return
        self.pos = new
