"""``qp``: differential IK that holds the robot's limits exactly, one QP per step.

Coordinates: the active angles ``q = (pitch_1, yaw_1, ...)``, smooth
everywhere (no singularity at the straight arm, unlike the paper's
``(beta, alpha)``).  At each node the planner runs Gauss-Newton steps on the
tip error of the equivalent model (exact), each step a QP solved through
qpsolvers:

    minimise   1/2 |J dq + r|^2 + 1/2 lambda |dq|^2
    subject to lb - q <= dq <= ub - q            (the box, hard)
               |dq|_inf <= max_step             (trust region)
               [relaxed mode: cos(p_i) cos(y_i) + grad . dq >= cos(alpha_max)]
               [rate limits: |q + dq - q_prev_node| <= max_rate * node_time]

with ``r = (p - p_t, a - a_t)`` (6), ``J = (dp/dq, da/dq)``, and
``lambda`` a Levenberg-Marquardt damping that starts at ``damping`` and grows
when a step does not reduce the error (near-singular poses).  The iterate is
projected back onto the limits after each step, so they hold to the last bit.

Secondary objective (the redundancy: 2N angles against 5 task constraints).
By default (``posture_weight = 0``) it is *least joint motion*: every step is
the damped least-squares step, whose null-space component is zero, so the arm
moves, to first order, as little as the task allows from node to node (the
smoothness that the ``nlp`` planner optimises globally).  With
``posture_weight = w > 0`` the first step of every node is instead the
equality-constrained QP

    minimise   1/2 |dq|^2 + w * q . dq
    subject to J5 dq = -r5, and the limits above,

which moves the arm, within the task's null space, a fraction ``w`` of the
way towards the straight configuration (the centre of the box): it bends the
arm least, at the price of more joint motion.  Later steps of the node are
pure Gauss-Newton, so the task converges quadratically either way.

The approach to a node that plain iteration cannot reach (the first node,
far from the straight start: a plain box-bounded Gauss-Newton from the
straight arm stalls on the box) follows a homotopy: intermediate targets on
the straight line (position) and great circle (direction) from the current
tip to the target, halved where a step fails; then seeded restarts from
random configurations in the limits, all within a budget of Gauss-Newton
steps per node (``search_budget``).  A node that none reaches is reported as
unreachable with the best configuration found; a target that breaks a cheap
necessary condition of reachability (:mod:`eqplan.kinematics.reach`) is
refused at once, without a search, and so is one whose direct iteration misses
in a scene where no clear body reaches it from the base (:mod:`eqplan.enclosure`:
a target closed in, as in a sealed box).  Nodes are independent: the node after an
unreachable one starts from the last node reached.

Each node starts from a polynomial extrapolation of the last nodes reached
(``predictor``: cubic by default, from four nodes; ``linear`` is the
second-order prediction of earlier versions), without obstacles kept in
the task space (:func:`in_task_space`): the extrapolated null-space motion is dropped, so
the prediction saves Gauss-Newton steps without changing which answer the
least joint motion reaches.  The QPs go straight to DAQP
when it is the back-end (its own call, without qpsolvers' conversions);
every other back-end is called through qpsolvers.

Constraints come from :mod:`eqplan.constraints` (one definition each, the
same as ``nlp``'s): the box and the rate limit as bounds on the step, the
relaxed limit linearised into rows; with a scene, the clearance rows of
:mod:`eqplan.constraints.clearance`.  In a scene a node whose step from the
last is more than :data:`JUMP` times the step before it is also converged
from the last node itself, and the nearer answer kept (the predictor would
amplify the bend of a dodge into an oscillation); a jump that remains (the
homotopy of the earlier nodes ended at an obstacle, and the search found the
node in another) is planned away backwards where the later homotopy reaches
back to the first node (:func:`_one_homotopy`); after the nodes, the whole path is smoothed
at once (:mod:`.smoothing`: every node moves in one sparse QP per iteration,
so that a dodge starts early and consecutive nodes stay on one side of an
obstacle); a plan whose smoothed timing still needs slowing has its nodes
marched again from random starts, in other homotopy classes (:mod:`.marches`);
then come the approach from the start and the certificate of the
executed motion between nodes (:mod:`.approach`).

Convergence at singular solutions (the straight arm's tip, a pose at full
reach, where ``J`` loses rank at the answer): Gauss-Newton converges only
linearly there, and a damping floor ``lambda`` stalls it once ``|J|^2`` falls
below ``lambda`` (measured: 2.3e-6 m short of the straight arm's tip).  When
an accepted step reduces the cost by less than a factor 4 the damping may
fall below ``damping``, down to ``damping * 1e-6``, and the next step is the
exact unconstrained one (a Cholesky solve) where it keeps the bounds:
DAQP's steps were measured to lose the accuracy that such steps need.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
from dataclasses import asdict, dataclass

import numpy as np

from ..constraints.tension import TensionLimit, plan_within_margins
from ..enclosure import Enclosures
from ..kinematics.directions import slerp
from ..kinematics.reach import ReachBounds
from ..problem import Problem
from ..scene import checks_anything
from . import marches
from .approach import check_path, failing_lines, plan_approach
from .base import Plan, Status, tip_model
from .compiled_loop import LoopState, loop_of
from .insertion import insert
from .node_solver import LOOP_LIMITS, RESTART_DRAWS, NodeSolver
from .options import at_least, check_types, one_of, positive

log = logging.getLogger(__name__)

LIMIT_MODES = ("box", "relaxed")
#: Degree of the polynomial that predicts each node's start from the nodes before it.
PREDICTORS = {"linear": 1, "quadratic": 2, "cubic": 3}


@dataclass(frozen=True)
class QPOptions:
    """Options of the ``qp`` planner."""

    solver: str = "daqp"
    """QP back-end: ``daqp`` (called directly, the fastest measured here) or any qpsolvers back-end."""
    limits: str = "box"
    """``box``: the robot's hardware box (default); ``relaxed``: the paper's eq. 29."""
    pos_tol: float = 1e-12
    """Position tolerance per node in [m]."""
    dir_tol_deg: float = 1e-10
    """Direction tolerance per node in [deg]."""
    max_iter: int = 30
    """Gauss-Newton steps per node (and per homotopy stage) before giving up."""
    damping: float = 1e-9
    """Smallest Levenberg-Marquardt damping lambda in [m^2/rad^2] while convergence is fast.

    ``J^T J`` has rank 5 of 10: with ``lambda = 1e-12`` DAQP's steps were
    measured 1e-8 m off their own linear model, with 1e-9 they are exact to
    1e-13 m, while the bias on the step, ``lambda / sigma_min^2 ~ 1e-7``
    relative, only slows the quadratic convergence imperceptibly."""
    posture_weight: float = 0.0
    """Null-space pull towards the straight arm per node, in [0, 1]; 0: least joint motion."""
    max_step: float = 0.2
    """Trust region: largest change of any angle in one step in [rad]."""
    max_rate: float | None = None
    """Optional joint-rate limit in [rad/s] between consecutive nodes."""
    restarts: int = 20
    """Seeded random restarts for a node the homotopy cannot reach."""
    seed: int = 0
    """Seed of the restarts' generator (>= 0)."""
    predictor: str = "cubic"
    """Start of each node: ``cubic``, ``quadratic`` or ``linear`` extrapolation of the nodes before it."""
    search_budget: int = 1500
    """Gauss-Newton steps at most per node for the search (homotopy and restarts) after its direct try."""
    scene: bool = True
    """Keep the body's clearance from the problem's obstacles and from itself (``false``: blind to the scene)."""
    tensions: bool = True
    """Keep every node holdable within ``[cables] max_tension`` when the arm has masses (``false``: blind)."""
    compiled_loop: bool = True
    """Plan runs of nodes with no rows besides the box in compiled code (:mod:`.compiled_loop`); ``false``:
    every node in Python (the same algorithm, answers equal to round-off)."""

    def __post_init__(self):
        check_types(self)
        one_of(self, "limits", LIMIT_MODES)
        one_of(self, "predictor", tuple(PREDICTORS))
        if self.solver != "daqp":  # a dependency, called directly (node_solver.QPBackend): no qpsolvers import
            import qpsolvers

            if self.solver not in qpsolvers.available_solvers:
                one_of(self, "solver", tuple(qpsolvers.available_solvers))
        if not 0 <= self.posture_weight <= 1:
            one_of(self, "posture_weight", ("a number in [0, 1]",))
        positive(self, "pos_tol", "dir_tol_deg", "damping", "max_step", "max_rate")
        at_least(self, "max_iter", 1)
        for name in ("restarts", "seed", "search_budget"):
            at_least(self, name, 0)


