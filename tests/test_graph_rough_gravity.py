"""The rough graph model (no Earth rate in the IMU factor) with its two gravities.

A 1 s segment at 250 m/s, 100 km east of where the run started: the rough model with
gravity frozen at the start point misses by the gravity difference between there and here
(``1/2 |g(p_mid) - g(p_start)| T^2``: the direction turns by ~0.9 deg over 100 km), the one
with local gravity per segment only by the Coriolis acceleration it leaves out
(``1/2 |2 w_ie x v| T^2`` in position, ``|2 w_ie x v| T`` in velocity, memo eq. 4), and
the rotating-Earth model by neither.
"""
from __future__ import annotations

import gtsam
import numpy as np
import pytest

from fusion import earth
from fusion.attitude import rotvec_to_dcm
from fusion.graph.preintegration import Preintegrator, build_stream

from test_graph_preintegration import _errors, _model, closed_form_imu


def _predict(imu, p0, v0, R0, earth_rotation, p_start, rough_gravity="frozen"):
    stream, idx, _ = build_stream(imu, [imu.t0, imu.t0 + 1.0])
    pre = Preintegrator(stream, idx, _model(), earth_rotation=earth_rotation, p_start=p_start,
                        rough_gravity=rough_gravity)
    pim, _ = pre.segment(0, p0, v0, np.zeros(6))
    return pim.predict(gtsam.NavState(gtsam.Rot3(R0), p0, v0), gtsam.imuBias.ConstantBias())


def test_rough_model_local_gravity_misses_only_coriolis():
    lat, lon, h = np.deg2rad(45.0), np.deg2rad(10.0), 3000.0
    p_start = earth.geodetic_to_ecef(lat, lon, h)
    lon_here = lon + 100e3 / (earth.radii(lat)[1] * np.cos(lat))        # 100 km east
    p0 = earth.geodetic_to_ecef(lat, lon_here, h)
    R_en = earth.rot_ne(lat, lon_here).T
    v_e = R_en @ np.array([200.0, 150.0, 0.0])
    R0 = R_en @ rotvec_to_dcm(np.array([0.05, -0.02, 0.6]))
    imu, truth = closed_form_imu(p0, v_e, R0, np.array([0.0, 0.0, 0.0]), 1.0)
    T = 1.0
    cor = np.linalg.norm(2.0 * np.cross(earth.W_IE_E, v_e))                # 0.0326 m/s^2
    dg = np.linalg.norm(earth.gravity_ecef(p0 + 0.5 * T * v_e) - earth.gravity_ecef(p_start))
    dp_rot, dv_rot, _ = _errors(_predict(imu, p0, v_e, R0, True, p_start), truth)
    dp_loc, dv_loc, _ = _errors(_predict(imu, p0, v_e, R0, False, p_start, "local"), truth)
    dp_frz, dv_frz, _ = _errors(_predict(imu, p0, v_e, R0, False, p_start, "frozen"), truth)
    assert dp_rot < 1e-4 and dv_rot < 1e-5
    assert dp_loc == pytest.approx(0.5 * cor * T ** 2, rel=0.02)
    assert dv_loc == pytest.approx(cor * T, rel=0.02)
    # frozen: the gravity difference (0.15 m/s^2) dominates; Coriolis adds at most its size
    assert abs(dp_frz - 0.5 * dg * T ** 2) <= 0.5 * cor * T ** 2 * 1.02
    assert dg > 4 * cor


def test_rough_gravity_option_is_checked():
    imu, _ = closed_form_imu(earth.geodetic_to_ecef(0.5, 0.1, 0.0), np.zeros(3), np.eye(3), np.zeros(3), 1.0)
    stream, idx, _ = build_stream(imu, [imu.t0, imu.t0 + 1.0])
    with pytest.raises(ValueError, match="rough_gravity"):
        Preintegrator(stream, idx, _model(), earth_rotation=False, p_start=np.ones(3), rough_gravity="wrong")
