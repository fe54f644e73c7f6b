"""Exact distances between segments and primitive sets, vectorised with numpy (the verifier's).

Every distance here is exact, in closed form or over a finite set of
candidates; the tests compare them with coal's to 1e-9 m.
"""

from __future__ import annotations

import math

import numpy as np


def dot(u, v):
    """Row-wise dot products of (..., 3) arrays."""
    return np.einsum("...i,...i->...", u, v)


def point_segment(x, a, b) -> np.ndarray:
    """Distance from points ``x`` to segments ``a b`` (..., 3)."""
    d = b - a
    dd = dot(d, d)
    t = np.where(dd > 0, dot(x - a, d) / np.where(dd > 0, dd, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    return np.linalg.norm(x - (a + t[..., None] * d), axis=-1)


def segment_segment(p1, q1, p2, q2) -> np.ndarray:
    """Distance between segments ``p1 q1`` and ``p2 q2`` (P, 3), exact.

    The interior solution (Ericson's clamped one) and the four ends against
    the other segment are candidates; the least distance wins.
    """
    d1, d2 = q1 - p1, q2 - p2
    r = p1 - p2
    a, e, f = dot(d1, d1), dot(d2, d2), dot(d2, r)
    c, b = dot(d1, r), dot(d1, d2)
    denom = a * e - b * b
    safe = lambda v: np.where(v > 0, v, 1.0)  # noqa: E731
    s = np.where(denom > 1e-300, np.clip((b * f - c * e) / safe(denom), 0, 1), 0.0)
    t = np.clip(np.where(e > 0, (b * s + f) / safe(e), 0.0), 0, 1)
    s = np.clip(np.where(a > 0, (b * t - c) / safe(a), 0.0), 0, 1)
    ds = []
    for ss in (s, np.zeros_like(s), np.ones_like(s)):  # s fixed: the best t
        w = p1 + ss[..., None] * d1
        tt = np.clip(np.where(e > 0, dot(w - p2, d2) / safe(e), 0.0), 0, 1)
        ds.append(np.linalg.norm(w - (p2 + tt[..., None] * d2), axis=-1))
    for tt in (np.zeros_like(t), np.ones_like(t)):  # t fixed at an end: the best s
        w = p2 + tt[..., None] * d2
        ss = np.clip(np.where(a > 0, dot(w - p1, d1) / safe(a), 0.0), 0, 1)
        ds.append(np.linalg.norm((p1 + ss[..., None] * d1) - w, axis=-1))
    return np.min(np.stack(ds, axis=-1), axis=-1)


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """``Rz(yaw) Ry(pitch) Rx(roll)`` [rad]."""
    cr, sr, cp, sp, cy, sy = (f(v) for v in (roll, pitch, yaw) for f in (math.cos, math.sin))
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]])
    ry = np.array([[cp, 0, sp], [0, 1.0, 0], [-sp, 0, cp]])
    rx = np.array([[1.0, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def unit_sphere_grid() -> np.ndarray:
    """A sphere of unit radius as a (9, 16, 3) grid of points, for matplotlib surfaces."""
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 16), np.linspace(0, np.pi, 9))
    return np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], -1)


#: Drawing colour of obstacles in matplotlib.
GREY = "tab:gray"
