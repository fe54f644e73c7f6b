"""A joint-rate limit between consecutive nodes: ``|q_k - q_{k-1}| <= max_rate * node_time`` per angle."""

from __future__ import annotations

import numpy as np

from . import Constraint


def rate(arm, reach: float) -> Constraint:
    """``reach``: the largest change of any angle from one node to the next [rad]."""
    return Constraint(
        "rate", lambda q, prev: q - prev, np.full(arm.dof, -reach), np.full(arm.dof, reach), arm.dof, True, True
    )
