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

The solver is the ``qp`` node solver (``eqplan.planners.node_solver.NodeSolver``:
its ``converge``, ``limits``, ``clear``, ``qp``, ``opts`` and ``task_rows``);
all angles in [rad], lengths in [m].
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
    direction ``a`` held; ``q`` first.  Ends early where a station cannot be reached clear.  With the
    solver's ``posture_weight`` > 0 each station's first step also pulls the body towards the straight
    arm within the task's null space."""
    posture = solver.opts.posture_weight > 0
    bounds = (solver.limits.lb, solver.limits.ub)
    tol = dict(pos_tol=STATION_TOL, dir_tol=STATION_TOL)
    count = max(1, math.ceil(abs(s_to - s_from) / step - 1e-9))
    out = [np.asarray(q, dtype=float)]
    for s in np.linspace(s_from, s_to, count + 1)[1:]:
        q2, ok = solver.converge(out[-1], p - s * a, a, bounds, posture=posture, max_iter=solver.opts.max_iter, **tol)[
            :2
        ]
        if not ok and posture:
            q2, ok = solver.converge(
                out[-1], p - s * a, a, bounds, posture=False, max_iter=solver.opts.max_iter, **tol
            )[:2]
        if not ok:
            log.debug("slide stopped at s = %.3f m", s)
            break
        out.append(q2)
    return np.array(out)


#: Distances [m] out along the target's axis from which :func:`insert` slides the tip in, in turn.
INSERTION_STANDOFFS = (0.3, 0.5)


def insert(solver, q, p, a, bounds, rng) -> np.ndarray | None:
    """A configuration on the target ``(p, a)`` reached as a snake arm goes in, or None: for each distance
    ``s`` of :data:`INSERTION_STANDOFFS`, the tip is first brought to ``p - s a`` with direction ``a``
    (outside an opening whose target lies ``s`` behind it), by the node solver's search from ``q`` with the
    clearance rows, then slid in along its axis to the target (:func:`slide`, stations :data:`STEP`
    apart), the last station converged onto the target to the node's tolerances and kept only where it
    keeps the margin.  For a node the search cannot reach in an enclosure (a random restart rarely
    starts inside it, and the homotopy from the current tip runs it into the walls)."""
    tol = dict(pos_tol=solver.opts.pos_tol * 0.5, dir_tol=solver.dir_tol * 0.5)
    for s in INSERTION_STANDOFFS:
        q0, ok = solver.search(q, p - s * a, a, bounds, rng)[:2]
        if not ok:
            continue
        stations = slide(solver, q0, p, a, s, 0.0)
        if len(stations) < max(1, math.ceil(s / STEP - 1e-9)) + 1:
            continue  # stopped before the target
        q1, ok = solver.converge(stations[-1], p, a, bounds, posture=False, max_iter=solver.opts.max_iter, **tol)[:2]
        if ok and solver.clear.free(q1):
            return q1
    return None


def retraction(solver, clear, q_node, p, a, cushion: float | None = None, posture: float = 0.0) -> np.ndarray:
    """(K, 2N) stations from ``q_node`` outwards as the tip slides back along its axis, up to
    :data:`LONGEST`; the lines between consecutive stations certified (the first that is not ends it).

    cushion: the stations keep this much more than the margin [m] (default :data:`CUSHION`; 0: the
    margin itself), so that the lines between them certify at few samples and the body does not
    slide along an obstacle at the margin.  A node closer than that first moves off within the
    task's null space (:func:`standoff`).  posture: the pull of each station towards the straight
    arm (the start of most problems), as the node solver's ``posture_weight``."""
    cushion = CUSHION if cushion is None else cushion
    margin = solver.clear.margin
    first = 0
    q0 = np.asarray(q_node, dtype=float)
    if cushion > 0:
        if clear.minimum(q0).clearance < margin + cushion:
            off = standoff(solver, q0, p, a, margin + cushion + 0.5 * STANDOFF)
            if (
                off is None
                or clear.minimum(off).clearance < margin + cushion
                or failing_lines(clear, np.stack([q0, off]))
            ):
                return q0[None]
            q0, first = off, 1
    solver = _variant(solver, margin + cushion if cushion > 0 else None, posture if posture > 0 else None)
    stations = slide(solver, q0, p, a, 0.0, LONGEST)
    if first:
        stations = np.vstack([np.asarray(q_node, dtype=float)[None], stations])
    slides = np.concatenate([np.zeros(first + 1), np.arange(1, len(stations) - first) * STEP])
    return _refined(solver, clear, stations, slides, p, a)


#: Clearance over the margin [m] that retraction stations keep (see :func:`retraction`).
CUSHION = 0.003


