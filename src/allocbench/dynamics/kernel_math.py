"""Building blocks shared by the numba kernel modules of the dynamics (dynamics.kernels, dynamics.loop_kernels).

Owns: the argument types of the dynamics kernels' signatures (their numba options live in
dynamics.kernel_options), tuple algebra on 3-, 6- and 9-vectors (3x3 matrices as row-major 9-tuples kept
in registers) and the rotation helpers (zyx Euler angles, their rate maps, quaternion -> rotation, angle
wrapping), each the compiled twin of its numpy reference in model.rotations / dynamics.plant.

The helpers here are compiled into the callers' cached code; their cache is stamped with the hash of every
kernel source (dynamics.kernel_options), so an edit here recompiles them.
"""

from __future__ import annotations

import math

from numba import njit, types

from .kernel_options import HELPER

_V = types.Array(types.float64, 1, "C")
_M = types.Array(types.float64, 2, "C")
_F = types.float64
_I = types.int64

# Internal helpers take tuples of float64 for 3-, 6- and 9-vectors and read arrays in place at an offset.
# An offset given as a layout constant is an integer literal to numba, which compiles one small version of
# the helper per literal (e.g. _mv6 for each of the four 6x6 matrices); LLVM inlines them all.

# ------------------------------------------------------------------------------------- tuple helpers


@njit(**HELPER)
def _t3(a, o=0):
    """(a[o], a[o + 1], a[o + 2]), read in place (no array view)."""
    return (a[o], a[o + 1], a[o + 2])


@njit(**HELPER)
def _t6(a, o=0):
    """(a[o], ..., a[o + 5]), read in place (no array view)."""
    return (a[o], a[o + 1], a[o + 2], a[o + 3], a[o + 4], a[o + 5])


@njit(**HELPER)
def _t9(M):
    """Row-major 9-tuple of a (3, 3) array."""
    return (M[0, 0], M[0, 1], M[0, 2], M[1, 0], M[1, 1], M[1, 2], M[2, 0], M[2, 1], M[2, 2])


@njit(**HELPER)
def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit(**HELPER)
def _add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@njit(**HELPER)
def _scale(s, a):
    return (s * a[0], s * a[1], s * a[2])


@njit(**HELPER)
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(**HELPER)
def _mv(R, v):
    """R v, R a row-major 9-tuple."""
    return (
        R[0] * v[0] + R[1] * v[1] + R[2] * v[2],
        R[3] * v[0] + R[4] * v[1] + R[5] * v[2],
        R[6] * v[0] + R[7] * v[1] + R[8] * v[2],
    )


@njit(**HELPER)
def _mtv(R, v):
    """R^T v."""
    return (
        R[0] * v[0] + R[3] * v[1] + R[6] * v[2],
        R[1] * v[0] + R[4] * v[1] + R[7] * v[2],
        R[2] * v[0] + R[5] * v[1] + R[8] * v[2],
    )


@njit(**HELPER)
def _mm(A, B):
    """A B for row-major 9-tuples."""
    return (
        A[0] * B[0] + A[1] * B[3] + A[2] * B[6],
        A[0] * B[1] + A[1] * B[4] + A[2] * B[7],
        A[0] * B[2] + A[1] * B[5] + A[2] * B[8],
        A[3] * B[0] + A[4] * B[3] + A[5] * B[6],
        A[3] * B[1] + A[4] * B[4] + A[5] * B[7],
        A[3] * B[2] + A[4] * B[5] + A[5] * B[8],
        A[6] * B[0] + A[7] * B[3] + A[8] * B[6],
        A[6] * B[1] + A[7] * B[4] + A[8] * B[7],
        A[6] * B[2] + A[7] * B[5] + A[8] * B[8],
    )


@njit(**HELPER)
def _cat(a, b):
    """6-tuple [a; b] of two 3-tuples."""
    return (a[0], a[1], a[2], b[0], b[1], b[2])


