"""The EKF's odometer / non-holonomic measurement (fusion.ekf.measurements.vehicle_velocity):
``H`` against central differences of its own innovation (as tests/test_ekf_jacobians.py
does for GNSS), and the predicted velocity against the independent numpy model of
fusion.odometer (eq. 1) with mounting angles and a lever arm."""
from __future__ import annotations

import numpy as np
import pytest

from fusion.attitude import euler_to_dcm
from fusion.ekf import measurements as M
from fusion.ekf.model import IA, IBG, IL, ISG, IV
from fusion.odometer import OdometerOptions, vehicle_velocity
from fusion.errors import OptionError

from test_ekf_jacobians import N, OMEGA, X0, check_h, rates

#: OB_GINS demo's mounting: odometer lever arm and IMU-to-vehicle angles (its ADIS16465 set)
LEVER = np.array([-0.64, -0.628, 2.122])
BODYANGLE = np.radians([0.0, -0.30, -1.09])
R_VB = euler_to_dcm(*BODYANGLE)
NHC_STD = np.array([0.1, 0.2])


def model(use_odo, nhc, speed):
    def f(x, z, Hm, R):
        w, _ = rates(x)
        return M.vehicle_velocity(x["v"], x["R"], w, OMEGA, R_VB, LEVER, speed, use_odo, 0.05 ** 2, nhc, NHC_STD,
                                  z, Hm, R)
    return f


def true_vehicle_velocity(x):
    w, _ = rates(x)
    return vehicle_velocity(x["R"], x["v"], w, LEVER, R_VB, OMEGA)


@pytest.mark.parametrize("use_odo,nhc,rows", [(True, True, 3), (True, False, 1), (False, True, 2)])
def test_vehicle_velocity_jacobian(use_odo, nhc, rows):
    """H is the exact first-order derivative of the innovation: velocity, attitude (both
    the ``R_eb^T v`` term and the Earth rate inside ``w_eb``), gyro bias and gyro scale
    (the lever-arm rate term), nothing on the GNSS lever-arm states."""
    vv = true_vehicle_velocity(X0)
    z, Ha, Hn, R = check_h(model(use_odo, nhc, vv[0]), X0)
    assert len(z) == rows
    # the truth predicts the measurement: z = v_v - (speed, 0, 0) = v_v's lateral / vertical parts
    expect = np.r_[0.0, vv[1], vv[2]][[0, 1, 2] if use_odo and nhc else [0] if use_odo else [1, 2]]
    np.testing.assert_allclose(z, expect, atol=1e-12)
    # central differences carry |v| eps^2 / 6 ~ 14 m/s * 1e-8 / 6 = 2e-8 on the attitude columns
    np.testing.assert_allclose(Ha, Hn, rtol=0, atol=1e-7)
    assert np.all(Ha[:, IL:IL + 3] == 0.0)
    # the blocks are really exercised: speed ~14 m/s through the attitude, the 2 m lever
    # through the gyro bias, the turn rate through the gyro scale
    assert np.abs(Ha[:, IA:IA + 3]).max() > 2.0 and np.abs(Ha[:, IBG:IBG + 3]).max() > 0.5
    assert np.abs(Ha[:, ISG:ISG + 3]).max() > 0.05
    # the velocity block is rows of the rotation R_vb R_eb^T: orthonormal
    np.testing.assert_allclose(Ha[:, IV:IV + 3] @ Ha[:, IV:IV + 3].T, np.eye(rows), atol=1e-12)
    var = np.r_[0.05 ** 2, NHC_STD ** 2][[0, 1, 2] if use_odo and nhc else [0] if use_odo else [1, 2]]
    np.testing.assert_allclose(np.diag(R), var)


def test_vehicle_velocity_independent():
    """Eq. (1) built by hand: a body frame pitched up 3 deg in a vehicle moving straight at
    10 m/s sees the vehicle velocity (10, 0, 0) only through R_vb; a yaw rate r adds
    ``r x l`` at the wheel."""
    R_eb = np.eye(3)
    ang = np.radians([0.0, 3.0, 0.0])
    R_vb = euler_to_dcm(*ang)
    v_e = R_eb @ R_vb.T @ np.array([10.0, 0.0, 0.0])       # the IMU point moves with the vehicle
    vv = vehicle_velocity(R_eb, v_e, np.zeros(3), np.zeros(3), R_vb, 0.0)
    np.testing.assert_allclose(vv, [10.0, 0.0, 0.0], atol=1e-12)
    # yaw rate 0.2 rad/s, wheel 0.8 m to the left: forward speed 10 + 0.2 * 0.8
    vv = vehicle_velocity(R_eb, np.array([10.0, 0, 0]), np.array([0, 0, 0.2]), np.array([0, -0.8, 0]), np.eye(3), 0.0)
    np.testing.assert_allclose(vv, [10.16, 0.0, 0.0], atol=1e-12)
    z, H, R = np.zeros(3), np.zeros((3, N)), np.zeros((3, 3))
    m = M.vehicle_velocity(np.array([10.0, 0, 0]), R_eb, np.array([0, 0, 0.2]), 0.0, np.eye(3),
                           np.array([0, -0.8, 0]), 10.16, True, 1e-4, True, NHC_STD, z, H, R)
    assert m == 3
    np.testing.assert_allclose(z, 0.0, atol=1e-12)


@pytest.mark.parametrize("kw,key", [(dict(std=0.0), "odometer.std"), (dict(std="x"), "odometer.std"),
                                    (dict(nhc_std=(-1, 1)), "nhc.std"), (dict(lever=(1, 2)), "odometer.lever"),
                                    (dict(bodyangle=(0, 0, 4.0)), "odometer.bodyangle"),
                                    (dict(nhc="yes"), "odometer.nhc"), (dict(scale_std=-1e-3), "odometer.scale_std")])
def test_options_validated(kw, key):
    with pytest.raises(OptionError) as e:
        OdometerOptions(**kw)
    assert e.value.key == key
