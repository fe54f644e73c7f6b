"""The ``[motion]`` table (ARM.md section 8): the limits and the sampling of the motion."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import InputError

TIMINGS = ("task", "fastest")


@dataclass(frozen=True)
class MotionSettings:
    """Rate limits of every active angle and how the motion is timed and sampled.

    Defaults are ARM.md's: 30 deg/s, 60 deg/s^2, 0.01 s, task timing.
    """

    max_velocity: float = math.radians(30.0)
    """Largest rate of every active angle [rad/s]."""
    max_acceleration: float = math.radians(60.0)
    """Largest acceleration of every active angle [rad/s^2]."""
    control_period: float = 0.01
    """Sample period of ``motion.csv`` [s]."""
    timing: str = "task"
    """``task``: node ``k`` at ``k * node_time`` after the first; ``fastest``: as fast as the limits allow."""

    def __post_init__(self):
        for name in ("max_velocity", "max_acceleration", "control_period"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputError(f"{name} must be a finite number > 0, got {v!r}")
        if self.timing not in TIMINGS:
            raise InputError(f"timing must be one of {TIMINGS}, got {self.timing!r}")
