"""The arm's body for planning: every joint centre and its Jacobian, in one compiled call.

Joint centre ``k`` (k = 0..N n) is the origin of the frame after ``k``
subsegments (ARM.md section 7).  On the equivalent arm, the position after
``j`` bends of a segment is the segment end's closed form with ``j`` in place
of ``n`` (:func:`.equivalent.segment`), carried by the frames of the
segments before it: nothing loops over the 2Nn-axis chain.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .arm import Arm, shared
from .equivalent import joint_centre_points
from .evaluate import BatchFunction, FastFunction, compiled
from .rotations import CASADI

#: Configurations per call of the compiled map of :meth:`BodyModel.centres` (dense checks of lines).
MANY_CHUNK = 256


def centres_sym(arm: Arm, q: ca.SX) -> ca.SX:
    """(N n + 1) x 3 SX joint centres of the flat active vector ``q`` (:func:`.equivalent.joint_centre_points`)."""
    n = arm.segments
    points = joint_centre_points(
        [q[2 * i] for i in range(n)], [q[2 * i + 1] for i in range(n)], arm.joints_per_segment, arm.link_lengths, CASADI
    )
    return ca.vertcat(ca.SX.zeros(1, 3), *(ca.horzcat(*c) for c in points[1:]))


class BodyModel:
    """``__call__(q)`` -> joint centres (K, 3) [m] and their Jacobian (K, 3, 2N) [m/rad]; thread-safe."""

    def __init__(self, arm: Arm):
        q = arm.q_sym
        c = centres_sym(arm, q)
        flat = ca.vec(c.T)  # x0, y0, z0, x1, ...
        self.count = c.shape[0]
        self.dof = arm.dof
        self.function = ca.Function("body", [q], [ca.vertcat(flat, ca.vec(ca.densify(ca.jacobian(flat, q))))])
        self._fast = FastFunction(compiled(self.function))
        self.centres_function = ca.Function("centres", [q], [flat])
        """``q -> `` the joint centres, flat ``(x0, y0, z0, x1, ...)``: for symbolic use."""
        self._many = BatchFunction(self.centres_function, chunk=MANY_CHUNK)

    def centres(self, q) -> np.ndarray:
        """(S, K, 3) joint centres [m] of many flat configurations ``q`` (S, 2N): a compiled map."""
        q = np.asarray(q, dtype=float).reshape(-1, self.dof)
        return self._many(q).reshape(len(q), self.count, 3)

    def __call__(self, q) -> tuple[np.ndarray, np.ndarray]:
        v = self._fast(np.asarray(q, dtype=float).reshape(-1))[0]
        n3 = 3 * self.count
        centres = v[:n3].reshape(self.count, 3).copy()
        jac = v[n3:].reshape(self.dof, n3).T.reshape(self.count, 3, self.dof).copy()
        return centres, jac


def body_model(arm: Arm) -> BodyModel:
    """The :class:`BodyModel` of ``arm``, built once per process."""
    return shared(arm, "body_model", BodyModel)
