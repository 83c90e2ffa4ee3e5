"""Tiny 3-vector and rotation helpers.

The Pi Zero firmware runs without numpy (its wheels are slow to install on
ARMv6 and the maths here is three legs' worth), so these are plain tuples.
"""

from __future__ import annotations

import math

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]  # rows


def add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def scale(a: Vec3, k: float) -> Vec3:
    return (a[0] * k, a[1] * k, a[2] * k)


def dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a: Vec3, b: Vec3) -> Vec3:
    return (
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    )


def norm(a: Vec3) -> float:
    return math.sqrt(dot(a, a))


def normalize(a: Vec3) -> Vec3:
    n = norm(a)
    if n == 0.0:
        raise ValueError("cannot normalize a zero vector")
    return scale(a, 1.0 / n)


def mat_vec(m: Mat3, v: Vec3) -> Vec3:
    return (dot(m[0], v), dot(m[1], v), dot(m[2], v))


def transpose(m: Mat3) -> Mat3:
    return (
        (m[0][0], m[1][0], m[2][0]),
        (m[0][1], m[1][1], m[2][1]),
        (m[0][2], m[1][2], m[2][2]),
    )


def mat_mul(a: Mat3, b: Mat3) -> Mat3:
    bt = transpose(b)
    return (
        (dot(a[0], bt[0]), dot(a[0], bt[1]), dot(a[0], bt[2])),
        (dot(a[1], bt[0]), dot(a[1], bt[1]), dot(a[1], bt[2])),
        (dot(a[2], bt[0]), dot(a[2], bt[1]), dot(a[2], bt[2])),
    )


def rotation_from_vector(w: Vec3) -> Mat3:
    """Rodrigues: rotation by |w| radians about w. Smooth through w = 0, which is
    why poses are parametrised by a rotation vector rather than (tilt, direction)."""
    theta = norm(w)
    if theta < 1e-12:
        # First order: I + [w]x, exact enough below 1e-12 rad.
        return ((1.0, -w[2], w[1]), (w[2], 1.0, -w[0]), (-w[1], w[0], 1.0))
    kx, ky, kz = w[0] / theta, w[1] / theta, w[2] / theta
    c, s = math.cos(theta), math.sin(theta)
    v = 1.0 - c
    return (
        (c + kx * kx * v, kx * ky * v - kz * s, kx * kz * v + ky * s),
        (ky * kx * v + kz * s, c + ky * ky * v, ky * kz * v - kx * s),
        (kz * kx * v - ky * s, kz * ky * v + kx * s, c + kz * kz * v),
    )


def rotation_vector(m: Mat3) -> Vec3:
    """Inverse of rotation_from_vector for angles below pi (enough for gyro steps)."""
    cos_t = max(-1.0, min(1.0, (m[0][0] + m[1][1] + m[2][2] - 1.0) / 2.0))
    theta = math.acos(cos_t)
    axis = (m[2][1] - m[1][2], m[0][2] - m[2][0], m[1][0] - m[0][1])
    if theta < 1e-9:
        return scale(axis, 0.5)
    return scale(axis, theta / (2.0 * math.sin(theta)))


def det3(m: Mat3) -> float:
    return dot(m[0], cross(m[1], m[2]))


def solve3(a: Mat3, b: Vec3) -> Vec3:
    """Cramer's rule for the 3x3 Newton steps of the forward kinematics."""
    det = det3(a)
    if abs(det) < 1e-300:
        raise ZeroDivisionError("singular 3x3 system")
    out = []
    for col in range(3):
        rows = tuple(tuple(b[r] if c == col else a[r][c] for c in range(3)) for r in range(3))
        out.append(det3(rows) / det)  # type: ignore[arg-type]
    return (out[0], out[1], out[2])
