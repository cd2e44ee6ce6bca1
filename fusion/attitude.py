"""Attitude mathematics of memo appendix C: Euler angles, direction cosines, quaternions
and rotation vectors.

Conventions (ARCHITECTURE.md): ``R_ab`` maps coordinates in frame b to frame a,
``x_a = R_ab @ x_b``. ``R_nb`` is the memo's C_B^N, ``R_bn`` its C_N^B of eq. (C5).
Euler angles are roll, pitch, yaw (the memo's phi, theta, psi) in the sequence of (C5):
``R_bn = Rx(roll) Ry(pitch) Rz(yaw)`` as coordinate transformations.

Quaternions are Hamilton, scalar first ``q = (q0, q1, q2, q3)``; ``q_nb`` is the one whose
rotation matrix is ``R_nb``, so the memo's matrix (C9) of ``q_nb`` is ``R_bn = C_N^B``.
A rotation vector ``phi`` gives ``R = exp([phi x])`` (Rodrigues); the memo's (C7) is the
coordinate transformation of the rotated frame, ``exp([phi x]).T``.

All functions broadcast over leading dimensions.
"""
from __future__ import annotations

import numpy as np


def skew(v):
    """Cross-product matrix ``[v x]`` so that ``skew(v) @ w == cross(v, w)``."""
    v = np.asarray(v, float)
    z = np.zeros_like(v[..., 0])
    return np.stack([
        np.stack([z, -v[..., 2], v[..., 1]], -1),
        np.stack([v[..., 2], z, -v[..., 0]], -1),
        np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def rot_x(a):
    """Coordinate transformation for a positive rotation ``a`` about x (memo eq. C5 factor)."""
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, s], -1), np.stack([z, -s, c], -1)], -2)


def rot_y(a):
    """Coordinate transformation for a positive rotation ``a`` about y."""
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([c, z, -s], -1), np.stack([z, o, z], -1), np.stack([s, z, c], -1)], -2)


def rot_z(a):
    """Coordinate transformation for a positive rotation ``a`` about z."""
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([c, s, z], -1), np.stack([-s, c, z], -1), np.stack([z, z, o], -1)], -2)


def euler_to_dcm(roll, pitch, yaw):
    """``R_nb`` (the memo's C_B^N, eq. C6) from roll, pitch, yaw [rad]."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.stack([
        np.stack([cp * cy, -cr * sy + sr * sp * cy, sr * sy + cr * sp * cy], -1),
        np.stack([cp * sy, cr * cy + sr * sp * sy, -sr * cy + cr * sp * sy], -1),
        np.stack([-sp, sr * cp, cr * cp], -1)], -2)


def dcm_to_euler(R_nb):
    """Roll, pitch, yaw [rad] of ``R_nb``; yaw in (-pi, pi], pitch in [-pi/2, pi/2]."""
    R_nb = np.asarray(R_nb, float)
    roll = np.arctan2(R_nb[..., 2, 1], R_nb[..., 2, 2])
    pitch = np.arctan2(-R_nb[..., 2, 0], np.hypot(R_nb[..., 2, 1], R_nb[..., 2, 2]))
    yaw = np.arctan2(R_nb[..., 1, 0], R_nb[..., 0, 0])
    return roll, pitch, yaw


def quat_to_dcm(q):
    """Rotation matrix ``R(q)`` of a Hamilton unit quaternion (``R_nb`` for ``q_nb``).

    Its transpose is the memo's matrix (C9), the coordinate transformation C_N^B.
    """
    q = np.asarray(q, float)
    q0, q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3, 2 * (q1 * q2 - q0 * q3), 2 * (q1 * q3 + q0 * q2)], -1),
        np.stack([2 * (q1 * q2 + q0 * q3), q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3, 2 * (q2 * q3 - q0 * q1)], -1),
        np.stack([2 * (q1 * q3 - q0 * q2), 2 * (q2 * q3 + q0 * q1), q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3], -1)], -2)


def dcm_to_quat(R):
    """Hamilton quaternion (q0 >= 0) of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, float)
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    cand = np.stack([tr, R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]], -1)
    k = np.argmax(cand, axis=-1)
    q = np.empty(R.shape[:-2] + (4,))
    r = lambda i, j: R[..., i, j]  # noqa: E731
    # each branch computed for all, selected per element (vectorized)
    s0 = np.sqrt(np.maximum(1 + tr, 1e-300)) * 2
    b0 = np.stack([s0 / 4, (r(2, 1) - r(1, 2)) / s0, (r(0, 2) - r(2, 0)) / s0, (r(1, 0) - r(0, 1)) / s0], -1)
    s1 = np.sqrt(np.maximum(1 + r(0, 0) - r(1, 1) - r(2, 2), 1e-300)) * 2
    b1 = np.stack([(r(2, 1) - r(1, 2)) / s1, s1 / 4, (r(0, 1) + r(1, 0)) / s1, (r(0, 2) + r(2, 0)) / s1], -1)
    s2 = np.sqrt(np.maximum(1 - r(0, 0) + r(1, 1) - r(2, 2), 1e-300)) * 2
    b2 = np.stack([(r(0, 2) - r(2, 0)) / s2, (r(0, 1) + r(1, 0)) / s2, s2 / 4, (r(1, 2) + r(2, 1)) / s2], -1)
    s3 = np.sqrt(np.maximum(1 - r(0, 0) - r(1, 1) + r(2, 2), 1e-300)) * 2
    b3 = np.stack([(r(1, 0) - r(0, 1)) / s3, (r(0, 2) + r(2, 0)) / s3, (r(1, 2) + r(2, 1)) / s3, s3 / 4], -1)
    q = np.choose(k[..., None], [b0, b1, b2, b3])
    q = q * np.where(q[..., :1] < 0, -1.0, 1.0)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_multiply(p, q):
    """Hamilton product ``p q``, memo eq. (C8)."""
    p, q = np.asarray(p, float), np.asarray(q, float)
    p0, pv = p[..., :1], p[..., 1:]
    q0, qv = q[..., :1], q[..., 1:]
    s = p0 * q0 - np.sum(pv * qv, -1, keepdims=True)
    v = p0 * qv + q0 * pv + np.cross(pv, qv)
    return np.concatenate([s, v], -1)