def _first_node_approach(problem, solver, q1, p_t, a_t, bounds, opts, rng):
    """The first node and its approach: ``(q, Approach or None)``.

    The node reached is kept when the straight line or a retraction along the tip's axis joins it to
    the start (:func:`.approach.plan_approach` without sampling).  Otherwise other configurations at
    the same target are sought, from collision-free random seeds (at most :data:`ALTERNATIVES`, each
    with :data:`ALTERNATIVE_BUDGET` Gauss-Newton steps), and the first that such an approach joins to
    the start is the node (not under a tension cap, where the node reached is the one its cables
    hold).  None: no quick approach; :func:`.approach.check_path` then samples one.
    """
    clear = solver.clear
    target = (p_t, a_t)
    app = plan_approach(problem, clear.body, q1, solver.limits, solver, target, sampling=False)
    if app.ok or solver.tension is not None:  # under a tension cap the node is the held one
        return q1, app if app.ok else None
    lb, ub = bounds
    search = dataclasses.replace(opts, search_budget=ALTERNATIVE_BUDGET, restarts=0)
    tried = [q1]
    for _ in range(ALTERNATIVES):
        for _ in range(RESTART_DRAWS):
            q0 = solver.limits.project(rng.uniform(lb, ub))
            if clear.free(q0):
                break
        else:
            continue
        q2, ok = solver.search(q0, p_t, a_t, bounds, rng, opts=search)[:2]
        if not ok or min(np.abs(q2 - t).max() for t in tried) < 1e-3:
            continue
        tried.append(q2)
        app = plan_approach(problem, clear.body, q2, solver.limits, solver, target, sampling=False)
        if app.ok:
            app.info["node_candidates"] = len(tried)
            return q2, app
    return q1, None


