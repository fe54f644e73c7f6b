"""A joint-rate limit between consecutive nodes: ``|q_k - q_{k-1}| <= max_rate * node_time`` per angle.
Its violation: the largest excess of any angle's change from the node before [deg]."""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from . import Constraint, Kind, builder


def rate(arm, reach: float) -> Constraint:
    """``reach``: the largest change of any angle from one node to the next [rad] (finite, > 0)."""
    if not (isinstance(reach, (int, float)) and math.isfinite(reach) and reach > 0):
        raise InputError(f"rate limit: expected a finite change per node > 0 rad, found {reach!r}")

    def measure(active, _start):
        flat = active.reshape(len(active), -1)
        out = np.zeros(len(flat))
        out[1:] = np.degrees(np.maximum(np.abs(np.diff(flat, axis=0)) - reach, 0.0)).max(axis=1, initial=0.0)
        return out

    lim = np.full(arm.dof, reach)
    return Constraint("rate", Kind.COUPLED_BOUND, lambda q, prev: q - prev, -lim, lim, arm.dof, measure, key=(reach,))


@builder
def of(problem, opts) -> Constraint | None:
    """The rate limit of ``opts.max_rate`` [rad/s] over the problem's node time, when given."""
    max_rate = getattr(opts, "max_rate", None)
    return None if max_rate is None else rate(problem.arm, max_rate * problem.node_time)
