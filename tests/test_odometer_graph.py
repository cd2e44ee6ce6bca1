"""The graph's odometer / NHC factor (fusion.graph.odometry): its error against eq. (1) of
fusion.odometer and its Jacobians against finite differences on GTSAM's own retractions
(tests/test_graph_factors.py::check_jacobian)."""
import numpy as np
import pytest

from fusion.attitude import euler_to_dcm
from fusion.graph.factors import V, X
from fusion.graph.odometry import vehicle_velocity_factor
from fusion.odometer import vehicle_velocity

from test_graph_factors import _state, _values, check_jacobian

LEVER = np.array([-0.64, -0.628, 2.122])            # OB_GINS demo's odometer lever arm [m]
R_VB = euler_to_dcm(*np.radians([0.0, -0.30, -1.09]))  # and its mounting angles
W_IB = np.array([0.02, -0.05, 0.3])


@pytest.mark.parametrize("use_odo,nhc,rows", [(True, True, [0, 1, 2]), (True, False, [0]), (False, True, [1, 2])])
def test_vehicle_velocity_factor(use_odo, nhc, rows):
    pose, vel = _state()
    vv = vehicle_velocity(pose.rotation().matrix(), vel, W_IB, LEVER, R_VB)
    f = vehicle_velocity_factor(X(0), V(0), vv[0] + 0.07, W_IB, LEVER, R_VB, use_odo, nhc, 0.05, (0.1, 0.2))
    vals = _values(pose, vel)
    expect = np.r_[-0.07, vv[1], vv[2]][rows]
    np.testing.assert_allclose(f.unwhitenedError(vals), expect, atol=1e-9)
    check_jacobian(f, vals)


def test_no_rows_no_factor():
    assert vehicle_velocity_factor(X(0), V(0), np.nan, W_IB, LEVER, R_VB, True, False, 0.05) is None


def test_keyframe_speed_and_weights():
    """A wheel speed rising 1 m/s per s (each reading the mean over its 5 ms interval): the
    centred 0.1 s mean at a keyframe is the speed there exactly; a keyframe standing for
    ``T`` s of 10 Hz EKF updates has its sigma divided by ``sqrt(T / 0.1)``."""
    from fusion.graph.odometry import keyframe_weights, odometer_at_keyframes
    from fusion.types import ImuData
    t = np.arange(1, 1001) * 0.005
    imu = ImuData(t, np.zeros((1000, 3)), np.zeros((1000, 3)), odometer=t - 0.0025)
    np.testing.assert_allclose(odometer_at_keyframes(imu, [1.0, 2.5], 0.1), [1.0, 2.5], atol=1e-12)
    np.testing.assert_allclose(keyframe_weights([0.0, 1.0, 2.0, 2.5], 0.1),
                               np.sqrt(0.1 / np.array([0.5, 1.0, 0.75, 0.25])))
    assert np.isnan(odometer_at_keyframes(ImuData(t, np.zeros((1000, 3)), np.zeros((1000, 3))), [1.0])[0])
