"""Rotations and attitude kinematics (Fossen conventions).

NED inertial frame, FRD body frame. Euler angles are zyx: R = Rz(psi) Ry(theta) Rx(phi) maps body
components to NED components (v_ned = R v_body). Quaternions are unit, scalar first:
q = [eta, eps1, eps2, eps3].
"""

from __future__ import annotations

import math

import numpy as np


def _floats(a):
    """Python floats of a small vector (unpacking an ndarray element by element is slow)."""
    return a.tolist() if isinstance(a, np.ndarray) else a


def skew(a) -> np.ndarray:
    """Cross-product matrix S(a), so that S(a) @ b == a x b."""
    a1, a2, a3 = _floats(a)
    return np.array([[0.0, -a3, a2], [a3, 0.0, -a1], [-a2, a1, 0.0]])


def cross(a, b) -> np.ndarray:
    """a x b for 3-vectors (much faster than np.cross on tiny arrays)."""
    a1, a2, a3 = _floats(a)
    b1, b2, b3 = _floats(b)
    return np.array([a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1])


def rot_zyx(phi: float, theta: float, psi: float) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi), body -> NED."""
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    cpsi, spsi = math.cos(psi), math.sin(psi)
    return np.array(
        [
            [cpsi * cth, -spsi * cphi + cpsi * sth * sphi, spsi * sphi + cpsi * cphi * sth],
            [spsi * cth, cpsi * cphi + sphi * sth * spsi, -cpsi * sphi + sth * spsi * cphi],
            [-sth, cth * sphi, cth * cphi],
        ]
    )


def rot_zyx_batch(angles) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi) for each row [phi, theta, psi] of angles (N, 3): (N, 3, 3)."""
    a = np.asarray(angles, dtype=float).reshape(-1, 3)
    cphi, sphi = np.cos(a[:, 0]), np.sin(a[:, 0])
    cth, sth = np.cos(a[:, 1]), np.sin(a[:, 1])
    cpsi, spsi = np.cos(a[:, 2]), np.sin(a[:, 2])
    R = np.empty((len(a), 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 0, 2] = cpsi * cth, -spsi * cphi + cpsi * sth * sphi, spsi * sphi + cpsi * cphi * sth
    R[:, 1, 0], R[:, 1, 1], R[:, 1, 2] = spsi * cth, cpsi * cphi + sphi * sth * spsi, -cpsi * sphi + sth * spsi * cphi
    R[:, 2, 0], R[:, 2, 1], R[:, 2, 2] = -sth, cth * sphi, cth * cphi
    return R


def rotation_angle_between(angles_a, angles_b) -> np.ndarray:
    """Angle (rad, [0, pi]) of R_a^T R_b per row of zyx Euler angles (N, 3): arccos((tr(R_a^T R_b) - 1) / 2).
    Vectorised; tr(A^T B) = sum_ij A_ij B_ij."""
    Ra, Rb = rot_zyx_batch(angles_a), rot_zyx_batch(angles_b)
    c = (np.einsum("nij,nij->n", Ra, Rb) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


def euler_rate_matrix(phi: float, theta: float) -> np.ndarray:
    """T_zyx with Theta_dot = T omega_body (singular at theta = +-pi/2)."""
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, tth = math.cos(theta), math.tan(theta)
    return np.array(
        [
            [1.0, sphi * tth, cphi * tth],
            [0.0, cphi, -sphi],
            [0.0, sphi / cth, cphi / cth],
        ]
    )


def euler_rate_matrix_dot(phi: float, theta: float, phi_dot: float, theta_dot: float) -> np.ndarray:
    """Time derivative of T_zyx: dT/dphi * phi_dot + dT/dtheta * theta_dot."""
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, tth = math.cos(theta), math.tan(theta)
    sec2 = 1.0 / (cth * cth)
    d_phi = np.array(
        [
            [0.0, cphi * tth, -sphi * tth],
            [0.0, -sphi, -cphi],
            [0.0, cphi / cth, -sphi / cth],
        ]
    )
    d_theta = np.array(
        [
            [0.0, sphi * sec2, cphi * sec2],
            [0.0, 0.0, 0.0],
            [0.0, sphi * tth / cth, cphi * tth / cth],
        ]
    )
    return d_phi * phi_dot + d_theta * theta_dot


def euler_from_rot(R) -> np.ndarray:
    """[phi, theta, psi] with phi = atan2(R32, R33), theta = -asin(R31), psi = atan2(R21, R11)."""
    R = np.asarray(R)
    phi = math.atan2(R[2, 1], R[2, 2])
    theta = -math.asin(min(1.0, max(-1.0, R[2, 0])))
    psi = math.atan2(R[1, 0], R[0, 0])
    return np.array([phi, theta, psi])


def quat_from_euler(phi: float, theta: float, psi: float) -> np.ndarray:
    """Unit quaternion (scalar first) of R = Rz(psi) Ry(theta) Rx(phi): q = q_z * q_y * q_x."""
    cx, sx = math.cos(phi / 2), math.sin(phi / 2)
    cy, sy = math.cos(theta / 2), math.sin(theta / 2)
    cz, sz = math.cos(psi / 2), math.sin(psi / 2)
    return np.array(
        [
            cx * cy * cz + sx * sy * sz,
            sx * cy * cz - cx * sy * sz,
            cx * sy * cz + sx * cy * sz,
            cx * cy * sz - sx * sy * cz,
        ]
    )


def rot_from_quat(q) -> np.ndarray:
    """R(q) = I + 2 eta S(eps) + 2 S(eps)^2 for the normalised q (scalar first)."""
    q = np.asarray(q, dtype=float)
    eta, e1, e2, e3 = q / math.sqrt(q @ q)
    return np.array(
        [
            [1 - 2 * (e2 * e2 + e3 * e3), 2 * (e1 * e2 - e3 * eta), 2 * (e1 * e3 + e2 * eta)],
            [2 * (e1 * e2 + e3 * eta), 1 - 2 * (e1 * e1 + e3 * e3), 2 * (e2 * e3 - e1 * eta)],
            [2 * (e1 * e3 - e2 * eta), 2 * (e2 * e3 + e1 * eta), 1 - 2 * (e1 * e1 + e2 * e2)],
        ]
    )


def euler_from_quat(q) -> np.ndarray:
    """[phi, theta, psi] (zyx) of the quaternion q."""
    return euler_from_rot(rot_from_quat(q))


def quat_rate(q, omega) -> np.ndarray:
    """q_dot = 1/2 [-eps^T omega; eta omega + eps x omega], omega = body angular velocity."""
    eta, e1, e2, e3 = q
    p, r_q, r = omega  # (p, q, r); r_q avoids shadowing the quaternion
    return 0.5 * np.array(
        [
            -e1 * p - e2 * r_q - e3 * r,
            eta * p + e2 * r - e3 * r_q,
            eta * r_q + e3 * p - e1 * r,
            eta * r + e1 * r_q - e2 * p,
        ]
    )


def wrap_angle(a):
    """Wrap angle(s) to [-pi, pi) (Fossen's ssa); scalars give a float, arrays an array."""
    w = np.mod(np.asarray(a, dtype=float) + np.pi, 2 * np.pi) - np.pi
    w = np.where(w >= np.pi, w - 2 * np.pi, w)  # mod may round up to exactly 2 pi
    return float(w) if w.ndim == 0 else w


def current_ned(speed: float, angle_of_attack: float, sideslip: float) -> np.ndarray:
    """Paper eq. (3): U_c [cos a cos b, sin b, sin a cos b] in NED (angles in radians)."""
    ca, sa = math.cos(angle_of_attack), math.sin(angle_of_attack)
    cb, sb = math.cos(sideslip), math.sin(sideslip)
    return speed * np.array([ca * cb, sb, sa * cb])
