"""Insertion along the tip's own axis: how a snake arm threads an opening.

A target behind a window, inside a box or between pipes is reached the way
such arms are run: the tip goes in along its own axis and the body follows.
Planned backwards, that is a *retraction*: from a node configuration, the
tip slides back along its axis (``p(s) = p - s a``, direction ``a`` held)
in stations :data:`STEP` apart, each station converged from the one before
by the node solver's Gauss-Newton with the clearance rows (so the body
keeps the margin and uses its redundancy to stay off the obstacles), until
the straight line in active angles from the start to a station keeps the
margin (checked densely, :func:`.approach.failing_lines`).  The approach is
then that line and the stations in reverse (straight lines between them,
each certified the same way), shortened where a longer straight line is
certified too (:func:`shortcut`).

The same slide run forwards is a node search: from a configuration whose
tip is outside the opening on the target's axis (reached from the start by
the node solver's search), the tip slides in to the target (:func:`insert`).

The solver is the ``qp`` node solver (:class:`eqplan.planners.qp.NodeSolver`
or any object with its ``converge`` and ``limits``); all angles in [rad],
lengths in [m].
"""

from __future__ import annotations

import logging
import math

import numpy as np

from .approach import failing_lines

log = logging.getLogger(__name__)

#: Distance [m] the tip slides between two stations.
STEP = 0.02
#: Longest retraction [m] (beyond it the approach is left to the sampling planner).
LONGEST = 1.2
#: Tolerances of a station [m], [rad]: stations are waypoints of the approach, not task nodes.
STATION_TOL = 1e-7


def slide(solver, q, p, a, s_from: float, s_to: float, step: float = STEP) -> np.ndarray:
    """(K, 2N) stations from ``q`` (whose tip is at ``p - s_from a``) as the tip slides to ``p - s_to a``,
    direction ``a`` held; ``q`` first.  Ends early where a station cannot be reached clear."""
    bounds = (solver.limits.lb, solver.limits.ub)
    tol = dict(pos_tol=STATION_TOL, dir_tol=STATION_TOL)
    count = max(1, math.ceil(abs(s_to - s_from) / step - 1e-9))
    out = [np.asarray(q, dtype=float)]
    for s in np.linspace(s_from, s_to, count + 1)[1:]:
        q2, ok = solver.converge(out[-1], p - s * a, a, bounds, posture=False, max_iter=solver.opts.max_iter, **tol)[:2]
        if not ok:
            log.debug("slide stopped at s = %.3f m", s)
            break
        out.append(q2)
    return np.array(out)


def retraction(solver, clear, q_node, p, a) -> np.ndarray:
    """(K, 2N) stations from ``q_node`` outwards as the tip slides back along its axis, up to
    :data:`LONGEST`; the lines between consecutive stations certified (the first that is not ends it)."""
    stations = slide(solver, q_node, p, a, 0.0, LONGEST)
    bad = failing_lines(clear, stations)
    return stations[: bad[0] + 1] if bad else stations


def to_start(clear, start, stations) -> np.ndarray | None:
    """The approach (K, 2N) from ``start`` through the first station, from the farthest in, whose straight
    line from the start is certified, then the stations back to the node; None when there is none."""
    for j in range(len(stations) - 1, 0, -1):
        if not failing_lines(clear, np.stack([start, stations[j]])):
            return shortcut(clear, np.vstack([start[None], stations[j::-1]]))
    return None


def insert(solver, clear, q_out, p, a, s_out: float) -> np.ndarray | None:
    """Stations (K, 2N) from ``q_out`` (tip at ``p - s_out a``) sliding in to the target ``(p, a)``, every
    line between them certified; None when the slide stops short."""
    stations = slide(solver, q_out, p, a, s_out, 0.0)
    if len(stations) < math.ceil(s_out / STEP - 1e-9) + 1 or failing_lines(clear, stations):
        return None
    return stations


def shortcut(clear, path: np.ndarray) -> np.ndarray:
    """The path with waypoints dropped where the straight line that replaces them is certified too
    (greedy, from each kept waypoint the farthest one it reaches)."""
    keep = [0]
    i, n = 0, len(path)
    while i < n - 1:
        lo, hi = i + 1, n - 1  # lo is always reachable (an existing certified line)
        if not failing_lines(clear, path[[i, hi]]):
            lo = hi
        else:
            while hi - lo > 1:  # the farthest reachable waypoint (most lines that fail fail long)
                mid = (lo + hi) // 2
                if failing_lines(clear, path[[i, mid]]):
                    hi = mid
                else:
                    lo = mid
        keep.append(lo)
        i = lo
    return path[keep]
