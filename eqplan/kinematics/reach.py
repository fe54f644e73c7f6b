"""Cheap necessary conditions of reachability: targets no planner needs to search for.

Every bound here holds for every configuration inside the box, so a target
that breaks one by more than the tolerance is out of reach *for sure*, and a
planner can say so at once instead of searching (ARM.md section 1: joint
centre 0 at the base origin, link ``k`` along the z axis of the frame after
joint ``k``, the tip frame's z axis along the last link).

* **Reach.**  The last link ends at the tip ``p`` and points along the tip
  direction ``a``, so the last joint centre ``c = p - L_N a`` must lie within
  the rest of the arm, ``|c| <= n sum(L_i) - L_N``.  This implies (and is
  tighter than) ``|p| <= n sum(L_i)``.
* **Direction.**  One universal joint turns its link's z axis by
  ``arccos(cos(pitch) cos(yaw))`` (for ``Rx Ry`` and ``Ry Rx`` alike), at most
  ``delta = arccos(cos^2 limit)`` inside the box; by the triangle inequality
  on the sphere the tip's z axis is within ``N n delta`` of the base's +z.

The bounds are necessary, not sufficient: a target that passes them may
still be out of reach (the planners' searches decide that).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ReachBounds:
    """The necessary conditions above for one arm, and the check of targets against them."""

    length: float
    """Length of the straight arm, ``n * sum(L_i)`` [m]."""
    last_link: float
    """``L_N``, the length of the last link [m]."""
    max_tilt: float
    """Largest angle between the tip's z axis and the base's +z [rad] (``pi`` when the bound is void)."""

    @classmethod
    def of(cls, arm, joint_limit: float | None = None) -> ReachBounds:
        """Bounds of ``arm`` with its box, or with a box of ``joint_limit`` [rad] per angle."""
        limit = arm.joint_limit if joint_limit is None else joint_limit
        delta = math.acos(math.cos(limit) ** 2)
        tilt = min(math.pi, arm.segments * arm.joints_per_segment * delta)
        return cls(arm.length, arm.link_lengths[-1], tilt)

    def excess(self, positions, directions) -> tuple[np.ndarray, np.ndarray]:
        """By how much each target breaks each bound (0 when it keeps it).

        positions (..., 3) [m], unit directions (..., 3).  Returns the reach
        excess [m] and the direction excess [rad], each (...,).
        """
        p, a = np.asarray(positions, dtype=float), np.asarray(directions, dtype=float)
        c = p - self.last_link * a
        centre = np.sqrt((c * c).sum(axis=-1))  # |c|, without np.linalg.norm's dispatch (a plan's microseconds)
        reach = np.maximum(centre - (self.length - self.last_link), 0.0)
        tilt = np.arctan2(np.hypot(a[..., 0], a[..., 1]), a[..., 2])
        return reach, np.maximum(tilt - self.max_tilt, 0.0)

    def refusals(self, positions, directions, pos_tol: float, dir_tol: float) -> dict[int, str]:
        """``{node: reason}`` of the targets that break a bound by more than the tolerances.

        pos_tol [m], dir_tol [rad]: a target within the tolerance of a bound
        can still be met to the tolerance, so it is not refused.
        """
        out: dict[int, str] = {}
        if self._none_refused(positions, directions, pos_tol, dir_tol):
            return out  # the common case, without the searches for the refused nodes
        reach, tilt = self.excess(positions, directions)
        for k in np.flatnonzero(reach > pos_tol):
            out[int(k)] = (
                f"{reach[k]:.3g} m beyond the arm's reach (last joint centre farther from the base "
                f"than the arm's {self.length - self.last_link:.4g} m before its last link)"
            )
        for k in np.flatnonzero(tilt > dir_tol):
            out.setdefault(
                int(k),
                f"direction {math.degrees(tilt[k] + self.max_tilt):.4g} deg from the base's +z; "
                f"the box allows at most {math.degrees(self.max_tilt):.4g} deg",
            )
        return out

    def _none_refused(self, positions, directions, pos_tol: float, dir_tol: float) -> bool:
        """Whether no target breaks a bound by more than the tolerances, for sure: ``|c| <= R + pos_tol``
        tested squared with a relative slack of 1e-12 (far above the round-off of either form), and no
        direction bound when ``max_tilt + dir_tol >= pi``; False sends the targets to :meth:`excess`.
        A plan's few microseconds: no square root, no arctangent."""
        if self.max_tilt + dir_tol < math.pi:
            return False
        p, a = np.asarray(positions, dtype=float), np.asarray(directions, dtype=float)
        c = p - self.last_link * a
        farthest = float((c * c).sum(axis=-1).max(initial=0.0))
        return farthest <= (self.length - self.last_link + pos_tol) ** 2 * (1 - 1e-12)