def _continuous(solver, q_prev, q1, tg, k, bounds, opts: QPOptions) -> tuple[np.ndarray, bool]:
    """Node ``k`` in the homotopy of node ``k - 1``: ``q1`` when the straight line from ``q_prev`` to it is
    certified, else the node reached by continuation from ``q_prev`` (:data:`CONTINUATION` intermediate
    targets on the line and great circle between the two targets, each converged with the clearance
    rows), when its line is certified; else ``q1``.  Also whether the line to the node returned stays
    uncertified (a crossing that :func:`_one_homotopy` tries to plan away).

    A node that the search reached from elsewhere (a restart) may be in another homotopy class: every
    node is clear, but the motion between them crosses an obstacle.
    """
    body = solver.clear.body
    if not failing_lines(body, np.stack([q_prev, q1])):
        return q1, False
    p0, a0 = tg.positions[k - 1], tg.directions[k - 1]
    p1, a1 = tg.positions[k], tg.directions[k]
    loose = dict(pos_tol=1e-7, dir_tol=1e-7)
    tol = dict(pos_tol=opts.pos_tol * 0.5, dir_tol=solver.dir_tol * 0.5)
    q = q_prev
    for i in range(1, CONTINUATION + 1):
        f = i / CONTINUATION
        final = i == CONTINUATION
        q, ok = solver.converge(
            q,
            p0 + f * (p1 - p0),
            slerp(a0, a1, f),
            bounds,
            posture=False,
            max_iter=opts.max_iter,
            **(tol if final else loose),
        )[:2]
        if not ok:
            return q1, True
    if failing_lines(body, np.stack([q_prev, q])):
        return q1, True
    log.debug("node %d: reached by continuation from node %d (the search's answer crossed an obstacle)", k, k - 1)
    return q, False


#: A step between consecutive nodes (the largest angle change) of more than this many times the median
#: step, plus :data:`BACKWARD_FLOOR` [rad], is a jump that :func:`_one_homotopy` tries to remove.
BACKWARD_JUMP = 10.0
BACKWARD_FLOOR = 0.05


def _jump_limit(nodes: np.ndarray) -> tuple[np.ndarray, float]:
    """The largest step of each angle between consecutive ``nodes``, and the step above which it is a jump
    [rad]: :data:`BACKWARD_JUMP` median steps plus :data:`BACKWARD_FLOOR` (``inf`` for a single node)."""
    steps = np.abs(np.diff(nodes, axis=0)).max(axis=1)
    return steps, (BACKWARD_JUMP * float(np.median(steps)) + BACKWARD_FLOOR if len(steps) else np.inf)


def _one_homotopy(problem, solver, out: np.ndarray, approach, opts: QPOptions, tol: dict, crossed=()):
    """The nodes before a jump planned again backwards from the node after it, so that every node is in
    the jump's later homotopy class.  Returns ``(nodes, approach of the first node or None, info)``.
    A jump is a step of more than :data:`BACKWARD_JUMP` times the median step (plus
    :data:`BACKWARD_FLOOR`), or one of the nodes ``crossed``, whose line from the node before stayed
    uncertified whatever its size (:func:`_continuous`).

    Marching forwards, a node whose homotopy ends at an obstacle (the arm pressed against it, no
    continuation further) is reached by the search in another class: every node is clear, but the
    motion between the two classes crosses an obstacle or is far too fast to keep the task's timing.
    Marching backwards from the later node, target by target to node 0, keeps that class throughout
    when it exists there: each backward node converged from the one after it, no step a jump, and every
    line between them certified (:func:`.approach.failing_lines`).  The plan is changed only then, and
    only where the new first node has a quick approach (:func:`.approach.plan_approach` without
    sampling) or the old plan's jump was not certified anyway (its approach is then sampled).  The
    latest jump is tried first (one backward pass removes every jump before it too).
    """
    steps, limit = _jump_limit(out)
    if not len(steps):
        return out, approach, None
    jumps = sorted({int(i) + 1 for i in np.flatnonzero(steps > limit)} | set(crossed))
    if not jumps:
        return out, approach, None
    tg, body = problem.targets, solver.clear.body
    bounds = (solver.limits.lb, solver.limits.ub)
    for k in reversed(jumps):
        new = out.copy()
        q = out[k]
        for j in range(k - 1, -1, -1):
            q1, ok = solver.converge(
                q, tg.positions[j], tg.directions[j], bounds, posture=False, max_iter=opts.max_iter, **tol
            )[:2]
            if not ok or np.abs(q1 - q).max() > limit:
                break
            new[j] = q = q1
        else:
            if failing_lines(body, new[: k + 1]):
                continue
            target = (tg.positions[0], tg.directions[0])
            quick = plan_approach(problem, body, new[0], solver.limits, solver, target, sampling=False)
            if not (quick.ok or failing_lines(body, out[k - 1 : k + 1])):
                continue
            log.debug("nodes 0-%d planned again backwards from node %d, in its homotopy class", k - 1, k)
            info = {"from_node": k, "jumps": jumps, "largest_step_before_deg": math.degrees(float(steps[k - 1]))}
            return new, quick if quick.ok else None, info
    return out, approach, {"jumps": jumps, "replanned": False}


