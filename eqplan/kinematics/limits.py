"""Joint-limit descriptions that planners turn into constraints.

:class:`BoxLimit` is the robot's hardware box on every active angle (ARM.md
section 1); :class:`RelaxedLimit` is the paper's eq. 29 on the equivalent
bend angle, ``alpha_i <= arccos(cos^2 limit)``, which contains the box.  In
active angles the relaxed limit is the smooth inequality
``cos(pitch_i) cos(yaw_i) >= cos(alpha_max)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .coordinates import active_to_equivalent


@dataclass(frozen=True)
class BoxLimit:
    """``-limit <= pitch_i, yaw_i <= +limit`` for every segment."""

    limit: float
    """Half-width of the box in [rad]."""

    name = "box"

    def violation(self, active) -> np.ndarray:
        """Excess of each active angle over the box in [rad], 0 inside; shape of ``active``."""
        return np.maximum(np.abs(np.asarray(active, dtype=float)) - self.limit, 0.0)

    def bounds(self, segments: int) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds on the flat active vector ``(pitch_1, yaw_1, ...)`` [rad]."""
        ub = np.full(2 * segments, self.limit)
        return -ub, ub


@dataclass(frozen=True)
class RelaxedLimit:
    """``0 <= alpha_i <= alpha_max`` (paper eq. 29): looser than the box."""

    alpha_max: float
    """Largest bend per joint in [rad]."""

    name = "relaxed"

    def violation(self, active) -> np.ndarray:
        """Excess of each ``alpha_i`` over ``alpha_max`` in [rad], 0 inside; shape (..., N)."""
        _, alpha = active_to_equivalent(active)
        return np.maximum(alpha - self.alpha_max, 0.0)

    def bounds(self, segments: int) -> tuple[np.ndarray, np.ndarray]:
        """The box ``|pitch_i|, |yaw_i| <= alpha_max`` that contains the relaxed set, flat [rad].

        ``alpha >= |pitch|`` and ``>= |yaw|``, so no relaxed pose leaves it.
        """
        ub = np.full(2 * segments, self.alpha_max)
        return -ub, ub

    def cos_bound(self) -> float:
        """The bound in active angles: ``cos(pitch) cos(yaw) >= cos_bound()``."""
        return float(np.cos(self.alpha_max))
