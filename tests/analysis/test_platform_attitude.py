"""IMU attitudes as the drivers record them (VN-100: NED, heading from north) become FLU -> ENU poses."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from phenorig.analysis.errors import AnalysisError
from phenorig.analysis.reconstruct.platform import imu_rotations


@pytest.mark.parametrize(("heading", "pitch", "roll"), [(0, 0, 0), (90, 0, 0), (30, 5, -3), (-120, -2, 4)])
def test_vn100_ned_attitude_maps_to_enu(heading, pitch, roll):
    r = imu_rotations({"ypr_deg": np.array([[heading, pitch, roll]], float)})
    # the platform's forward axis (body x) points along the heading, measured clockwise from north (ENU y)
    fwd = r.apply([1.0, 0.0, 0.0])[0]
    h = np.radians(heading)
    p = np.radians(pitch)
    np.testing.assert_allclose(fwd, [np.sin(h) * np.cos(p), np.cos(h) * np.cos(p), np.sin(p)], atol=1e-12)
    # body z (up in FLU) stays up for small tilts
    assert r.apply([0.0, 0.0, 1.0])[0][2] > 0.99
    yaw_enu, pitch_enu, roll_enu = r.as_euler("ZYX", degrees=True)[0]
    assert (yaw_enu - (90 - heading) + 180) % 360 - 180 == pytest.approx(0, abs=1e-9)
    assert pitch_enu == pytest.approx(-pitch) and roll_enu == pytest.approx(roll)


def test_enu_streams_are_taken_as_they_are():
    ypr = np.array([[10.0, 2.0, 1.0]])
    r = imu_rotations({"ypr_deg": ypr}, attitude_frame="ENU")
    np.testing.assert_allclose(r.as_matrix(), Rotation.from_euler("ZYX", ypr, degrees=True).as_matrix())
    with pytest.raises(AnalysisError, match="attitude_frame"):
        imu_rotations({"ypr_deg": ypr}, attitude_frame="XYZ")