def _smooth(problem, solver, nodes: np.ndarray, opts: QPOptions, approach):
    """The nodes smoothed, the first node too unless its quick approach is lost
    (:func:`.smoothing.smooth_with_first`).  Returns ``(nodes, info, approach of the first node or
    None)``."""
    target = (problem.targets.positions[0], problem.targets.directions[0])

    def quick(q0):
        found = plan_approach(problem, solver.clear.body, q0, solver.limits, solver, target, sampling=False)
        return found if found.ok else None

    from .smoothing import smooth_with_first  # qpsolvers and scipy.sparse: only in a scene

    out, info, moved = smooth_with_first(problem, solver, nodes, opts, quick, lambda: approach is not None)
    return out, info, moved if not np.array_equal(out[0], nodes[0]) else approach


def repair_crossings(problem, solver, nodes: np.ndarray):
    """Nodes whose executed curve to the next is not certified, moved off the obstacles.

    Two consecutive nodes that both hug a convex obstacle at the margin have a motion between them that
    cuts into it (the chord of a curve around it); a piece that sweeps fast past an obstacle can dip
    below the margin between the smoothing's watched points.  Two repairs (never of the first node,
    whose approach is planned):

    * the path smoothed again (:func:`.smoothing.smooth_path`) with the worst point of each such piece
      (:func:`.smoothing.worst_points`) watched over the cushioned margin, in up to
      :data:`REPAIR_ROUNDS` rounds while pieces fail (each adds their worst points): the nodes move
      together, so the timing stays as smooth as before;
    * both ends of each such piece moved within the task's null space to :data:`REPAIR_STANDOFFS` over
      the margin in turn (:func:`.insertion.standoff`), until the piece is certified: a node alone
      moves, which may make the timing need slowing.

    The second smoothing is tried only where the timing needs no slowing (a smoothing that stalled short
    of it would stall again, at the cost of its iterations: 6 s (qp) and 23 s (nlp) more on an unseen
    arc).  Its path is kept when every piece is certified and its timing needs no slowing (or no more
    than the standoffs', or they leave a piece uncertified).  Returns ``(nodes, report)``: ``{}`` when
    every piece was certified, else the pieces that were not (``pieces``), the repair kept (``by``:
    ``"smoothing"``, with its ``rounds``, or ``"standoffs"``, with the ``nodes`` moved) and the pieces
    it leaves uncertified (``left``; :func:`.approach.check_path` then plans connections).
    """
    from ..motion.timing import ExecutedCurve, time_task
    from .approach import failing_pieces

    box = problem.arm.joint_limit
    body = solver.clear.body

    def curve(q):
        return ExecutedCurve(q, problem.motion, problem.node_time, box)

    def failing(q):
        return failing_pieces(body, curve(q))

    def slowdown(q):
        return time_task(q, problem.node_time, problem.motion).slowdown

    executed = curve(nodes)
    bad = failing_pieces(body, executed)
    if not bad:
        return nodes.copy(), {}

    def standoffs():
        off, moved, left = _standoffs(problem, solver, nodes, bad, failing)
        return off, {"pieces": bad, "by": "standoffs", "nodes": moved, "left": left}

    if slowdown(nodes) > 1.0:  # the smoothing stalled short of the timing: a second one would stall too
        return standoffs()
    smoothed, rounds, left = _resmoothed(problem, solver, nodes, executed, bad, curve)
    again = {"pieces": bad, "by": "smoothing", "rounds": rounds, "left": left}
    if left:
        return standoffs()
    slower = slowdown(smoothed)
    if slower <= 1.0:
        return smoothed, again
    off, report = standoffs()
    return (smoothed, again) if report["left"] or slower <= slowdown(off) else (off, report)


def _resmoothed(problem, solver, nodes: np.ndarray, executed, bad: list, curve) -> tuple[np.ndarray, int, list]:
    """:func:`repair_crossings`'s smoothing with the failing pieces' worst points watched, from ``nodes``
    (their executed curve ``executed``, whose pieces ``bad`` fail; ``curve(q)``: the executed curve of
    ``q``): ``(nodes, rounds, pieces still failing)``."""
    from .approach import failing_pieces
    from .smoothing import smooth_path, worst_points

    body = solver.clear.body
    watch: dict[int, np.ndarray] = {}
    q, rounds = nodes, 0
    while rounds < REPAIR_ROUNDS:
        rounds += 1
        for k, fracs in worst_points(body, executed, bad).items():
            watch[k] = np.union1d(watch.get(k, fracs), fracs)
        q, _ = smooth_path(problem, solver, q, solver.opts, watch=watch)
        executed = curve(q)
        bad = failing_pieces(body, executed)
        if not bad:
            break
    return q, rounds, bad


