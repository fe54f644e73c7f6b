"""Certified connections between consecutive nodes: waypoints that the task motion passes between them.

Where the executed curve from node ``k`` to node ``k + 1`` cannot keep the margin (the two nodes lie in
different homotopy classes around an obstacle, say), a planner may join them by a collision-free path
of straight lines in the active angles (:mod:`eqplan.planners.connection`): ``connections[k]`` holds its
interior corners (V, 2N) [rad], V >= 0 (none: the straight line itself).  The task motion then passes
through the nodes and, between node ``k`` and node ``k + 1``, along that path.

So that the executed curve follows the lines (and not a cubic that cuts their corners), each line is
sampled at :data:`SUBDIVISION` points passed from rest to rest: at times ``u`` equally spaced over the
line's share of the interval, at the fraction ``(1 - cos(pi u)) / 2`` of its length.  The shape-preserving
slopes (:mod:`.path`) of waypoints on one line are parallel to it (every secant is), so the curve is the
line itself except within the two parts next to each corner, where it moves little (4 % of each line).
With ``timing = "task"`` the lines share the time between the two nodes in proportion to the square root
of their largest angle change (a rest-to-rest line under an acceleration limit on every angle takes that
long), and node ``k`` is still reached ``k * node_time`` after the first node (times a common stretch when
the limits need one).
"""

from __future__ import annotations

import numpy as np

#: Points of each line of a connection (see the module docstring).
SUBDIVISION = 8
#: A connection whose corners begin (end) with its node itself rests at that node for this share of the
#: node interval: the node twice, so that the curve arrives at rest and the connection's first (last) line
#: is followed from (to) rest exactly, whatever the neighbouring pieces' slopes.
REST = 0.02


def expand(nodes: np.ndarray, connections: dict | None, node_time: float | None = None):
    """The waypoints of the task motion through ``nodes`` (M+1, 2N) and ``connections``.

    Returns ``(waypoints (W, 2N), knots (W,) or None, node_index (M+1,))``: ``waypoints[node_index[k]]``
    is node ``k``; ``knots`` (with ``node_time``): the times [s] at which the task timing passes each
    waypoint, node ``k`` at ``k * node_time``.  Without connections the nodes themselves."""
    w = np.asarray(nodes, dtype=float).reshape(len(nodes), -1)
    index = np.arange(len(w))
    if not connections:
        return w, None if node_time is None else index * float(node_time), index
    points, knots, index = [w[0]], [0.0], [0]
    for k in range(len(w) - 1):
        t0 = k * (node_time or 0.0)
        if k in connections:
            corners = np.asarray(connections[k], dtype=float).reshape(-1, w.shape[1])
            # a connection that starts (ends) with its node rests there: the node again, REST later (earlier)
            rests = (
                len(corners) > 0 and np.array_equal(corners[0], w[k]),
                len(corners) > 0 and np.array_equal(corners[-1], w[k + 1]),
            )
            line = np.vstack([w[k], corners, w[k + 1]])
            line = line[np.concatenate([[True], np.abs(np.diff(line, axis=0)).max(axis=1) > 0])]  # repeats
            if len(line) < 2:  # node k + 1 is node k
                line = np.vstack([w[k], w[k + 1]])
            u = np.arange(1, SUBDIVISION + 1) / SUBDIVISION
            f = 0.5 * (1.0 - np.cos(np.pi * u))  # the fraction of the line's length passed at time u
            f[-1] = 1.0
            dense = np.vstack([a + f[:, None] * (b - a) for a, b in zip(line[:-1], line[1:], strict=True)])
            dense[SUBDIVISION - 1 :: SUBDIVISION] = line[1:]  # the corners and node k + 1 exactly
            root = np.sqrt(np.abs(np.diff(line, axis=0)).max(axis=1))
            share = root / root.sum() if root.sum() > 0 else np.full(len(root), 1.0 / len(root))
            start = np.concatenate([[0.0], np.cumsum(share)[:-1]])
            times = (start[:, None] + share[:, None] * u[None]).ravel()
            times[-1] = 1.0
            lo, hi = REST * rests[0], 1.0 - REST * rests[1]
            times = lo + times * (hi - lo)
            if rests[0]:
                points.append(w[k])
                knots.append(t0 + lo * (node_time or 0.0))
            points.extend(dense)
            knots.extend(t0 + times * (node_time or 0.0))
            if rests[1]:
                points.append(w[k + 1])
                knots.append(t0 + (node_time or 0.0))
        else:
            points.append(w[k + 1])
            knots.append(t0 + (node_time or 0.0))
        index.append(len(points) - 1)
    out = np.array(points)
    return out, None if node_time is None else np.array(knots), np.array(index)