@njit(**HELPER)
def _mv6(P, o, x):
    """M x for the row-major 6x6 matrix M = P[o : o + 36] (read in place: no array view) and a 6-tuple x."""
    y0 = P[o] * x[0] + P[o + 1] * x[1] + P[o + 2] * x[2] + P[o + 3] * x[3] + P[o + 4] * x[4] + P[o + 5] * x[5]
    y1 = P[o + 6] * x[0] + P[o + 7] * x[1] + P[o + 8] * x[2] + P[o + 9] * x[3] + P[o + 10] * x[4] + P[o + 11] * x[5]
    y2 = P[o + 12] * x[0] + P[o + 13] * x[1] + P[o + 14] * x[2] + P[o + 15] * x[3] + P[o + 16] * x[4] + P[o + 17] * x[5]
    y3 = P[o + 18] * x[0] + P[o + 19] * x[1] + P[o + 20] * x[2] + P[o + 21] * x[3] + P[o + 22] * x[4] + P[o + 23] * x[5]
    y4 = P[o + 24] * x[0] + P[o + 25] * x[1] + P[o + 26] * x[2] + P[o + 27] * x[3] + P[o + 28] * x[4] + P[o + 29] * x[5]
    y5 = P[o + 30] * x[0] + P[o + 31] * x[1] + P[o + 32] * x[2] + P[o + 33] * x[3] + P[o + 34] * x[4] + P[o + 35] * x[5]
    return (y0, y1, y2, y3, y4, y5)


# ------------------------------------------------------------------------------------- rotations


@njit(**HELPER)
def _rot_zyx(phi, theta, psi):
    """rotations.rot_zyx as a row-major 9-tuple."""
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    cpsi, spsi = math.cos(psi), math.sin(psi)
    return (
        cpsi * cth,
        -spsi * cphi + cpsi * sth * sphi,
        spsi * sphi + cpsi * cphi * sth,
        spsi * cth,
        cpsi * cphi + sphi * sth * spsi,
        -cpsi * sphi + sth * spsi * cphi,
        -sth,
        cth * sphi,
        cth * cphi,
    )


@njit(**HELPER)
def _euler_rate(phi, theta):
    """rotations.euler_rate_matrix T_zyx (Theta_dot = T omega)."""
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, tth = math.cos(theta), math.tan(theta)
    return (1.0, sphi * tth, cphi * tth, 0.0, cphi, -sphi, 0.0, sphi / cth, cphi / cth)


@njit(**HELPER)
def _euler_rate_inverse(phi, theta):
    """T_zyx^-1 = [[1, 0, -s(theta)], [0, c(phi), c(theta) s(phi)], [0, -s(phi), c(theta) c(phi)]]."""
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    return (1.0, 0.0, -sth, 0.0, cphi, cth * sphi, 0.0, -sphi, cth * cphi)


@njit(**HELPER)
def _euler_rate_dot(phi, theta, phi_dot, theta_dot):
    """rotations.euler_rate_matrix_dot: dT/dphi phi_dot + dT/dtheta theta_dot."""
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, tth = math.cos(theta), math.tan(theta)
    sec2 = 1.0 / (cth * cth)
    return (
        0.0,
        cphi * tth * phi_dot + sphi * sec2 * theta_dot,
        -sphi * tth * phi_dot + cphi * sec2 * theta_dot,
        0.0,
        -sphi * phi_dot,
        -cphi * phi_dot,
        0.0,
        cphi / cth * phi_dot + sphi * tth / cth * theta_dot,
        -sphi / cth * phi_dot + cphi * tth / cth * theta_dot,
    )


@njit(**HELPER)
def _rot_quat(q0, q1, q2, q3):
    """rotations.rot_from_quat of the normalised quaternion, row-major 9-tuple."""
    s = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    eta, e1, e2, e3 = q0 / s, q1 / s, q2 / s, q3 / s
    return (
        1 - 2 * (e2 * e2 + e3 * e3),
        2 * (e1 * e2 - e3 * eta),
        2 * (e1 * e3 + e2 * eta),
        2 * (e1 * e2 + e3 * eta),
        1 - 2 * (e1 * e1 + e3 * e3),
        2 * (e2 * e3 - e1 * eta),
        2 * (e1 * e3 - e2 * eta),
        2 * (e2 * e3 + e1 * eta),
        1 - 2 * (e1 * e1 + e2 * e2),
    )


@njit(**HELPER)
def _wrap(a):
    """rotations.wrap_angle for one float: [-pi, pi)."""
    w = (a + math.pi) % (2 * math.pi) - math.pi
    if w >= math.pi:
        w -= 2 * math.pi
    return w
