"""Sensor models: RealSense D435i (active stereo), Kinect v2 (time of flight), IMUs."""

from __future__ import annotations

from phenorig.sim.sensors.base import SimFrame
from phenorig.sim.sensors.d435i import D435iModel, D435iParams
from phenorig.sim.sensors.kinect_v2 import KinectV2Model, KinectV2Params
from phenorig.sim.spec import RigSpec

__all__ = ["D435iModel", "D435iParams", "KinectV2Model", "KinectV2Params", "SimFrame", "make_sensor"]


def make_sensor(rig: RigSpec) -> D435iModel | KinectV2Model:
    """The sensor model a rig spec names."""
    if rig.sensor == "kinect_v2":
        return KinectV2Model()
    return D435iModel(rig.resolution, D435iParams(depth_units_m=rig.depth_units_m))
