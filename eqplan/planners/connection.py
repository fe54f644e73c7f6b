"""Certified connections between consecutive nodes whose executed curve crosses an obstacle.

Two nodes that are each clear can lie in different homotopy classes around an obstacle (a restart of the
node search found the second one elsewhere, and no configuration of the first class reaches its target):
no curve between them that keeps to the task's timing avoids the obstacle.  A connection joins them by a
path of straight lines in the active angles that keeps the margin (:func:`join`: the line itself, else
OMPL's RRTConnect between the two, with the same certificate as the approach, then shortcut); the task
motion passes along it between the two nodes (:mod:`eqplan.motion.connections`), and the executed curve
is certified again with it (:func:`connect_crossings`).  The task's node times are kept: a connection is
a detour within one node interval, so the motion is usually slowed (status ``too_fast``, with the factor),
never driven through the obstacle.  The planners connect only where nothing but the box and the clearance
binds the motion between nodes: a connection's waypoints are not held to a tension limit (``max_tension``)
or to a limit that couples consecutive nodes (``max_rate``), so with those a crossing stays ``collision``.
"""

from __future__ import annotations

import logging

import numpy as np

from .approach import FreeNodes, failing_lines, failing_pieces, sampled_path

log = logging.getLogger(__name__)

#: Crossings of one plan that get a connection search at most (each costs ``len(ATTEMPTS)`` of OMPL's
#: attempts, :data:`.approach.CHECKS` each, when no connection exists).
MAX_CONNECTIONS = 3
#: OMPL's attempts per connection: (motion checks, resolution), as :data:`.approach.ATTEMPTS`.
ATTEMPTS = (("cushioned", 0.01), ("certified", 0.01))


def join(clear, qa: np.ndarray, qb: np.ndarray, limits) -> tuple[np.ndarray | None, dict]:
    """A path (K, 2N) from ``qa`` to ``qb`` whose straight lines are certified to keep the margin, or None;
    and what was tried.  ``limits``: the planner's (``lb``, ``ub``, ``project``)."""
    qa, qb = np.ravel(qa).astype(float), np.ravel(qb).astype(float)
    if not failing_lines(clear, np.stack([qa, qb])):
        return np.stack([qa, qb]), {"method": "straight"}
    path, attempts = sampled_path(clear, qa, qb[None], limits, ATTEMPTS)
    return path, {"method": "RRTConnect", "attempts": attempts}


def connect_crossings(problem, clear, nodes: np.ndarray, crossing: list[int], limits):
    """Connections for the crossings of ``nodes`` (M+1, 2N): ``(connections {k: (V, 2N)}, the crossings
    left, info)``.

    crossing: the nodes ``k`` whose executed curve to node ``k + 1`` is not certified.  Each crossing in
    turn whose two nodes keep the margin (at most :data:`MAX_CONNECTIONS`) gets a path (:func:`join`); it is
    kept where the executed curve through it is certified (a connection also changes the curve's slopes at
    its two nodes: every piece is judged again, and a neighbour it breaks is a crossing of its own)."""
    from ..motion.timing import ExecutedCurve

    nodes = np.asarray(nodes, dtype=float).reshape(len(nodes), -1)
    box = problem.arm.joint_limit

    def failing(connections: dict) -> list[int]:
        return failing_pieces(clear, ExecutedCurve(nodes, problem.motion, problem.node_time, box, connections))

    free = FreeNodes(clear, nodes)  # an unreachable node's configuration may not keep the margin
    connections: dict[int, np.ndarray] = {}
    tried: dict[int, dict] = {}
    left = list(crossing)
    while len(tried) < MAX_CONNECTIONS:
        todo = [k for k in left if k not in tried and free(k) and free(k + 1)]
        if not todo:
            break
        k = todo[0]
        path, tried[k] = join(clear, nodes[k], nodes[k + 1], limits)
        if path is None:
            log.info("nodes %d and %d: no certified connection found", k, k + 1)
            continue
        for rest in (False, True):  # then at rest at both nodes (see motion.connections.REST)
            corners = np.vstack([path[:1], path[1:-1], path[-1:]]) if rest else path[1:-1]
            trial = {**connections, k: corners}
            now = failing(trial)
            if k not in now:
                break
        if k in now:
            tried[k]["kept"] = False  # the executed curve through the path, even from rest, is not certified
            continue
        connections, left = trial, now
        tried[k].update(kept=True, waypoints=len(path), rests=rest)
    info = {str(k): v for k, v in tried.items()}
    return connections, left, info