def _standoffs(problem, solver, nodes: np.ndarray, bad: list, failing) -> tuple[np.ndarray, list, list]:
    """:func:`repair_crossings`'s standoffs: ``(nodes, [moved node indices], pieces still failing)``."""
    from .insertion import standoff

    tg = problem.targets
    margin = solver.clear.margin
    q = nodes.copy()
    moved: set[int] = set()
    for extra in REPAIR_STANDOFFS:
        for j in sorted({j for k in bad for j in (k, k + 1) if j > 0}):
            off = standoff(solver, q[j], tg.positions[j], tg.directions[j], margin + extra)
            if off is not None:
                q2, ok = solver.converge(
                    off,
                    tg.positions[j],
                    tg.directions[j],
                    (solver.limits.lb, solver.limits.ub),
                    posture=False,
                    max_iter=solver.opts.max_iter,
                    pos_tol=solver.opts.pos_tol * 0.5,
                    dir_tol=solver.dir_tol * 0.5,
                )[:2]
                if ok and solver.clear.free(q2):
                    q[j] = q2
                    moved.add(j)
        bad = failing(q)
        if not bad:
            break
    return q, sorted(moved), bad


#: Rounds of :func:`repair_crossings`'s smoothing, each watching the worst points of the pieces still failing.
REPAIR_ROUNDS = 3

#: Clearances over the margin [m] that :func:`repair_crossings` moves the ends of an uncertified piece to.
REPAIR_STANDOFFS = (0.005, 0.012, 0.025)


#: Intermediate targets of :func:`_continuous`.
CONTINUATION = 8


#: Other configurations of the first node tried when its own has no quick approach, and the
#: Gauss-Newton steps of each search.
ALTERNATIVES = 12
ALTERNATIVE_BUDGET = 300


def _jumped(q1, q, history: list, k: int) -> bool:
    """Whether node ``k`` at ``q1`` moved from the last node ``q`` by more than :data:`JUMP` times the step
    before it (plus :data:`JUMP_FLOOR`)."""
    if len(history) < 2 or history[-1][0] != k - 1 or history[-2][0] != k - 2:
        return False
    before = float(np.abs(history[-1][1] - history[-2][1]).max())
    return float(np.abs(q1 - q).max()) > JUMP * before + JUMP_FLOOR


#: A node's step that is this many times the step before it (plus the floor [rad]) is a jump.
JUMP = 2.0
JUMP_FLOOR = 1e-3


class _LazyGenerator:
    """``numpy.random.default_rng(seed)``, made on first use (most plans never draw: 12 us saved)."""

    def __init__(self, seed: int):
        self._seed, self._rng = seed, None

    def __getattr__(self, name):
        if self._rng is None:
            self._rng = np.random.default_rng(self._seed)
        return getattr(self._rng, name)


#: Damping of :func:`in_task_space`'s normal equations (``J J^T`` is singular along the tip direction's
#: own row, and at singular poses): it shrinks the kept step by ``s^2 / (s^2 + eps)`` along a singular
#: value ``s`` of ``J``, so the step never grows; against ``s^2`` of order 1e-2 to 10 on a metre-scale arm
#: it changes nothing else to 1e-7.
PREDICTOR_DAMPING = 1e-9


def in_task_space(jac: np.ndarray, q: np.ndarray, guess: np.ndarray) -> np.ndarray:
    """The predictor's step from ``q`` to ``guess`` with its null-space part removed:
    ``q + J^T (J J^T + eps I)^-1 J (guess - q)``, ``J`` the (6, 2N) tip Jacobian at ``q``.

    The polynomial predictor extrapolates every angle, the task's null space too, and Gauss-Newton from
    its guess corrects only the task: the null-space part of each node's move would then carry over to
    the next one and grow (a cubic predictor of the last four nodes does so like a fourth difference),
    measured up to 30 deg a node on waypoint paths whose own motion is 1 deg a node.  The kept step is
    the task-space part of the prediction, so every node moves, to first order, as little as the task
    allows from the node before it (least joint motion, as without a predictor), and the prediction
    still saves the Gauss-Newton steps of the task's motion.  nodeloop.c computes the same.

    Only without obstacles (the self-clearance of an arm with a link radius alone keeps it): among
    obstacles the clearance rows bend the node sequence, the jump check of the node loop and the
    smoothing shape the path, and this projection was measured to make the clutter arc slower to plan
    (qp 0.48 s against 0.28 s; nlp, from that seed, 3.1 s against 0.55 s).
    """
    m = jac @ jac.T
    m.flat[::7] += PREDICTOR_DAMPING
    # LAPACK's dgesv, as numpy.linalg.solve calls it (the same answer bit for bit) without numpy's checks
    # (half the time); the guess unchanged when it fails, as in nodeloop.c
    _, _, y, info = _dgesv()(m, jac @ (guess - q))
    return guess if info else q + jac.T @ y