def quat_conj(q):
    """Conjugate (inverse of a unit quaternion)."""
    q = np.asarray(q, float)
    return np.concatenate([q[..., :1], -q[..., 1:]], -1)


def rotvec_to_quat(phi):
    """Unit quaternion of the rotation vector ``phi`` (angle |phi| about phi/|phi|)."""
    phi = np.asarray(phi, float)
    a = np.linalg.norm(phi, axis=-1, keepdims=True)
    half = 0.5 * a
    # sin(a/2)/a with its series near zero
    k = np.where(a > 1e-8, np.sin(half) / np.where(a > 1e-8, a, 1.0), 0.5 - a * a / 48.0)
    return np.concatenate([np.cos(half), k * phi], -1)


def quat_to_rotvec(q):
    """Rotation vector of a unit quaternion, angle in [0, pi]."""
    q = np.asarray(q, float)
    q = q * np.where(q[..., :1] < 0, -1.0, 1.0)
    vn = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    a = 2.0 * np.arctan2(vn, q[..., :1])
    k = np.where(vn > 1e-12, a / np.where(vn > 1e-12, vn, 1.0), 2.0 / np.maximum(q[..., :1], 1e-300))
    return k * q[..., 1:]


def rotvec_to_dcm(phi):
    """``R = exp([phi x]) = I + sin|phi| [n x] + (1 - cos|phi|) [n x]^2`` (Rodrigues).

    The memo's (C7) with its skew convention is the transpose of this, the coordinate
    transformation of a frame rotated by ``phi``.
    """
    phi = np.asarray(phi, float)
    a = np.linalg.norm(phi, axis=-1)[..., None, None]
    K = skew(phi)
    small = a < 1e-8
    safe = np.where(small, 1.0, a)
    s = np.where(small, 1.0 - a * a / 6.0, np.sin(safe) / safe)
    c = np.where(small, 0.5 - a * a / 24.0, (1.0 - np.cos(safe)) / safe ** 2)
    return np.eye(3) + s * K + c * (K @ K)


def dcm_to_rotvec(R):
    """Rotation vector of a rotation matrix (through the quaternion, stable near pi)."""
    return quat_to_rotvec(dcm_to_quat(R))


def memo_c7(theta):
    """The memo's eq. (C7) literally: ``I + [r]_memo sin(t)/t + [r]_memo^2 (1-cos t)/t^2``.

    With the memo's skew ``[r]_memo = -skew(theta)`` this is the coordinate
    transformation C_A^B from frame A to the frame B obtained by rotating A by ``theta``.
    """
    theta = np.asarray(theta, float)
    t = np.linalg.norm(theta)
    Km = -skew(theta)
    if t < 1e-12:
        return np.eye(3) + Km
    return np.eye(3) + Km * np.sin(t) / t + Km @ Km * (1 - np.cos(t)) / t ** 2


def memo_c9(q):
    """The memo's eq. (C9) literally: C_N^B from the quaternion ``q`` (= ``quat_to_dcm(q).T``)."""
    q0, q1, q2, q3 = np.asarray(q, float)
    return np.array([
        [q0 ** 2 + q1 ** 2 - q2 ** 2 - q3 ** 2, 2 * (q1 * q2 + q0 * q3), 2 * (q1 * q3 - q0 * q2)],
        [2 * (q1 * q2 - q0 * q3), q0 ** 2 - q1 ** 2 + q2 ** 2 - q3 ** 2, 2 * (q2 * q3 + q0 * q1)],
        [2 * (q1 * q3 + q0 * q2), 2 * (q2 * q3 - q0 * q1), q0 ** 2 - q1 ** 2 - q2 ** 2 + q3 ** 2]])


def memo_c10_matrix(w_ib_b, w_in_n):
    """The 4x4 matrix of the memo's quaternion rate equation (C10), ``dq/dt = M q``.

    ``q`` is ``q_nb``; ``w_ib_b`` the body rate (gyro), ``w_in_n`` the NED frame's rate.
    Equivalent to ``dq/dt = (q * w_ib_b - w_in_n * q) / 2`` in Hamilton algebra.
    """
    w1, w2, w3 = w_ib_b
    W1, W2, W3 = w_in_n
    return 0.5 * np.array([
        [0, -(w1 - W1), -(w2 - W2), -(w3 - W3)],
        [w1 - W1, 0, w3 + W3, -(w2 + W2)],
        [w2 - W2, -(w3 + W3), 0, w1 + W1],
        [w3 - W3, w2 + W2, -(w1 + W1), 0]])


def wrap_angle(a):
    """Wrap an angle to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, float), 2 * np.pi)
