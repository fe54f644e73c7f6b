"""Verification on the original arm: every planner's output is measured here.

The errors are those of the paper (eqs. 14-16), evaluated through the
2*N*n-axis chain (:meth:`Arm.fk_chain`) from the planned active angles, never
from a planner's own model.  The direction error is
``atan2(|a_e x a_t|, a_e . a_t)``, the same angle as eq. 16's
``arccos(a_e . a_t)`` but resolved down to round-off.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .kinematics.arm import Arm
from .problem import Targets


def direction_angle(a, b) -> np.ndarray:
    """Angle in [rad] between unit vectors ``a`` and ``b`` (..., 3), accurate near 0 and pi."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    # |a x b| and a . b written out: np.cross's and the reductions' set-up cost more than the arithmetic on
    # a plan's few nodes (the same operations in the same order: equal to the bit)
    cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    return np.arctan2(np.sqrt(cx * cx + cy * cy + cz * cz), ax * bx + ay * by + az * bz)


@dataclass(frozen=True)
class Measured:
    """Per-node errors of a trajectory, measured on the 2Nn-axis chain."""

    positions: np.ndarray
    """(nodes, 3) tip positions reached [m]."""
    directions: np.ndarray
    """(nodes, 3) tip directions reached (unit)."""
    pos_err_m: np.ndarray
    """(nodes,) ``|p_t - p_e|`` [m]."""
    dir_err_deg: np.ndarray
    """(nodes,) angle between ``a_e`` and ``a_t`` [deg]."""
    box_violation_deg: np.ndarray
    """(nodes,) largest excess of any active angle over the box [deg], 0 inside."""
    relaxed_violation_deg: np.ndarray
    """(nodes,) largest excess of any ``alpha_i`` over the paper's eq. 29 [deg], 0 inside."""
    clearance_m: np.ndarray | None = None
    """(nodes,) clearance of the body (ARM.md section 7) [m], or None when the problem checks none."""
    nearest: list | None = None
    """(nodes,) the pair that sets each node's clearance (:class:`eqplan.scene.Nearest`)."""
    tensions: np.ndarray | None = None
    """(nodes, N m) the cable tensions that hold each node [N] (ARM.md section 10), or None without masses."""
    holdable: np.ndarray | None = None
    """(nodes,) whether each node's tensions keep ``[min_tension, max_tension]``."""
    violations: dict = field(default_factory=dict)
    """``{name: (nodes,) excess}`` over each constraint the planner was given
    (:meth:`eqplan.constraints.Constraint.violation`), 0 inside."""
    violation_units: dict = field(default_factory=dict)
    """``{name: unit}`` of :attr:`violations`."""


def body_clearances(arm: Arm, scene, active: np.ndarray) -> list:
    """The :class:`eqplan.scene.Nearest` of each configuration (..., N, 2), joint centres from the chain."""
    from .scene import chain_joint_centres, clearances

    flat = np.asarray(active, dtype=float).reshape(-1, arm.segments, 2)
    return clearances(scene, chain_joint_centres(arm, flat))


def measure(arm: Arm, active: np.ndarray, targets: Targets, scene=None, statics=None, constraints=(), start=None):
    """Errors of the active angles (nodes, N, 2) [rad] against the targets, on the chain;
    with a scene that checks anything, each node's clearance too; with a
    :class:`eqplan.statics.StaticsModel`, each node's tensions; with
    ``constraints`` (:class:`eqplan.constraints.Constraint`), each node's
    violation of each, from the flat ``start`` (2N) [rad].  Returns a :class:`Measured`."""
    frames = arm.fk_chain(active)
    pos, dirs = frames[:, :3, 3], frames[:, :3, 2]
    pos_err = np.linalg.norm(pos - targets.positions, axis=1)
    dir_err = np.degrees(direction_angle(dirs, targets.directions))
    box = np.degrees(arm.box.violation(active)).reshape(len(active), -1).max(axis=1)
    relaxed = np.degrees(arm.relaxed.violation(active)).max(axis=1)
    from .scene import checks_anything

    q0 = np.zeros(arm.dof) if start is None else start
    violations = {c.name: c.violation(active, q0) for c in constraints}
    units = {c.name: c.unit for c in constraints}
    tensions = holdable = None
    if statics is not None:
        dist = statics.distribute(np.asarray(active, dtype=float).reshape(len(active), -1))
        tensions, holdable = dist.tensions, dist.feasible
    clear = nearest = None
    if checks_anything(scene, arm):
        nearest = body_clearances(arm, scene, active)
        clear = np.array([n.clearance for n in nearest])
    return Measured(pos, dirs, pos_err, dir_err, box, relaxed, clear, nearest, tensions, holdable, violations, units)
