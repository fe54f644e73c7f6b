"""The box on the active angles: ``-limit <= q <= limit`` (the hardware box, ARM.md section 1; or, with
the paper's relaxed limit, the box ``|angle| <= alpha_max`` that contains the relaxed set).  Its
violation: the largest excess of any active angle over the box [deg]."""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from . import Constraint, Kind, builder


def box(arm, limits: str = "box") -> Constraint:
    """The box of ``limits``: ``box`` (the hardware box) or ``relaxed`` (the box around eq. 29's set)."""
    if limits not in ("box", "relaxed"):
        raise InputError(f"limits: expected 'box' or 'relaxed', found {limits!r}")
    limit = arm.box if limits == "box" else arm.relaxed
    lb, ub = limit.bounds(arm.segments)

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
