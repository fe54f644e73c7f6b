"""The approach from the start configuration to the first node: a collision-free path in active angles.

The path is a list of waypoints joined by straight lines in the active
angles (the motion times each line from rest to rest, so the robot moves
exactly along it).  When the straight line from the start to the first
node's configuration keeps the margin, that line is the path.  Otherwise a
sampling-based planner from OMPL (``RRTConnect`` in the 2N-dimensional box,
eqplan's exact clearance as the validity check) finds one, OMPL's path
simplifier shortens and smooths it, and every line of the result is checked
again densely (:func:`line_free`); a path that fails that check is planned
again with a finer validity resolution.

Dense checks.  Between two checked configurations of a line no joint centre
moves more than half the margin (within :data:`MIN_STEP` and
:data:`MAX_STEP`): the samples are refined until the largest displacement
of any joint centre between consecutive samples, measured, is within that
step.  Every point of a link moves at most as far as its two end centres
(it is their convex combination), so no point of the body moves more than
half the margin between checks.  The clearance is 1-Lipschitz in the
body's points against an obstacle and 2-Lipschitz against itself, so
between two samples it is at least the larger of theirs less the Lipschitz
constant times the displacement; intervals where that bound is below the
margin are halved until it is not (:func:`_certify`).  A line passes
only when its clearance is certified at least the margin all along.
"""

from __future__ import annotations

import gc
import logging
import threading
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)

#: Smallest check step [m] when the margin is 0 (or tiny).
MIN_STEP = 1e-3
#: Samples of one line at most (a longer line is refused as not checkable).
MAX_SAMPLES = 200_000
#: Largest check step [m] (so that the arc a joint centre travels between two samples stays within
#: :data:`ARC` times the chord: for a curve of radius >= 0.05 m the excess is below 2e-3).
MAX_STEP = 0.01
#: Bound on a joint centre's path length between two close samples over their distance.
ARC = 1.05
#: Halvings of an interval between two samples before its line is given up as not certified.
MAX_HALVINGS = 40
#: OMPL's planning time per attempt [s], and the attempts (each with a 4x finer validity resolution).
PLAN_TIME = 5.0
ATTEMPTS = 3
#: OMPL's validity checking resolution of the first attempt, as a fraction of the box's extent.
RESOLUTION = 0.01
#: OMPL's global seed.  OMPL accepts a seed once per process, before its first sample: the
#: first approach planned in a process is reproducible, later ones continue the same stream.
OMPL_SEED = 1
_seeded = False
_seed_lock = threading.Lock()


@dataclass
class Approach:
    """A path from the start to the first node."""

    waypoints: np.ndarray
    """(K, N, 2) configurations [rad], the start first and the first node last; straight lines between."""
    method: str
    """``straight`` or the OMPL planner's name."""
    ok: bool = True
    """Every line keeps the margin (checked densely)."""
    info: dict = field(default_factory=dict)


def check_step(margin: float) -> float:
    """Largest joint-centre displacement between two dense checks [m]: half the margin, within
    :data:`MIN_STEP` and :data:`MAX_STEP`."""
    return min(max(0.5 * margin, MIN_STEP), MAX_STEP)


def failing_lines(clear, waypoints: np.ndarray) -> list[int]:
    """The lines ``i`` (waypoint ``i`` to ``i + 1``) of a path (M, ...) that break the margin at a dense sample.

    All lines are sampled and checked together: per line, the samples are
    refined until no joint centre moves more than :func:`check_step` between
    consecutive ones (measured), then every sample's clearance is checked.
    """
    w = np.asarray(waypoints, dtype=float).reshape(len(waypoints), -1)
    if len(w) < 2:
        return []
    step = check_step(clear.margin)
    centres = clear.body.centres
    ends = centres(w)
    need = np.maximum(1, np.ceil(np.linalg.norm(np.diff(ends, axis=0), axis=2).max(axis=1) / step)).astype(int)
    while True:
        line = np.repeat(np.arange(len(w) - 1), need + 1)
        frac = np.concatenate([np.linspace(0.0, 1.0, n + 1) for n in need])
        q = w[line] + frac[:, None] * (w[line + 1] - w[line])
        c = centres(q)
        moved = np.linalg.norm(np.diff(c, axis=0), axis=2).max(axis=1)
        moved[np.cumsum(need + 1)[:-1] - 1] = 0.0  # from the end of one line to the start of the next
        worst = np.zeros(len(w) - 1)
        np.maximum.at(worst, line[1:], moved)
        over = worst > step
        if not over.any():
            break
        if need.max() >= MAX_SAMPLES:
            raise ValueError(f"a line of the path needs more than {MAX_SAMPLES} checks")
        need[over] = np.minimum(MAX_SAMPLES, np.ceil(need[over] * worst[over] / step * 1.05).astype(int) + 1)
    return _certify(clear, q, c, line, moved, step)