@functools.cache
def _dgesv():
    """scipy's LAPACK ``dgesv``, imported on first use: scipy.linalg costs 0.25 s of a plan's start, and the
    compiled node loop (the free arc's usual path) never calls it."""
    from scipy.linalg.lapack import dgesv

    return dgesv


def _extrapolate(history: list, k: int, degree: int):
    """The polynomial extrapolation to node ``k`` of the last consecutive nodes reached, or None.

    history: ``[(node, q), ...]`` of reached nodes, oldest first.  Uses the
    highest degree up to ``degree`` that the consecutive nodes allow.
    """
    run = 0
    for j in range(1, min(degree + 1, len(history)) + 1):
        if history[-j][0] != k - j:
            break
        run = j
    d = min(degree, run - 1)
    if d < 1:
        return None
    # equally spaced nodes: q_k = sum_j (-1)^(j+1) C(d+1, j) q_{k-j}
    out = np.zeros_like(history[-1][1])
    for j in range(1, d + 2):
        out += (-1) ** (j + 1) * math.comb(d + 1, j) * history[-j][1]
    return out


#: Nodes of a plan that neither the search nor an insertion (:func:`.insertion.insert`) reached, after which
#: no more insertions are tried: a node out of reach costs each of them a search per stand-off.
INSERTION_TRIES = 3


def plan_qp(problem: Problem, opts: QPOptions | None = None, *, with_path: bool = True) -> Plan:
    """Plan every node of ``problem`` with the QP differential IK.

    With a scene, the plan also gets its approach and the dense checks of the
    lines between nodes (:func:`.approach.check_path`); ``with_path=False``
    skips them (for ``nlp``'s seed, whose answer gets its own).  Under a
    tension cap, the nodes are planned within :data:`~eqplan.constraints.tension.MARGINS`
    below it in turn, until the lines between them can be held too.
    """
    opts = opts or QPOptions()
    if not opts.tensions or TensionLimit.of(problem) is None:
        return _plan_qp(problem, opts, with_path, None)
    return plan_within_margins(problem, lambda limit: _plan_qp(problem, opts, with_path, limit), "qp")


