"""The paper's relaxed limit (eq. 29) in active angles: ``cos(pitch_i) cos(yaw_i) >= cos(alpha_max)``.
Its violation: the largest excess of any ``alpha_i`` over ``alpha_max`` [deg]; its projection: each
segment's angles shrunk radially onto the limit."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from . import Constraint, Kind, builder

#: Bisection steps of the radial projection (2^-60 of the angles: below round-off).
BISECTIONS = 60


def relaxed(arm) -> Constraint:
    n = arm.segments
    cmin = arm.relaxed.cos_bound()

    def g(q, _prev):
        return ca.vertcat(*(ca.cos(q[2 * i]) * ca.cos(q[2 * i + 1]) for i in range(n)))

    def measure(active, _start):
        return np.degrees(arm.relaxed.violation(active)).max(axis=1)

    def project(q):
        """Each segment's (pitch, yaw) scaled towards 0 until ``cos(s p) cos(s y) >= cos(alpha_max)``."""
        pairs = np.array(q, dtype=float).reshape(-1, 2)
        c = np.cos(pairs[:, 0]) * np.cos(pairs[:, 1])
        for i in np.flatnonzero(c < cmin):
            lo, hi = 0.0, 1.0
            for _ in range(BISECTIONS):
                mid = 0.5 * (lo + hi)
                if math.cos(mid * pairs[i, 0]) * math.cos(mid * pairs[i, 1]) >= cmin:
                    lo = mid
                else:
                    hi = mid
            pairs[i] *= lo
        return pairs.reshape(-1)

    return Constraint(
        "relaxed", Kind.ROW, g, np.full(n, cmin), np.full(n, np.inf), arm.dof, measure, key=(cmin,), project=project
    )


@builder
def of(problem, opts) -> Constraint | None:
    """The relaxed limit when ``opts.limits == "relaxed"``."""
    return relaxed(problem.arm) if getattr(opts, "limits", "box") == "relaxed" else None