def _variant(solver, margin: float | None, posture: float | None):
    """The node solver itself, or a shallow copy whose clearance constraint keeps ``margin`` and whose
    ``posture_weight`` is ``posture`` (each where given)."""
    if margin is None and posture is None:
        return solver
    import copy
    import dataclasses

    out = copy.copy(solver) if margin is None else solver.with_clearance(solver.clear.with_margin(margin))
    if posture is not None:
        out.opts = dataclasses.replace(solver.opts, posture_weight=posture)
    return out


#: Halvings of a retraction step whose straight line is not certified.
REFINE = 3


def _refined(solver, clear, stations, slides, p, a) -> np.ndarray:
    """The stations with a station inserted midway (converged from the one before) into each line that
    is not certified, at most :data:`REFINE` times; cut before the first line still not certified."""
    bounds = (solver.limits.lb, solver.limits.ub)
    tol = dict(pos_tol=STATION_TOL, dir_tol=STATION_TOL)
    for _ in range(REFINE + 1):
        bad = failing_lines(clear, stations)
        if not bad:
            return stations
        if _ == REFINE:
            break
        q_out, s_out = [stations[0]], [slides[0]]
        for j in range(1, len(stations)):
            if j - 1 in bad and slides[j] > slides[j - 1]:
                mid = 0.5 * (slides[j - 1] + slides[j])
                q2, ok = solver.converge(
                    stations[j - 1], p - mid * a, a, bounds, posture=False, max_iter=solver.opts.max_iter, **tol
                )[:2]
                if ok:
                    q_out.append(q2)
                    s_out.append(mid)
            q_out.append(stations[j])
            s_out.append(slides[j])
        stations, slides = np.array(q_out), np.array(s_out)
    return stations[: bad[0] + 1]


#: Clearance over the margin [m] that :func:`standoff` aims for, and its steps at most.
STANDOFF = 0.004
STANDOFF_STEPS = 8
#: Largest change of any angle in one standoff step [rad].
STANDOFF_STEP = 0.05


def standoff(solver, q, p, a, goal: float | None = None) -> np.ndarray | None:
    """``q`` moved within the task's null space until its clearance is ``goal`` (default: the margin
    plus :data:`STANDOFF`; or as far as it gets), the task held exactly; None when it cannot move at all.

    Each step is the QP ``min |dq|^2 / 2 - w t`` over ``(dq, t)``, ``0 <= t <= STANDOFF``, with every
    near pair's linearised clearance ``c_i + g_i . dq >= margin + t``, the task's 5 rows held to first
    order, and the node's bounds; then Gauss-Newton back onto the task.
    """
    clear = solver.clear
    margin = clear.margin
    aim = (margin + STANDOFF if goal is None else goal) - margin
    lb, ub = solver.limits.lb, solver.limits.ub
    n = len(q)
    h = np.eye(n + 1)
    h[n, n] = 1e-6
    g = np.zeros(n + 1)
    g[n] = -10.0  # [rad^2 / m]: a metre of clearance outweighs a radian of motion
    start = q
    tol = dict(pos_tol=STATION_TOL * 0.5, dir_tol=STATION_TOL * 0.5)
    for _ in range(STANDOFF_STEPS):
        values, grads = clear.body.linearise(q, margin + aim + 0.05)
        if not len(values) or values.min() >= margin + aim:
            break
        rows, rhs = solver.task_rows(q, p, a)
        gin = np.hstack([-grads, np.ones((len(values), 1))])
        hin = values - margin
        dlb = np.concatenate([np.maximum(lb - q, -STANDOFF_STEP), [0.0]])
        dub = np.concatenate([np.minimum(ub - q, STANDOFF_STEP), [aim]])
        x = solver.qp(h, g, dlb, dub, gin, hin, np.hstack([rows, np.zeros((len(rows), 1))]), rhs)
        if x is None or x[n] <= 1e-6:
            break
        q_try = np.clip(q + x[:n], lb, ub)
        q2, ok = solver.converge(q_try, p, a, (lb, ub), posture=False, max_iter=solver.opts.max_iter, **tol)[:2]
        if not ok or not clear.free(q2):
            break
        q = q2
    return None if q is start else q


def to_start(clear, start, stations) -> np.ndarray | None:
    """The approach (K, 2N) from ``start`` through the first station, from the farthest in, whose straight
    line from the start is certified, then the stations back to the node; None when there is none.

    The farthest stations are tried first (they are the likeliest to be out of the opening), every
    :data:`STRIDE`-th one; the node itself is not (:func:`.approach.plan_approach` tried its line first)."""
    for j in [*range(len(stations) - 1, 0, -STRIDE)]:
        if not failing_lines(clear, np.stack([start, stations[j]])):
            return shortcut(clear, np.vstack([start[None], stations[j::-1]]))
    return None


#: Stations skipped between two tried by :func:`to_start`.
STRIDE = 4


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
