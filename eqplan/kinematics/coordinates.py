"""Active angles ``(pitch_i, yaw_i)`` and the paper's equivalent angles ``(beta_i, alpha_i)``.

Each segment's ``alpha_i`` is its bend per joint and ``beta_i`` the direction of
the bend axis ``(cos beta, sin beta, 0)`` in the segment's own base frame (the
frame carried through segments ``1..i-1``, see :mod:`.equivalent`).  They
satisfy the paper's ``cos(alpha) = cos(pitch) cos(yaw)`` (eqs. 21-23).

The inverse (the paper's eq. 24, corrected for ARM.md's axes, in which the
paper's eq. 22 gives the in-plane direction instead of the plane normal, a
90 deg shift of beta) is

    pitch = atan2(sin(alpha) cos(beta), cos(alpha))
    yaw   = asin(sin(alpha) sin(beta))

Convention at the straight segment: ``alpha = 0`` has no bend axis, and
``beta`` is reported as 0 there (never NaN).  A negative ``alpha`` is read as
the same bend as ``(beta + pi, -alpha)``.
"""

from __future__ import annotations

import numpy as np

from .equivalent import swing_twist
from .rotations import NUMPY


def active_to_equivalent(active, xp=NUMPY):
    """(..., N, 2) active angles [rad] -> ``(beta, alpha)``, each (..., N) [rad].

    ``alpha`` is in ``[0, pi)`` and ``beta`` in ``(-pi, pi]``; ``beta = 0`` where
    ``alpha = 0``.  Accurate to round-off for tiny angles (no ``arccos``).
    """
    if xp is NUMPY:
        active = np.asarray(active, dtype=float)
        pitch, yaw = active[..., 0], active[..., 1]
    else:
        pitch, yaw = active
    c, vx, vy, _, _ = swing_twist(pitch, yaw, xp)
    s2 = vx * vx + vy * vy
    alpha = 2 * xp.atan2(xp.sqrt(s2), c)
    beta = xp.where(s2 == 0, 0.0 * vx, xp.atan2(vy, vx))
    return beta, alpha


def equivalent_to_active(beta, alpha, xp=NUMPY):
    """``(beta, alpha)`` [rad], each (..., N) -> active angles (..., N, 2) [rad].

    With the CasADi back-end returns the tuple ``(pitch, yaw)`` instead.
    """
    sa, ca_ = xp.sin(alpha), xp.cos(alpha)
    sb, cb = xp.sin(beta), xp.cos(beta)
    pitch = xp.atan2(sa * cb, ca_)
    yaw = xp.atan2(sa * sb, xp.sqrt(ca_ * ca_ + (sa * cb) ** 2))
    if xp is NUMPY:
        return np.stack([pitch, yaw], axis=-1)
    return pitch, yaw


def relaxed_alpha_max(joint_limit: float) -> float:
    """The paper's eq. 29: the largest alpha [rad] that the box ``|pitch|, |yaw| <= limit`` allows.

    ``arccos(cos^2 limit)``; 21.09 deg for a 15 deg box.  The circle
    ``alpha <= alpha_max`` contains the box, so it is looser than the robot.
    """
    return float(np.arccos(np.cos(joint_limit) ** 2))
