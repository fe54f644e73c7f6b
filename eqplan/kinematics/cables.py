"""The driving cables (ARM.md section 9): their displacements as functions of the active angles.

Segment ``i`` has ``m`` cables; cable ``k`` runs through holes at radius ``r``
at the angle ``sigma(i, k) = first_angle + (i - 1) stagger + (k - 1) 360/m``
about each link's z axis, in disks at ``h`` on either side of every joint
centre.  Across one joint of rotation ``R`` it has the length

    l(R, sigma) = | R (w + h e_z) - (w - h e_z) |,   w = r (cos sigma, sin sigma, 0),

``2 h`` when the joint is straight.  The cables of segment ``i`` cross every
joint of segments ``1 .. i-1`` and, with ``routing = "active"``, the first
joint of segment ``i`` (they end on its distal disk), with ``routing =
"segment"`` every joint of segment ``i``.  The displacement ``cable_i_k`` [m]
is the sum of ``l - 2 h`` over the joints it crosses (positive: paid out).

The joints of a segment all take the segment's ``(pitch, yaw)``: the odd ones
``Rx(pitch) Ry(yaw)``, the even ones ``Ry(yaw) Rx(pitch)``, so a cable that
crosses a whole segment crosses ``ceil(n/2)`` joints of the first kind and
``floor(n/2)`` of the second: the sum is a closed form in ``n``, with no loop
over the joints.  Everything is a CasADi expression of the flat active
vector, so the Jacobian ``J_L = dL/dq`` [m/rad] and the second derivative
along a direction come from automatic differentiation.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .arm import Arm, shared
from .evaluate import BatchFunction, LazyFunction
from .rotations import CASADI, rot_x, rot_y

ROUTINGS = ("active", "segment")


@dataclass(frozen=True)
class Cables:
    """The cable layout of an arm (ARM.md section 9); lengths in [m], angles in [rad]."""

    per_segment: int
    """m, cables per segment (>= 1)."""
    radius: float
    """r, radius of the cable holes [m]."""
    disk_offset: float
    """h, distance of each disk from its joint centre [m]."""
    first_angle: float
    """Angle of cable 1 of segment 1 about the link's z axis [rad]."""
    stagger: float
    """Extra angle per segment [rad]."""
    routing: str = "active"
    """``active``: a segment's cables end after its first joint; ``segment``: after its last."""
    max_speed: float | None = None
    """Optional speed limit of every cable [m/s], held by the motion."""
    min_tension: float = 0.0
    """Every cable keeps at least this tension [N] (pretension; ARM.md section 10)."""
    max_tension: float | None = None
    """Optional largest tension of any cable [N]: the planners keep every configuration holdable within it."""

    @property
    def without_tensions(self) -> Cables:
        """The same cables without the tension bounds: what the cable model depends on."""
        return dataclasses.replace(self, min_tension=0.0, max_tension=None)

    def angle(self, segment: int, cable: int) -> float:
        """``sigma(i, k)`` [rad] for 1-based ``segment`` and ``cable``."""
        return self.first_angle + (segment - 1) * self.stagger + (cable - 1) * 2 * math.pi / self.per_segment

    def names(self, segments: int) -> list[str]:
        """Column names ``cable_i_k``, segment-major."""
        return [f"cable_{i}_{k}" for i in range(1, segments + 1) for k in range(1, self.per_segment + 1)]


def _mat(m):
    return ca.vertcat(*[ca.horzcat(*row) for row in m])


def cable_length(rot, sigma: float, radius: float, offset: float):
    """``l(R, sigma)`` for a 3x3 CasADi rotation ``rot`` [m]."""
    w = ca.DM([radius * math.cos(sigma), radius * math.sin(sigma), 0.0])
    ez = ca.DM([0.0, 0.0, offset])
    return ca.norm_2(rot @ (w + ez) - (w - ez))


def displacements_sym(arm: Arm, cables: Cables, q: ca.SX) -> ca.SX:
    """(N m) SX displacements ``cable_i_k`` [m], segment-major, of the flat active vector ``q``."""
    n, h = arm.joints_per_segment, cables.disk_offset
    odd_count, even_count = (n + 1) // 2, n // 2
    joints = []  # per segment: (Rx Ry, Ry Rx)
    for i in range(arm.segments):
        rx, ry = _mat(rot_x(q[2 * i], CASADI)), _mat(rot_y(q[2 * i + 1], CASADI))
        joints.append((rx @ ry, ry @ rx))
    out = []
    for i in range(arm.segments):
        for k in range(1, cables.per_segment + 1):
            sigma = cables.angle(i + 1, k)

            def excess(rot, sigma=sigma):
                return cable_length(rot, sigma, cables.radius, h) - 2 * h

            total = 0
            for before in range(i):  # every joint of the segments below
                odd, even = joints[before]
                total += odd_count * excess(odd) + (even_count * excess(even) if even_count else 0)
            odd, even = joints[i]
            if cables.routing == "active":
                total += excess(odd)
            else:
                total += odd_count * excess(odd) + (even_count * excess(even) if even_count else 0)
            out.append(total)
    return ca.vertcat(*out)


class CableModel:
    """Compiled cable displacements of one arm and layout.

    * :meth:`__call__`: ``(L, J_L)`` at one configuration (N, 2) [rad]:
      displacements (N m) [m] and their Jacobian (N m, 2N) [m/rad];
    * :meth:`along`: for many samples of a path ``q(s)`` with ``q'`` and
      ``q''``, the displacements, ``L' = J_L q'`` and ``L'' = J_L q'' + q'^T H q'``
      (for path parametrisation and cable rates).
    Thread-safe (see :mod:`.evaluate`).
    """

    def __init__(self, arm: Arm, cables: Cables):
        self.arm, self.cables = arm, cables
        q = arm.q_sym
        v, a = ca.SX.sym("v", arm.dof), ca.SX.sym("a", arm.dof)
        disp = displacements_sym(arm, cables, q)
        jac = ca.jacobian(disp, q)
        self.count = disp.numel()
        self.function = ca.Function("cables", [q], [disp, ca.densify(jac)], ["q"], ["L", "J"])
        d1 = ca.jtimes(disp, q, v)
        d2 = ca.jtimes(d1, q, v) + ca.jtimes(disp, q, a)
        path = ca.Function("cables_path", [ca.vertcat(q, v, a)], [ca.vertcat(disp, d1, d2)])
        self._fast = LazyFunction(self.function)  # compiled on the first call: the motion may only need _path
        self._path = BatchFunction(path, chunk=512)  # paths are sampled by the thousand, not the 100,000

    def __call__(self, active) -> tuple[np.ndarray, np.ndarray]:
        q = np.asarray(active, dtype=float).reshape(-1)
        disp, jac = self._fast(q)
        return disp.copy(), jac.reshape(self.arm.dof, self.count).T.copy()

    def along(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(L, L', L'')``, each (samples, N m), for samples (samples, 2N) of ``q, q', q''``."""
        out = self._path(np.hstack([q, dq, ddq]))
        c = self.count
        return out[:, :c], out[:, c : 2 * c], out[:, 2 * c :]


def cable_model(arm: Arm, cables: Cables) -> CableModel:
    """The :class:`CableModel` of ``arm`` and ``cables``, built once per process."""
    layout = cables.without_tensions  # one compiled model whatever the tension bounds
    return shared(arm, ("cables", layout), lambda a: CableModel(a, layout))
