"""Quaternion and rotation helpers written once for two back-ends.

Every function takes an ``xp`` namespace: :data:`NUMPY` evaluates numbers
(arrays broadcast over leading axes), :data:`CASADI` builds CasADi SX
expressions.  Writing the formulas once keeps the symbolic model (used for
automatic Jacobians) and the numeric batch model identical by construction.

Quaternions are ``(w, x, y, z)`` tuples of scalars or arrays, Hamilton
convention, acting on column vectors.
"""

from __future__ import annotations

from types import SimpleNamespace

import casadi as ca
import numpy as np

NUMPY = SimpleNamespace(sin=np.sin, cos=np.cos, sqrt=np.sqrt, atan2=np.arctan2, where=np.where, name="numpy")
"""Numeric back-end (``where`` evaluates both branches; callers silence warnings)."""

CASADI = SimpleNamespace(sin=ca.sin, cos=ca.cos, sqrt=ca.sqrt, atan2=ca.atan2, where=ca.if_else, name="casadi")
"""Symbolic back-end.  ``if_else`` on SX masks the branch not taken, NaN included."""


def qmul(a, b):
    """Hamilton product ``a * b`` of two quaternions."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return (
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    )


def qrotate(q, v):
    """Rotate the 3-vector ``v = (vx, vy, vz)`` by the unit quaternion ``q``."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 (q_vec x v);  v' = v + w t + q_vec x t
    tx = 2 * (y * vz - z * vy)
    ty = 2 * (z * vx - x * vz)
    tz = 2 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def qmatrix(q):
    """Rotation matrix of a unit quaternion, as nested rows ``[[r00, r01, r02], ...]``."""
    w, x, y, z = q
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]


def rot_x(a, xp):
    """Rotation matrix about x by ``a`` [rad] (nested rows)."""
    c, s = xp.cos(a), xp.sin(a)
    return [[1, 0, 0], [0, c, -s], [0, s, c]]


def rot_y(a, xp):
    """Rotation matrix about y by ``a`` [rad] (nested rows)."""
    c, s = xp.cos(a), xp.sin(a)
    return [[c, 0, s], [0, 1, 0], [-s, 0, c]]


def rot_z(a, xp):
    """Rotation matrix about z by ``a`` [rad] (nested rows)."""
    c, s = xp.cos(a), xp.sin(a)
    return [[c, -s, 0], [s, c, 0], [0, 0, 1]]
