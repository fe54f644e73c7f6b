"""The box on the active angles: ``-limit <= q <= limit`` (the hardware box, ARM.md section 1; or, with
the paper's relaxed limit, the box ``|angle| <= alpha_max`` that contains the relaxed set)."""

from __future__ import annotations

from . import Constraint


def box(arm, limits: str = "box") -> Constraint:
    limit = arm.box if limits == "box" else arm.relaxed
    lb, ub = limit.bounds(arm.segments)
    return Constraint("box", lambda q, _prev: q, lb, ub, arm.dof, simple=True)