def _plan_qp(problem: Problem, opts: QPOptions, with_path: bool, tension: TensionLimit | None) -> Plan:
    """:func:`plan_qp` with one tension limit (or none)."""
    solver = NodeSolver(problem, opts, tension)
    tg = problem.targets
    rng = _LazyGenerator(opts.seed)
    q = solver.limits.project(problem.start.reshape(-1).astype(float))
    reach_bounds = ReachBounds.of(problem.arm)
    refused = reach_bounds.refusals(tg.positions, tg.directions, opts.pos_tol, solver.dir_tol)
    closed_in = Enclosures(problem.scene, reach_bounds.length) if solver.clear is not None else None
    out = np.zeros((tg.nodes, problem.arm.dof))
    node_it = np.zeros(tg.nodes, dtype=int)
    history: list = []
    first_approach = None
    unreachable, unholdable, strategies = [], [], {"direct": 0, "search": 0, "refused": 0}
    crossed: list[int] = []  # nodes whose line from the node before stayed uncertified (_continuous)
    tol = dict(pos_tol=opts.pos_tol * 0.5, dir_tol=solver.dir_tol * 0.5)
    degree = PREDICTORS[opts.predictor]
    in_task = solver.clear is None or not problem.scene.obstacles  # see in_task_space
    fast = solver.compiled = solver.box_loop()
    # one count of the compiled QPs, the loop's and converge's
    state = (
        None
        if fast is None
        else LoopState(tg.positions, tg.directions, refused, out, q, degree, solver.compiled_solves)
    )
    resume, stopped = 0, -1  # the compiled loop did the nodes before ``resume`` and could not do ``stopped``
    compiled_nodes = 0
    misses: dict[int, np.ndarray] = {}  # where the search for each unreachable node ended (held in a scene)
    insertions = 0  # nodes neither the search nor an insertion reached (at most INSERTION_TRIES tried)
    for k in range(tg.nodes):
        if k < resume:
            continue
        if fast is not None and k != stopped:
            state.q[:] = q
            state.put_history(history)
            resume = stopped = fast.run(k, state, solver.limits.lb, solver.limits.ub, tol, opts, LOOP_LIMITS)
            node_it[k:resume] = state.iters[k:resume]
            strategies["direct"] += resume - k
            compiled_nodes += resume - k
            if resume > k:
                q, history = state.q.copy(), state.history()
                continue
        if k in refused:
            out[k] = q  # held where it is; the next node starts from the last one reached
            unreachable.append(k)
            strategies["refused"] += 1
            log.info("node %d refused: %s", k, refused[k])
            continue
        lb, ub = solver.limits.lb, solver.limits.ub
        prev = None
        if solver.limits.couples and k > 0:
            # a rate limit couples each node to the one before it as planned (reached or not):
            # the robot passes through both
            q = prev = out[k - 1]
            lb, ub = solver.limits.node_bounds(q)
        p_t, a_t = tg.positions[k], tg.directions[k]
        guess = _extrapolate(history, k, degree)
        posture = k > 0 and opts.posture_weight > 0
        node = dict(max_iter=opts.max_iter, prev=prev, **tol)
        if fast is not None and k == stopped:
            # the compiled loop's direct iteration missed this node, from the guess the branch below would
            # make (the extrapolation in the task space, clipped; C's, equal to round-off) and in the code
            # solver.converge runs: the search goes on from what it reached
            q1, ok, it = out[k].copy(), False, int(state.iters[k])
            ep, ed = (float(e) for e in state.errors[k])
            plain = guess is None  # the iteration from q itself
        else:
            if guess is not None and in_task:
                guess = in_task_space(solver.model(q, p_t, a_t).jac, q, guess)
            if guess is None:
                guess = q
            elif solver.box_only:
                guess = np.clip(guess, lb, ub)
            else:
                guess = solver.limits.project(np.clip(guess, lb, ub))
            if solver.clear is not None and guess is not q and not solver.clear.free(guess):
                guess = q  # a predicted start in collision: from the last node reached, which is free
            q1, ok, it, ep, ed = solver.converge(guess, p_t, a_t, (lb, ub), posture=posture, **node)
            if ok and solver.clear is not None and guess is not q and _jumped(q1, q, history, k):
                # in a scene the clearance rows bend the node sequence, and the polynomial predictor amplifies
                # a bend into an oscillation: from the last node itself, and the answer nearer to it
                q2, ok2, it2 = solver.converge(q, p_t, a_t, (lb, ub), posture=posture, **node)[:3]
                it += it2
                if ok2 and np.abs(q2 - q).max() < np.abs(q1 - q).max():
                    q1 = q2
            plain = guess is q and not posture  # that was already the plain iteration from q
        if not ok and closed_in is not None and (why := closed_in.why(p_t, opts.pos_tol)):
            # no body keeping the margin reaches the target from the base (:mod:`eqplan.enclosure`): refused
            # now, not after a search and the insertions that cannot succeed
            refused[k] = why
            out[k] = q
            node_it[k] = it
            unreachable.append(k)
            strategies["refused"] += 1
            log.info("node %d refused: %s", k, why)
            continue
        if ok:
            strategies["direct"] += 1
        else:
            q1, ok, it2, ep, ed = solver.search(q, p_t, a_t, (lb, ub), rng, (q1, ep, ed) if plain else None, prev=prev)
            it += it2
            strategies["search"] += 1
            if not ok and insertions < INSERTION_TRIES and solver.clear is not None and not solver.limits.couples:
                # an enclosure's node: the tip in along the target's axis from outside the opening
                inserted = insert(solver, q, p_t, a_t, (lb, ub), rng) if solver.tension is None else None
                if inserted is not None:
                    q1, ok, ep, ed = inserted, True, 0.0, 0.0
                    strategies["insertion"] = strategies.get("insertion", 0) + 1
                else:
                    insertions += 1
        if ok and solver.tension is not None and not solver.tension.holdable(q1):
            # the cables cannot hold the node reached: from the last node (or the start), which they
            # hold, along configurations they hold; else the node itself repaired
            again = solver.converge(q, p_t, a_t, (lb, ub), posture=False, hold=True, **node)
            q2, ok2 = again[0], again[1]
            if ok2 and solver.tension.holdable(q2):
                q1 = q2
            else:
                q1, held = solver.hold(q1, p_t, a_t, (lb, ub))
                if not held:
                    unholdable.append(k)
                    log.info("node %d: no configuration found that the cables hold", k)
        if k == 0 and ok and solver.clear is not None:
            q1, first_approach = _first_node_approach(problem, solver, q1, p_t, a_t, (lb, ub), opts, rng)
        elif ok and solver.clear is not None and history and history[-1][0] == k - 1 and solver.tension is None:
            q1, crossing = _continuous(solver, out[k - 1], q1, tg, k, (lb, ub), opts)
            if crossing:
                crossed.append(k)
        out[k] = q1
        node_it[k] = it
        if ok:
            q = q1
            history.append((k, q1))
            del history[: -(degree + 1)]
        else:
            unreachable.append(k)
            log.info("node %d unreachable: %.3g m, %.3g deg short", k, ep, math.degrees(ed))
            misses[k] = q1
            if solver.clear is not None:
                # in a scene the node is held at the last configuration reached (the start before any), as a
                # refused node is: the motion waits there, clear, instead of swinging through the obstacles
                # to where the search ended (``Plan.misses``)
                out[k] = q
    info: dict = {}
    if solver.clear is not None and not unreachable and solver.tension is None and not solver.limits.couples:
        out, first_approach, backward = _one_homotopy(problem, solver, out, first_approach, opts, tol, crossed)
        if backward is not None:
            info["backward"] = backward
        out, info["smoothing"], first_approach = _smooth(problem, solver, out, opts, first_approach)
        slowdown = info["smoothing"]["slowdown_after"]
        if slowdown > 1.0:
            # another homotopy class may follow the task at its pace (:mod:`.marches`)
            limit = _jump_limit(out)[1]
            smooth = lambda nodes, approach: _smooth(problem, solver, nodes, opts, approach)  # noqa: E731
            better, info["restarts"] = marches.restart(problem, solver, slowdown, opts, tol, limit, rng, smooth)
            if better is not None:
                out, info["smoothing"], first_approach = better
        out, repair = repair_crossings(problem, solver, out)
        if repair:
            info["repair"] = repair
    approach, crossing, no_approach, connections, held = None, [], "", {}, []
    if solver.clear is not None and with_path:
        # connections only where nothing but the box and the clearance binds the motion between nodes (a
        # connection's waypoints are not held to a tension limit or a coupling of consecutive nodes)
        connect = solver.tension is None and not solver.limits.couples
        checked = check_path(
            problem, solver.clear.body, out, unreachable, solver.limits, solver, first_approach, connect
        )
        approach, crossing, no_approach = checked.approach, checked.crossing, checked.no_approach
        connections = checked.connections
        info.update(checked.info)
        out, unreachable, misses, held = checked.hold(out, unreachable, misses)  # nodes the motion holds
    if not with_path and first_approach is not None:
        approach = first_approach.waypoints  # for the caller (nlp's seed): the first node's quick approach
    status = Status.UNREACHABLE if unreachable else Status.COLLISION if crossing else Status.OK
    if unholdable and not unreachable:
        status = Status.TENSION_INFEASIBLE
        first = unholdable[0]
        need = solver.tension.model.distribute(out[first][None], upper=np.inf).tensions.max()
        msg = (
            f"{len(unholdable)} node(s) the cables cannot hold within max_tension "
            f"{solver.tension.model.cables.max_tension:g} N: {unholdable[:10]}; node {first} needs {need:.4g} N"
        )
    elif unreachable:
        first = unreachable[0]
        why = refused.get(first, "no configuration found within the search budget")
        if first == 0 and no_approach:
            why = f"{no_approach}, so every node is held at the start"
        at = misses.get(first, out[first])
        near = solver.clear.nearest(at) if first not in refused and solver.clear is not None else None
        if near is not None:
            why += f"; closest pair there: link {near.link} and {near.other}, {near.clearance:.4g} m"
        msg = (
            f"{len(unreachable)} node(s) not reached within the {opts.limits} limits: {unreachable[:10]}"
            f"; node {first}: {why}"
        )
        if held and not no_approach:
            msg += "; " + checked.held_words(held)
    elif crossing:
        msg = f"every node converged, but the line from node {crossing[0]} to the next breaks the margin"
    elif connections:
        msg = (
            f"every node converged; {len(connections)} certified connection(s) between nodes, "
            f"from node(s) {sorted(connections)}"
        )
    else:
        msg = "every node converged"
    return Plan(
        active=out.reshape(tg.nodes, -1, 2),
        status=status,
        message=msg,
        iterations=solver.qp_solves,
        node_iterations=node_it,
        unreachable_nodes=unreachable,
        info={
            "options": dict(_options_dict(opts)),
            **({} if solver.tension is None else {"unholdable_nodes": unholdable}),
            "qp_solves": solver.qp_solves,
            "compiled_loop": fast is not None,
            "compiled_scene": solver.scene_loop is not None,
            "compiled_nodes": compiled_nodes,
            "node_strategies": strategies,
            "refused_nodes": {str(k): v for k, v in sorted(refused.items())},
            **({} if solver.clear is None else {"clearance_checks": solver.clear.checks}),
            **({} if solver.tension is None else {"tension_checks": solver.tension.checks}),
            **info,
        },
        approach=approach,
        connections=connections,
        misses={k: v.reshape(-1, 2) for k, v in misses.items()},
    )


@functools.lru_cache(maxsize=64)
def _options_dict(opts: QPOptions) -> dict:
    """``asdict(opts)`` (the options are frozen: once per value; the plan's info gets a copy)."""
    return asdict(opts)


def prepare_qp(problem: Problem, opts: QPOptions) -> None:
    """Build the tip model of ``problem.arm`` and its compiled node loop (its body model, with a scene; its
    statics, with masses), once per arm and process."""
    tip_model(problem.arm)
    if opts.compiled_loop and opts.solver == "daqp":
        loop_of(problem.arm)
    if opts.tensions:
        from ..statics import statics_model

        model = statics_model(problem)
        if model is not None and problem.cables.max_tension is not None:  # compiled on first use
            model.equilibrium(problem.start.reshape(-1), np.zeros(model.count))
    if opts.scene and checks_anything(problem.scene, problem.arm):
        from ..constraints.clearance import BodyClearance

        BodyClearance(problem).prepare()
