"""Unit directions: a basis of the plane perpendicular to one, and the great circle between two."""

from __future__ import annotations

import math

import numpy as np


def tangent_basis(a_t: np.ndarray) -> np.ndarray:
    """(2, 3) orthonormal rows perpendicular to the unit vector ``a_t``."""
    x, y, z = (float(v) for v in a_t)
    # cross with the coordinate axis least aligned with a_t
    if abs(x) <= abs(y) and abs(x) <= abs(z):
        b1 = (0.0, z, -y)
    elif abs(y) <= abs(z):
        b1 = (-z, 0.0, x)
    else:
        b1 = (y, -x, 0.0)
    n = math.sqrt(b1[0] ** 2 + b1[1] ** 2 + b1[2] ** 2)
    b1 = (b1[0] / n, b1[1] / n, b1[2] / n)
    b2 = (y * b1[2] - z * b1[1], z * b1[0] - x * b1[2], x * b1[1] - y * b1[0])
    return np.array([b1, b2])


def slerp(a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
    """The unit vector a fraction ``s`` in [0, 1] of the way from ``a`` to ``b`` on a great circle
    (antipodal ``a`` and ``b``: through a direction perpendicular to ``a``)."""
    ang = math.atan2(np.linalg.norm(np.cross(a, b)), float(a @ b))
    if ang < 1e-12:
        return b.copy()
    if ang > math.pi - 1e-9:  # antipodal: any great circle; pick one
        mid = tangent_basis(a)[0]
        return slerp(a, mid, 2 * s) if s < 0.5 else slerp(mid, b, 2 * s - 1)
    v = (math.sin((1 - s) * ang) * a + math.sin(s * ang) * b) / math.sin(ang)
    return v / np.linalg.norm(v)


def unit_vector(v: np.ndarray) -> np.ndarray:
    """``v / |v|``, scaled first so that no square overflows or underflows."""
    v = v / np.abs(v).max()
    return v / np.linalg.norm(v)
