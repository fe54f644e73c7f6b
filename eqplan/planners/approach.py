"""The approach from the start configuration to the first node: a collision-free path in active angles.

The path is a list of waypoints joined by straight lines in the active
angles (the motion times each line from rest to rest, so the robot moves
exactly along it).  In order (:func:`plan_approach`): the straight line
from the start to the first node's configuration; a retraction of the tip
along its own axis from the node until a straight line from the start
reaches a station (:mod:`.insertion`); OMPL's ``RRTConnect`` in the
2N-dimensional box from the start to any station of the retraction (a goal
set), its states 3 mm over the margin, OMPL's simplifier, and as the last
attempt eqplan's dense certificate as OMPL's motion validator; the few lines
of a sampled path that the certificate does not pass are mended by waypoints
pushed clear along the clearance's gradient.  Every line of the result is certified
(:func:`failing_lines`) before it is used.

The same certificate checks any curve given as pieces
(:func:`failing_pieces`): :func:`check_path` certifies the curve that the
task motion executes between consecutive nodes
(:class:`eqplan.motion.timing.ExecutedCurve`).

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
#: Samples per piece of the quick look before the dense ones (:func:`failing_pieces`).
PROBE = 32
#: Halvings of an interval between two samples before its line is given up as not certified.
MAX_HALVINGS = 40
#: The retractions tried in turn: (cushion [m] or None for the default, pull towards the straight arm).
RETRACTIONS = ((None, 0.0), (None, 0.1))
#: Intervals at most that wait to be halved at once (beyond it, their pieces fail: a curve that runs
#: along the margin for a stretch cannot be certified, and halving it would never end).
MAX_PENDING = 4_000
#: The attempts: OMPL's own motion checks at a resolution (a fraction of the box's extent) with the
#: cushioned margin, then the dense certificate as OMPL's motion validator.  Every path is certified
#: before it is used.
ATTEMPTS = (("cushioned", 0.01), ("cushioned", 0.0025), ("certified", 0.01))
#: OMPL's work per attempt: the planner stops after this many state validity checks (a motion that the
#: certificate checks counts as :data:`MOTION_WEIGHT` of them, about its cost), and its simplifier after
#: :data:`SIMPLIFY_CHECKS` more, so that an attempt's path depends on its problem alone, not on the
#: machine's speed or load (80,000 checks take 3-6 s on this machine).  :data:`PLAN_TIME` [s] bounds the
#: planner as well (a fifth of it the simplifier), far beyond that: a safety for a very slow machine.
CHECKS = 80_000
SIMPLIFY_CHECKS = 20_000
MOTION_WEIGHT = 50
PLAN_TIME = 20.0
#: Clearance over the margin [m] that OMPL's states keep (the start and goals excepted).
CUSHION = 0.003
#: A path of an attempt whose lines are not all certified (OMPL checks its motions at a resolution, and a
#: body can dip below the margin between two checks) is repaired when at most this many lines fail: the
#: worst of :data:`REPAIR_SAMPLES` points of each such line is pushed clear (:func:`_pushed`) and becomes
#: a waypoint, recursively on the halves that still fail (:data:`REPAIR_DEPTH` levels at most).
REPAIRS = 3
REPAIR_SAMPLES = 33
REPAIR_DEPTH = 4
#: Clearance over the margin [m] that a pushed waypoint aims for (its linearised pairs), and the pairs'
#: reach beyond that aim that join the push.
PUSH_AIM = 0.008
PUSH_NEAR = 0.05
#: Linearised pushes of one waypoint at most.
PUSH_STEPS = 5
#: The planner's range [rad] with the certified motion validator (short motions are cheap to certify).
CERTIFIED_RANGE = 0.1
#: OMPL's seed.  OMPL's random stream is process-wide (every planner and sampler seeds itself from
#: it when made), so each attempt re-seeds it and holds :data:`_ompl_lock` while it plans: an attempt's
#: result depends on its problem alone, not on what the process (or another thread) planned before.
OMPL_SEED = 1
_ompl_lock = threading.Lock()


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


class Lines:
    """The straight lines between waypoints (M, 2N) as the pieces of a curve: piece ``i`` at fraction
    ``f`` is ``w[i] + f (w[i + 1] - w[i])``."""

    def __init__(self, waypoints: np.ndarray):
        self.w = np.asarray(waypoints, dtype=float).reshape(len(waypoints), -1)
        self.pieces = len(self.w) - 1

    def at(self, piece: np.ndarray, frac: np.ndarray) -> np.ndarray:
        return self.w[piece] + frac[:, None] * (self.w[piece + 1] - self.w[piece])


def failing_lines(clear, waypoints: np.ndarray) -> list[int]:
    """The lines ``i`` (waypoint ``i`` to ``i + 1``) of a path (M, ...) that are not certified to keep the
    margin (:func:`failing_pieces`)."""
    if len(waypoints) < 2:
        return []
    return failing_pieces(clear, Lines(waypoints))


def failing_pieces(clear, curve) -> list[int]:
    """The pieces ``i`` of a curve that are not certified to keep the margin all along.

    curve: ``pieces`` and ``at(piece, frac) -> (S, 2N)`` configurations for
    fractions in [0, 1] of each piece (:class:`Lines`, or the executed task
    curve :class:`eqplan.motion.timing.ExecutedCurve`).  All pieces are
    sampled and checked together: the samples are refined until no joint centre
    moves more than :func:`check_step` between consecutive ones (measured), then
    every sample's clearance is checked and the intervals between samples are
    certified (:func:`_certify`).  A piece that needs more than :data:`PROBE`
    samples gets a quick look first: with one of :data:`PROBE` + 1 evenly spaced
    samples below the margin it fails at once.
    """
    count = curve.pieces
    if count < 1:
        return []
    step = check_step(clear.margin)
    centres = clear.centres
    need = np.full(count, 4)
    hit = np.zeros(count, dtype=bool)  # pieces with a probe sample below the margin
    beyond = np.zeros(count, dtype=bool)  # pieces that would need more than MAX_SAMPLES checks: not certified
    probed = False
    while True:
        line = np.repeat(np.arange(count), need + 1)
        frac = np.concatenate([np.linspace(0.0, 1.0, n + 1) for n in need])
        q = curve.at(line, frac)
        c = centres(q)
        moved = np.linalg.norm(np.diff(c, axis=0), axis=2).max(axis=1)
        moved[np.cumsum(need + 1)[:-1] - 1] = 0.0  # from the end of one piece to the start of the next
        worst = np.zeros(count)
        np.maximum.at(worst, line[1:], moved)
        over = (worst > step) & ~beyond & ~hit
        wanted = np.ceil(need * worst / step * 1.05).astype(int) + 1
        if not probed and (over & (wanted > PROBE)).any():
            # a quick look at the pieces that need more samples than it takes: one with a sample below the
            # margin fails whatever its dense samples would show (the certificate is sound), so it gets
            # none (most of the lines a retraction tries to the start); a shorter piece's dense samples
            # cost no more than the look, and its certificate fails where the look would
            probed = True
            long = np.flatnonzero(over & (wanted > PROBE))
            pl = np.repeat(long, PROBE + 1)
            pf = np.tile(np.linspace(0.0, 1.0, PROBE + 1), len(long))
            hit[pl[clear.along(centres(curve.at(pl, pf)), clear.margin) < clear.margin]] = True
            if hit.all():
                return list(range(count))
            need[hit] = 1
            over &= ~hit
        beyond |= over & (need >= MAX_SAMPLES)
        over &= ~beyond
        if not over.any():
            break
        need[over] = np.minimum(MAX_SAMPLES, wanted[over])
    if beyond.any():
        log.debug("%d piece(s) would need more than %d checks: not certified", int(beyond.sum()), MAX_SAMPLES)
        if (beyond | hit).all():
            return list(range(count))
        need[beyond] = 1  # they fail whatever their samples show: no work on them
        line, frac = np.repeat(np.arange(count), need + 1), np.concatenate([np.linspace(0, 1, n + 1) for n in need])
        c = centres(curve.at(line, frac))
        moved = np.linalg.norm(np.diff(c, axis=0), axis=2).max(axis=1)
        moved[np.cumsum(need + 1)[:-1] - 1] = 0.0
    return _certify(clear, curve, frac, c, line, moved, step, beyond | hit)


def _certify(clear, curve, frac, c, line, moved, step, skip) -> list[int]:
    """The pieces whose clearance is not certified at least the margin between their samples, and the
    pieces ``skip`` (bool per piece: failed already, not worked on).

    Between two samples whose joint centres move at most ``d`` (the chord,
    times :data:`ARC` for the arc), no point of the body is farther than ``d``
    from where it is at either sample, so the clearance is at least
    ``max(c_a, c_b) - L d`` (``L``: :attr:`BodyClearance.lipschitz`).  Intervals whose
    bound is below the margin are halved (at most :data:`MAX_HALVINGS`
    times, at the curve's own mid-parameter); a piece fails where a sample is
    below the margin or an interval stays uncertified.
    """
    margin, lip = clear.margin, clear.lipschitz
    cap = margin + lip * ARC * step  # clearances above this certify any interval of the grid
    val = np.minimum(clear.along(c, cap), cap)
    bad = skip.copy()  # the pieces failed so far, one flag per piece
    bad[line[val < margin]] = True
    j = np.flatnonzero((line[:-1] == line[1:]) & (np.maximum(val[:-1], val[1:]) - lip * ARC * moved < margin))
    j = j[~bad[line[j]]]
    fa, fb, ca, cb, va, vb, lines = frac[j], frac[j + 1], c[j], c[j + 1], val[j], val[j + 1], line[j]
    for _ in range(MAX_HALVINGS):
        if not len(lines):
            return np.flatnonzero(bad).tolist()
        if len(lines) > MAX_PENDING:  # a stretch that stays at the margin: not certifiable
            break
        fm = 0.5 * (fa + fb)
        cm = clear.centres(curve.at(lines, fm))
        vm = np.minimum(clear.along(cm, cap), cap)
        bad[lines[vm < margin]] = True
        d1 = np.linalg.norm(cm - ca, axis=2).max(axis=1)
        d2 = np.linalg.norm(cb - cm, axis=2).max(axis=1)
        parts = []
        for a_, b_, c1, c2, v1, v2, d in ((fa, fm, ca, cm, va, vm, d1), (fm, fb, cm, cb, vm, vb, d2)):
            keep = (np.maximum(v1, v2) - lip * ARC * d < margin) & ~bad[lines]
            parts.append((a_[keep], b_[keep], c1[keep], c2[keep], v1[keep], v2[keep], lines[keep]))
        fa, fb, ca, cb, va, vb, lines = (np.concatenate([p1, p2]) for p1, p2 in zip(*parts, strict=True))
    bad[lines] = True
    return np.flatnonzero(bad).tolist()


def line_free(clear, qa, qb) -> bool:
    """Whether the line ``qa -> qb`` keeps the margin at dense samples (see the module docstring)."""
    return not failing_lines(clear, np.stack([np.ravel(qa), np.ravel(qb)]))


def path_free(clear, waypoints: np.ndarray) -> bool:
    return not failing_lines(clear, waypoints)


def plan_approach(
    problem, clear, goal: np.ndarray, limits, solver=None, target=None, sampling: bool = True
) -> Approach:
    """The approach from ``problem.start`` to the flat configuration ``goal`` within ``limits``.

    clear: the problem's :class:`eqplan.constraints.clearance.BodyClearance`;
    limits: the planner's limits (``lb``, ``ub`` and ``project``: a state is
    inside when the projection leaves it where it is); solver and target:
    the node solver and the first node's target ``(p, a)``, for a retraction
    along the tip's axis (:mod:`.insertion`) when the straight line is not
    clear.

    In order: the straight line; the retraction (:data:`RETRACTIONS`), joined
    to the start by a straight line; OMPL's RRTConnect from the start to any
    station of the retraction (a goal set), in the :data:`ATTEMPTS` modes;
    every path is certified before it is returned.  ``sampling=False`` stops
    before OMPL (a quick test of a candidate node).
    """
    from .insertion import retraction, to_start

    start = problem.start.reshape(-1).astype(float)
    goal = np.asarray(goal, dtype=float).reshape(-1)
    line = np.stack([start, goal])
    if line_free(clear, start, goal):
        return Approach(line.reshape(2, -1, 2), "straight")
    info: dict = {"attempts": []}
    stations = goal[None]
    if solver is not None and target is not None:
        for cushion, posture in RETRACTIONS:
            found = retraction(solver, clear, goal, *target, cushion=cushion, posture=posture)
            stations = found if len(found) > len(stations) else stations
            route = to_start(clear, start, found)
            if route is not None:
                info["retraction_stations"] = len(found)
                info["waypoints"] = len(route)
                return Approach(route.reshape(len(route), -1, 2), "retraction", True, info)
        info["retraction_stations"] = len(stations)
    if not sampling:
        return Approach(line.reshape(2, -1, 2), "retraction", False, info)
    path, info["attempts"] = sampled_path(clear, start, stations, limits)
    if path is not None:
        info["waypoints"] = len(path)
        return Approach(path.reshape(len(path), -1, 2), "RRTConnect", True, info)
    log.info("no collision-free approach found: %s", info)
    return Approach(line.reshape(2, -1, 2), "RRTConnect", False, info)


def sampled_path(clear, start, goals, limits, attempts=ATTEMPTS) -> tuple[np.ndarray | None, list]:
    """OMPL's RRTConnect from ``start`` to any of ``goals`` (G, 2N) (see :func:`_rrt_connect`), in the
    ``attempts`` in turn (motion checks, resolution; default :data:`ATTEMPTS`): the first path whose lines
    are all certified, shortcut (:func:`.insertion.shortcut`), or None; and each attempt's statistics.  A
    path with a few lines that are not is repaired first (:func:`_repaired`).

    A finer resolution only checks the motions more densely (it accepts fewer of them): it helps where a
    path was found and then failed the certificate, not where the search found none, which the stricter
    checks make no likelier to succeed in the same budget.  So after an attempt of a mode that ends
    without a path, the later attempts of that mode are skipped (their statistics say so): an unseen
    pipes problem's nlp approach spent 6.8 s on the second one before the certified attempt found a path.
    """
    from .insertion import shortcut

    cushioned = clear.with_margin(clear.margin + CUSHION)
    stats = []
    searched_out: set[str] = set()  # the modes whose search ended without a path
    for mode, resolution in attempts:
        if mode in searched_out:
            skipped = "skipped: no path at a coarser resolution"
            stats.append({"status": skipped, "certified": mode == "certified", "resolution": resolution})
            continue
        path, done = _rrt_connect(clear, cushioned, start, goals, limits, resolution, mode == "certified")
        if path is None:
            searched_out.add(mode)
        stats.append(done)
        bad = [] if path is None else failing_lines(clear, path)
        if bad:
            path = _repaired(clear, path, bad, limits, done)
        if path is not None and (not bad or path_free(clear, path)):  # a repaired path certified again, whole
            return shortcut(clear, path), stats
    return None, stats


def _repaired(clear, path: np.ndarray, bad: list[int], limits, done: dict) -> np.ndarray | None:
    """``path`` (K, 2N) with each of its lines ``bad`` (at most :data:`REPAIRS`) repaired (:func:`_mended`);
    None when there are more or one is not.  Notes the repair in ``done`` (the attempt's statistics)."""
    done["repaired_lines"] = len(bad)
    done["repaired"] = False
    if len(bad) > REPAIRS:
        return None
    parts, last = [], 0
    for i in bad:
        mid = _mended(clear, path[i], path[i + 1], limits, REPAIR_DEPTH)
        if mid is None:
            return None
        parts += [path[last : i + 1], mid]
        last = i + 1
    parts.append(path[last:])
    done["repaired"] = True
    return np.vstack(parts)


def _mended(clear, a: np.ndarray, b: np.ndarray, limits, depth: int) -> np.ndarray | None:
    """Waypoints (M, 2N) strictly between ``a`` and ``b`` whose lines from ``a`` to ``b`` are all certified
    (none when the line itself is), or None: the worst of :data:`REPAIR_SAMPLES` points of the line,
    pushed clear, then the same on each half that fails, ``depth`` levels at most."""
    if not failing_lines(clear, np.stack([a, b])):
        return np.zeros((0, len(a)))
    if depth == 0:
        return None
    t = np.linspace(0.0, 1.0, REPAIR_SAMPLES)[1:-1]
    line = a[None] + t[:, None] * (b - a)[None]
    worst = line[int(np.argmin(clear.along(clear.centres(line), np.inf)))]
    m = _pushed(clear, worst, limits)
    if m is None:
        return None
    left = _mended(clear, a, m, limits, depth - 1)
    right = None if left is None else _mended(clear, m, b, limits, depth - 1)
    return None if right is None else np.vstack([left, m[None], right])


def _pushed(clear, q: np.ndarray, limits) -> np.ndarray | None:
    """``q`` moved the least, within the limits, until its clearance is at least the margin plus half
    :data:`PUSH_AIM`: each step a QP (DAQP) that lifts the linearised clearance of every pair within
    :data:`PUSH_NEAR` of the aim to the margin plus :data:`PUSH_AIM` (the half left to round-off and to
    the linearisation), :data:`PUSH_STEPS` steps at most; None when it does not get there."""
    from .node_solver import QPBackend

    aim, enough = clear.margin + PUSH_AIM, clear.margin + 0.5 * PUSH_AIM
    n = len(q)
    step = QPBackend("daqp", n)
    for _ in range(PUSH_STEPS):
        values, grads = clear.linearise(q, aim + PUSH_NEAR)
        if not len(values) or values.min() >= enough:
            return q
        x = step(np.eye(n), np.zeros(n), limits.lb - q, limits.ub - q, G=-grads, hh=values - aim)
        if x is None:
            return None
        q = np.clip(q + x, limits.lb, limits.ub)
        if not np.array_equal(limits.project(q), q):  # outside a relaxed limit: no push
            return None
    return q if clear.minimum(q).clearance >= enough else None


def _validators():
    """OMPL motion validators (defined on first use: OMPL is imported only when an approach needs it).

    ``Certified``: a motion is valid when its straight line is certified (:func:`failing_lines`).
    ``Free``: accepts every motion; it replaces ``Certified`` after planning, built on a spare
    ``SpaceInformation``, so that no reference cycle between OMPL's objects and Python's outlives
    the planning (nanobind reports such cycles as leaks at exit).
    """
    global _VALIDATORS
    if _VALIDATORS is None:
        from ompl import base as ob

        class Certified(ob.MotionValidator):
            def __init__(self, si, clear, dof):
                super().__init__(si)
                self.clear, self.dof, self.calls = clear, dof, 0

            def checkMotion(self, s1, s2, *rest):  # noqa: N802 (OMPL's name)
                self.calls += 1
                dof = self.dof
                a = np.fromiter((s1[i] for i in range(dof)), float, dof)
                b = np.fromiter((s2[i] for i in range(dof)), float, dof)
                return not failing_lines(self.clear, np.stack([a, b]))

        class Free(ob.MotionValidator):
            def checkMotion(self, s1, s2, *rest):  # noqa: N802
                return True

        _VALIDATORS = (Certified, Free)
    return _VALIDATORS


_VALIDATORS = None


def _rrt_connect(clear, cushioned, start, goals, limits, resolution: float, certified: bool):
    """OMPL's RRTConnect from ``start`` to any of ``goals`` (G, 2N) (``goals[0]``: the node), then
    its simplifier; ``(waypoints (K, 2N) ending at goals[0] or None, stats)``.  A path that reaches
    goal ``j`` is continued through ``goals[j - 1], ..., goals[0]`` (the retraction's certified lines).

    States are valid when they keep the cushioned margin (``cushioned``, except the goals and the
    start, which keep the margin); motions are checked by OMPL at ``resolution`` (a fraction of the
    box's extent), or, ``certified``, by the dense certificate (:func:`failing_lines`) as OMPL's
    motion validator, with :data:`CERTIFIED_RANGE` as the planner's range."""
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    ou.noOutputHandler()  # OMPL's own messages stay off the terminal; what matters is logged here
    with _ompl_lock:  # one attempt at a time, each from the same seed (OMPL's stream is process-wide)
        ou.RNG.setSeed(OMPL_SEED)
        return _rrt_connect_seeded(ob, og, clear, cushioned, start, goals, limits, resolution, certified)


def _rrt_connect_seeded(ob, og, clear, cushioned, start, goals, limits, resolution: float, certified: bool):
    """:func:`_rrt_connect` once OMPL is seeded."""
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
        if not np.array_equal(limits.project(q), q):
            return False
        return cushioned.free(q) or (ends(q) and clear.free(q))

    def ends(q) -> bool:
        return bool(np.abs(q - start).max() == 0 or (np.abs(goals - q).max(axis=1) == 0).any())

    setup.setStateValidityChecker(valid)
    si = setup.getSpaceInformation()
    si.setStateValidityCheckingResolution(resolution)
    certifier, free = _validators()
    validator = certifier(si, clear, dof) if certified else None
    if validator is not None:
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
    planner = og.RRTConnect(si)
    if certified:
        planner.setRange(CERTIFIED_RANGE)
    setup.setPlanner(planner)

    def spent(motions=validator) -> int:  # the attempt's work so far, in validity checks
        return checks[0] + (0 if motions is None else MOTION_WEIGHT * motions.calls)

    limit = [CHECKS]
    budget = ob.PlannerTerminationCondition(lambda: spent() >= limit[0])
    try:
        solved = setup.solve(ob.plannerOrTerminationCondition(budget, ob.timedPlannerTerminationCondition(PLAN_TIME)))
        exact = bool(solved) and str(solved) == "Exact solution"
        path = None
        if exact:
            limit[0] = spent() + SIMPLIFY_CHECKS
            setup.simplifySolution(
                ob.plannerOrTerminationCondition(budget, ob.timedPlannerTerminationCondition(PLAN_TIME / 5))
            )
            p = setup.getSolutionPath()
            path = np.array([[p.getState(k)[i] for i in range(dof)] for k in range(p.getStateCount())])
            path[0] = start
            j = int(np.argmin(np.abs(goals - path[-1]).max(axis=1)))
            path = np.vstack([path[:-1], goals[j::-1]])
        stats = {
            "status": str(solved),
            "validity_checks": checks[0],
            "motion_checks": None if validator is None else validator.calls,
            "certified": certified,
            "goals": len(states),
            "resolution": resolution,
        }
    finally:
        setup.setStateValidityChecker(lambda _s: True)  # drop the callbacks (nanobind's leak warnings)
        if validator is not None:
            spare = ob.RealVectorStateSpace(dof)
            si.setMotionValidator(free(ob.SpaceInformation(spare)))
        del setup, si, space, bounds, s, goal_set, states, validator, planner, budget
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
    """Nodes ``k`` (both ends reached) whose executed curve to node ``k + 1`` is not certified to keep the margin."""
    info: dict
    """For the plan's summary: ``approach`` (method, waypoints, OMPL's attempts) and ``node_lines_below_margin``."""
    no_approach: str = ""
    """Why the first node has no collision-free approach, or ''."""
    connections: dict = field(default_factory=dict)
    """``{k: (V, N, 2)}``: certified connections from node ``k`` to node ``k + 1`` (:mod:`.connection`), as
    :attr:`.base.Plan.connections` holds them."""
    held: np.ndarray | None = None
    """(M+1, 2N): the nodes the motion executes instead of the planned ones, where some are held (see
    :func:`check_path`), else None."""
    held_nodes: list[int] = field(default_factory=list)
    """The nodes that ``held`` holds at an earlier configuration."""

    def hold(self, nodes: np.ndarray, unreachable, misses: dict):
        """A plan's ``(nodes, unreachable, misses)`` with the holds applied, and the nodes held that had been
        reached: ``nodes`` (in its shape) as the motion executes them, the held nodes listed as unreachable
        and their planned configurations in ``misses`` (where the search for a node already unreachable
        ended stays there)."""
        if self.held is None:
            return nodes, list(unreachable), misses, []
        reached = [k for k in self.held_nodes if k not in unreachable]
        misses = {k: nodes[k].copy() for k in self.held_nodes} | misses
        return self.held.reshape(nodes.shape), sorted({*unreachable, *self.held_nodes}), misses, reached

    @staticmethod
    def held_words(reached: list[int]) -> str:
        """The plan message's words for the reached nodes that a crossing holds (:meth:`hold`)."""
        return f"node(s) {reached[:10]} held at the node before them (no certified motion to them)"


def check_path(
    problem, clear, nodes: np.ndarray, unreachable, limits, solver=None, approach=None, connect: bool = False
) -> PathCheck:
    """The approach to the first node (when reached) and the dense checks of the motion between nodes:
    the curve that the task motion executes (:class:`eqplan.motion.timing.ExecutedCurve`), certified.

    nodes: the planned configurations (nodes, 2N); unreachable: the nodes
    not reached (no approach is planned to node 0 when it is one; the curve is judged everywhere: it is
    what the motion executes); solver: the node solver, for
    the retraction (:func:`plan_approach`); approach: the first node's :class:`Approach` when the
    planner already has it; connect: the crossings left get certified connections where some exist
    (:func:`.connection.connect_crossings`).

    Held nodes (the result's ``held`` and ``held_nodes``), so that the motion waits where it cannot be
    certified instead of running through the obstacles:

    - when node 0 is reached but no approach to it is found, no node is known to be reachable from the
      start (the others were reached from node 0): every node is held at the start;
    - in a plan that misses nodes already (``unreachable``), the curve to a node that stays uncertified
      (no connection found or tried) holds that node at the configuration before it, and so on until
      every piece is certified (:func:`_hold_crossings`).  A plan that reaches every node keeps its
      crossings: its status (``collision``) says so.
    """
    nodes = np.asarray(nodes, dtype=float).reshape(len(nodes), -1)
    info: dict = {}
    given, approach, why = approach, None, ""
    if 0 not in unreachable:
        target = (problem.targets.positions[0], problem.targets.directions[0])
        app = given if given is not None else plan_approach(problem, clear, nodes[0], limits, solver, target)
        approach = app.waypoints
        info["approach"] = {"method": app.method, "waypoints": len(app.waypoints), **app.info}
        if not app.ok:
            why = f"no collision-free approach from the start found ({app.method})"
            held = np.repeat(problem.start.reshape(1, -1).astype(float), len(nodes), axis=0)
            info["node_lines_below_margin"] = []
            return PathCheck(None, [], info, why, {}, held, list(range(len(nodes))))
    from ..motion.timing import ExecutedCurve  # here: the motion modules load with the first plan, not with the CLI

    executed = ExecutedCurve(nodes, problem.motion, problem.node_time, problem.arm.joint_limit)
    crossing = failing_pieces(clear, executed)
    connections: dict = {}
    if connect and crossing:
        from .connection import connect_crossings

        connections, crossing, info["connections"] = connect_crossings(problem, clear, nodes, crossing, limits)
    held, held_nodes = None, []
    if unreachable and crossing:
        held, held_nodes, connections, crossing = _hold_crossings(problem, clear, nodes, crossing, connections)
        info["held_nodes"] = held_nodes
    info["node_lines_below_margin"] = crossing
    corners = {k: v.reshape(len(v), problem.arm.segments, 2) for k, v in connections.items()}  # as Plan's
    return PathCheck(approach, crossing, info, why, corners, held, held_nodes)


def _hold_crossings(problem, clear, nodes: np.ndarray, crossing: list[int], connections: dict):
    """The nodes (M+1, 2N) with the node after each crossing held at the configuration before it, until no
    piece of the executed curve is uncertified: ``(nodes executed, held nodes, connections kept, crossings
    left)``.  A crossing is left where it ends at a held node (at rest) or starts from a configuration
    below the margin (where a hold would not help).

    One node at a time, the first crossing's: a hold changes the curve's slopes at its neighbours, so
    the pieces around it are judged again (with the task timing, whose slopes at a node depend on its
    neighbours alone, the three pieces on each side, then the whole curve once at the end; with the
    fastest timing's splines, the whole curve each time).  A held node's piece from the node before is
    at rest (the same configuration twice), so each crossing left ends at a node not held yet, and the
    loop ends within the plan's nodes.  The connections of pieces that touch a held node are dropped."""
    from ..motion.timing import ExecutedCurve

    held: set[int] = set()
    executed, left, curve = nodes.copy(), set(crossing), None
    local = problem.motion.timing == "task"
    source = list(range(len(nodes)))  # the planned node whose configuration each node executes
    free = FreeNodes(clear, nodes)
    while True:
        # a crossing is held only from a configuration that keeps the margin (a start in collision, say,
        # would otherwise hold the whole plan there)
        k = min((c for c in left if c + 1 not in held and free(source[c])), default=None)
        if k is None:
            if not local or curve is None:
                break
            left, local = set(failing_pieces(clear, curve)), False  # the whole curve, once more
            continue
        held.add(k + 1)
        for j in range(1, len(nodes)):  # each held node at the configuration of the node before it
            source[j] = source[j - 1] if j in held else j
            executed[j] = nodes[source[j]]
        connections = {i: v for i, v in connections.items() if i not in held and i + 1 not in held}
        curve = ExecutedCurve(executed, problem.motion, problem.node_time, problem.arm.joint_limit, connections)
        if local:
            lo, hi = max(k - 3, 0), min(k + 4, curve.pieces)
            judged = failing_pieces(clear, _Window(curve, lo, hi))
            left = {c for c in left if not lo <= c < hi} | {lo + i for i in judged}
        else:
            left = set(failing_pieces(clear, curve))
    if held:
        log.info("node(s) %s held: the motion to them is not certified", sorted(held))
    return executed, sorted(held), connections, sorted(left)


class FreeNodes:
    """``free(k)``: whether node ``k`` of ``nodes`` (M+1, 2N) keeps the margin, each node checked once."""

    def __init__(self, clear, nodes: np.ndarray):
        self.clear, self.nodes, self._known = clear, nodes, {}

    def __call__(self, k: int) -> bool:
        if k not in self._known:
            self._known[k] = bool(self.clear.free(self.nodes[k]))
        return self._known[k]


class _Window:
    """The pieces ``lo .. hi - 1`` of a curve, as a curve of their own (for :func:`failing_pieces`)."""

    def __init__(self, curve, lo: int, hi: int):
        self.curve, self.lo, self.pieces = curve, lo, hi - lo

    def at(self, piece: np.ndarray, frac: np.ndarray) -> np.ndarray:
        return self.curve.at(np.asarray(piece) + self.lo, frac)
