"""The box on the active angles: ``-limit <= q <= limit`` (the hardware box, ARM.md section 1; or, with
the paper's relaxed limit, the box ``|angle| <= alpha_max`` that contains the relaxed set).  Its
violation: the largest excess of any active angle over the box [deg]."""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..kinematics.arm import shared
from . import Constraint, Kind, builder


def box(arm, limits: str = "box") -> Constraint:
    """The box of ``limits``: ``box`` (the hardware box) or ``relaxed`` (the box around eq. 29's set).

    Built once per arm and process (its bounds read-only): every plan's solver starts from it."""
    if limits not in ("box", "relaxed"):
        raise InputError(f"limits: expected 'box' or 'relaxed', found {limits!r}")
    return shared(arm, f"{limits} constraint", lambda arm: _box(arm, limits))


def _box(arm, limits: str) -> Constraint:
    limit = arm.box if limits == "box" else arm.relaxed
    lb, ub = limit.bounds(arm.segments)
    lb.setflags(write=False)
    ub.setflags(write=False)

    def measure(active, _start):
        flat = np.abs(active.reshape(len(active), -1))
        return np.degrees(np.maximum(flat - ub, 0.0)).max(axis=1)

    name = "box" if limits == "box" else "relaxed box"
    return Constraint(name, Kind.BOUND, lambda q, _prev: q, lb, ub, arm.dof, measure, key=(limits,))


@builder
def of(problem, opts) -> Constraint | None:
    """The box of ``opts.limits`` (``box`` or ``relaxed``), or none for a planner without limits."""
    limits = getattr(opts, "limits", "box")
    return box(problem.arm, limits) if limits in ("box", "relaxed") else None
