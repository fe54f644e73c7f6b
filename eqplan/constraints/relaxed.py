"""The paper's relaxed limit (eq. 29) in active angles: ``cos(pitch_i) cos(yaw_i) >= cos(alpha_max)``."""

from __future__ import annotations

import casadi as ca
import numpy as np

from . import Constraint


def relaxed(arm) -> Constraint:
    n = arm.segments

    def g(q, _prev):
        return ca.vertcat(*(ca.cos(q[2 * i]) * ca.cos(q[2 * i + 1]) for i in range(n)))

    return Constraint("relaxed", g, np.full(n, arm.relaxed.cos_bound()), np.full(n, np.inf), arm.dof)