def _certify(clear, q, c, line, moved, step) -> list[int]:
    """The lines whose clearance is not certified at least the margin between their samples.

    Between two samples whose joint centres move at most ``d`` (the chord,
    times :data:`ARC` for the arc), no point of the body is farther than ``d``
    from where it is at either sample, so the clearance is at least
    ``max(c_a, c_b) - L d`` (``L``: :attr:`BodyClearance.lipschitz`).  Intervals whose
    bound is below the margin are halved (at most :data:`MAX_HALVINGS`
    times); a line fails where a sample is below the margin or an interval
    stays uncertified.
    """
    margin, lip = clear.margin, clear.lipschitz
    cap = margin + lip * ARC * step  # clearances above this certify any interval of the grid
    val = np.minimum(clear.along(c, cap), cap)
    failed = set(line[val < margin].tolist())
    j = np.flatnonzero((line[:-1] == line[1:]) & (np.maximum(val[:-1], val[1:]) - lip * ARC * moved < margin))
    j = j[~np.isin(line[j], list(failed))]
    qa, qb, ca, cb, va, vb, lines = q[j], q[j + 1], c[j], c[j + 1], val[j], val[j + 1], line[j]
    for _ in range(MAX_HALVINGS):
        if not len(lines):
            return sorted(int(i) for i in failed)
        qm = 0.5 * (qa + qb)
        cm = clear.body.centres(qm)
        vm = np.minimum(clear.along(cm, cap), cap)
        failed |= set(lines[vm < margin].tolist())
        d1 = np.linalg.norm(cm - ca, axis=2).max(axis=1)
        d2 = np.linalg.norm(cb - cm, axis=2).max(axis=1)
        parts = []
        for a_, b_, c1, c2, v1, v2, d in ((qa, qm, ca, cm, va, vm, d1), (qm, qb, cm, cb, vm, vb, d2)):
            keep = (np.maximum(v1, v2) - lip * ARC * d < margin) & ~np.isin(lines, list(failed))
            parts.append((a_[keep], b_[keep], c1[keep], c2[keep], v1[keep], v2[keep], lines[keep]))
        qa, qb, ca, cb, va, vb, lines = (np.concatenate([p1, p2]) for p1, p2 in zip(*parts, strict=True))
    failed |= set(lines.tolist())
    return sorted(int(i) for i in failed)


def line_free(clear, qa, qb) -> bool:
    """Whether the line ``qa -> qb`` keeps the margin at dense samples (see the module docstring)."""
    return not failing_lines(clear, np.stack([np.ravel(qa), np.ravel(qb)]))


def path_free(clear, waypoints: np.ndarray) -> bool:
    return not failing_lines(clear, waypoints)


def plan_approach(problem, clear, goal: np.ndarray, limits, solver=None, target=None) -> Approach:
    """The approach from ``problem.start`` to the flat configuration ``goal`` within ``limits``.

    clear: the problem's :class:`eqplan.constraints.clearance.BodyClearance`;
    limits: the planner's limits (``lb``, ``ub`` and ``project``: a state is
    inside when the projection leaves it where it is); solver and target:
    the node solver and the first node's target ``(p, a)``, for a retraction
    along the tip's axis (:mod:`.insertion`) when the straight line is not
    clear.

    In order: the straight line; the retraction, joined to the start by a
    straight line; OMPL's RRTConnect from the start to any station of the
    retraction (a goal set), with the dense certificate as its motion
    validator, so that every path it returns is certified.
    """
    from .insertion import retraction, shortcut, to_start

    start = problem.start.reshape(-1).astype(float)
    goal = np.asarray(goal, dtype=float).reshape(-1)
    line = np.stack([start, goal])
    if line_free(clear, start, goal):
        return Approach(line.reshape(2, -1, 2), "straight")
    info: dict = {"attempts": []}
    stations = goal[None]
    if solver is not None and target is not None:
        stations = retraction(solver, clear, goal, *target)
        info["retraction_stations"] = len(stations)
        route = to_start(clear, start, stations)
        if route is not None:
            info["waypoints"] = len(route)
            return Approach(route.reshape(len(route), -1, 2), "retraction", True, info)
    resolution = RESOLUTION
    for _ in range(ATTEMPTS):
        path, stats = _rrt_connect(clear, start, stations, limits, resolution)
        info["attempts"].append(stats)
        if path is not None and path_free(clear, path):
            path = shortcut(clear, path)
            info["waypoints"] = len(path)
            return Approach(path.reshape(len(path), -1, 2), "RRTConnect", True, info)
        resolution /= 4
    log.info("no collision-free approach found: %s", info)
    return Approach(line.reshape(2, -1, 2), "RRTConnect", False, info)


class _Certified:
    """OMPL motion validator: a motion is valid when its straight line is certified (:func:`failing_lines`)."""

    @staticmethod
    def make(si, clear, dof):
        from ompl import base as ob

        class Validator(ob.MotionValidator):
            def __init__(self):
                super().__init__(si)
                self.calls = 0

            def checkMotion(self, s1, s2, *rest):  # noqa: N802 (OMPL's name)
                self.calls += 1
                a = np.fromiter((s1[i] for i in range(dof)), float, dof)
                b = np.fromiter((s2[i] for i in range(dof)), float, dof)
                return not failing_lines(clear, np.stack([a, b]))

        return Validator()


def _rrt_connect(clear, start, goals, limits, resolution: float):
    """OMPL's RRTConnect from ``start`` to any of ``goals`` (G, 2N) (the last goal first: the node), then
    its simplifier; ``(waypoints (K, 2N) ending at goals[0] or None, stats)``.  A path that reaches
    goal ``j`` is continued through ``goals[j - 1], ..., goals[0]`` (the retraction's certified lines)."""
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    global _seeded
    ou.noOutputHandler()  # OMPL's own messages stay off the terminal; what matters is logged here
    with _seed_lock:
        if not _seeded:  # OMPL takes its seed once per process, before its first sample
            ou.RNG.setSeed(OMPL_SEED)
            _seeded = True
    goals = np.asarray(goals, dtype=float).reshape(-1, len(start))
    dof = len(start)
    lb, ub = limits.lb, limits.ub
    space = ob.RealVectorStateSpace(dof)
    bounds = ob.RealVectorBounds(dof)
    for i in range(dof):
        bounds.setLow(i, float(lb[i]))
        bounds.setHigh(i, float(ub[i]))
    space.setBounds(bounds)
    setup = og.SimpleSetup(space)
    checks = [0]

    def valid(state) -> bool:
        checks[0] += 1
        q = np.fromiter((state[i] for i in range(dof)), float, dof)
        return bool(np.array_equal(limits.project(q), q)) and clear.free(q)

    setup.setStateValidityChecker(valid)
    si = setup.getSpaceInformation()
    si.setStateValidityCheckingResolution(resolution)
    validator = _Certified.make(si, clear, dof)
    si.setMotionValidator(validator)
    s = space.allocState()
    for i in range(dof):
        s[i] = float(start[i])
    goal_set = ob.GoalStates(si)
    states = []
    for q in goals[:: max(1, len(goals) // GOAL_STATES)]:
        g = space.allocState()
        for i in range(dof):
            g[i] = float(q[i])
        goal_set.addState(g)
        states.append(g)
    setup.setStartState(s)
    setup.setGoal(goal_set)
    setup.setPlanner(og.RRTConnect(si))
    try:
        solved = setup.solve(PLAN_TIME)
        exact = bool(solved) and str(solved) == "Exact solution"
        path = None
        if exact:
            setup.simplifySolution(PLAN_TIME / 5)
            p = setup.getSolutionPath()
            path = np.array([[p.getState(k)[i] for i in range(dof)] for k in range(p.getStateCount())])
            path[0] = start
            j = int(np.argmin(np.abs(goals - path[-1]).max(axis=1)))
            path = np.vstack([path[:-1], goals[j::-1]])
        stats = {
            "status": str(solved),
            "validity_checks": checks[0],
            "motion_checks": validator.calls,
            "goals": len(states),
            "resolution": resolution,
        }
    finally:
        setup.setStateValidityChecker(lambda _s: True)  # drop the callbacks (nanobind's leak warnings)
        del setup, si, space, bounds, s, goal_set, states, validator
        gc.collect()
    return path, stats


#: Goal states at most that OMPL gets from a retraction (every k-th station).
GOAL_STATES = 12


@dataclass
class PathCheck:
    """What a planner adds to its plan in a scene: the approach and the dense checks of its lines."""

    approach: np.ndarray | None
    """(K, N, 2) approach waypoints, or None when the first node was not reached."""
    crossing: list[int]
    """Nodes ``k`` (both ends reached) whose line to node ``k + 1`` breaks the margin."""
    info: dict
    """For the plan's summary: ``approach`` (method, waypoints, OMPL's attempts) and ``node_lines_below_margin``."""
    no_approach: str = ""
    """Why the first node has no collision-free approach, or ''."""


def check_path(problem, clear, nodes: np.ndarray, unreachable, limits, solver=None) -> PathCheck:
    """The approach to the first node (when reached) and the dense checks of the lines between nodes.

    nodes: the planned configurations (nodes, 2N); unreachable: the nodes
    not reached (their lines are not judged); solver: the node solver, for
    the retraction (:func:`plan_approach`).
    """
    nodes = np.asarray(nodes, dtype=float).reshape(len(nodes), -1)
    info: dict = {}
    approach, why = None, ""
    if 0 not in unreachable:
        target = (problem.targets.positions[0], problem.targets.directions[0])
        app = plan_approach(problem, clear, nodes[0], limits, solver, target)
        approach = app.waypoints
        info["approach"] = {"method": app.method, "waypoints": len(app.waypoints), **app.info}
        if not app.ok:
            why = f"no collision-free approach from the start found ({app.method})"
    missed = set(unreachable)
    crossing = [k for k in failing_lines(clear, nodes) if k not in missed and k + 1 not in missed]
    info["node_lines_below_margin"] = crossing
    return PathCheck(approach, crossing, info, why)
