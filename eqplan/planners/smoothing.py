"""Whole-path smoothing in a scene: every node moved at once, one sparse QP per iteration.

``qp`` reaches its nodes one after another and its clearance acts within each node's own steps, so
its dodge of an obstacle comes when the obstacle is met, late and hard, and a node found by a search
may sit on the other side of an obstacle from its neighbours; ``nlp``'s least joint motion ignores
the timing.  This stage anticipates over the whole path: each iteration (sequential quadratic
programming) moves the nodes ``k >= f`` (``f = 1``: the first node, whose approach is planned,
stays; ``f = 0``: it moves too) by the QP in the moves ``dq``

    min   1/K |W (q + dq)|^2  +  PENALTY * sum(s)
    s.t.  A_k dq_k = b_k                      the tip task, linearised (5 rows a node)
          G_k dq_k <= h_k                     each node's own rows (qp's damped clearance): hard
          G_j dq_(j) <= c_j - m' + s_j, s >= 0  every watched sample j, over the cushioned margin
                                              m' = margin + CUSHION: soft, an exact penalty
          box, and the trust region |dq_k| <= step

where ``W q`` are the rates and accelerations that the task timing needs, as fractions of the
limits: first differences over ``v T`` and second differences over ``a T^2`` (at rest at both
ends, :data:`REST`), plus, with ``f = 0``, a light pull of the first node towards the start.  The
watched samples are the moving nodes and :data:`FRACTIONS` of every piece of the curve that the
motion executes (:class:`eqplan.motion.timing.ExecutedCurve`), each moving with its piece's two
nodes (the chord's weights, to first order): a piece that cuts into an obstacle is pushed off it, so
consecutive nodes stay on one side of it.  A piece can still dip below the margin between its watched
points (a fast sweep past an obstacle); :func:`eqplan.planners.qp.repair_crossings` then smooths again
with the worst point of each such piece watched too (``watch``, :func:`worst_points`).

After the QP every node is converged back onto its target to the planner's tolerance with its exact
clearance at least the margin (a node for which that fails tries half its move, then stays); the
iteration is kept only when the merit (the objective, plus :data:`PENALTY` times each sample's depth
below the margin itself) falls, else shorter moves and then a smaller trust region are tried.
The smoothing ends when the task timing needs no slowing and every sample keeps the margin, or when
it stalls.  The squares spread the motion evenly but do not bound its peak: when they stall with the
timing still needing slowing, a second round adds the executed curve's exact extreme rates
(:func:`eqplan.motion.path.hermite_rates`: the velocities at the knots and at the vertices, the
accelerations at the pieces' ends), linearised, each within :data:`RATE_AIM` of its limit plus a
slack of cost :data:`RATE_PENALTY` (the rows near the limit only, :data:`RATE_WATCH`), and the merit
adds that penalty for every rate over its limit itself.  The QPs are solved by Clarabel (an
interior-point method, through ``qpsolvers``) on sparse matrices; OSQP was measured to stall on them.
No promise rests on the QP: every node is checked exactly, and the executed curve is certified
afterwards (:func:`.approach.check_path`).
"""

from __future__ import annotations

import logging
import warnings

import numpy as np
import qpsolvers
import scipy.sparse as sp

log = logging.getLogger(__name__)

#: SQP iterations at most (accepted or refused).
ITERATIONS = 30
#: Initial trust region of one iteration, per angle [rad]; halved when an iteration does not lower
#: the merit, doubled (up to :data:`MAX_STEP`) after one that does; the smoothing ends below
#: :data:`MIN_STEP`, or when an iteration lowers the merit by less than the fraction :data:`STALL`.
STEP = 0.04
MAX_STEP = 0.16
MIN_STEP = 0.0025
STALL = 1e-3
#: Exact penalty per metre of a watched sample's depth: below the cushioned margin in the QP, below the
#: margin in the merit (the objective is a mean of squared fractions of the limits).
PENALTY = 1e4
#: The rows keep this much over the margin [m], so that the motion next to a node can be certified
#: (the certificate's Lipschitz bound cannot certify a curve that touches the margin).
CUSHION = 3e-3
#: Weight of the first node's offset from the start (``first_free``), relative to a step between
#: nodes: a light pull (the approach covers the offset, at its own pace).
START = 0.1
#: The acceleration out of rest at the first node (and into rest at the last) per unit of the first
#: (last) step over ``T^2``: a cubic Hermite piece from slope 0 to the chord's slope.
REST = 4.0
#: The second round's exact penalty per unit of a rate's excess over its limit (as a fraction of it) in
#: the merit, and per unit of its excess over :data:`RATE_AIM` in the QP; rates above
#: :data:`RATE_WATCH` times the aim get rows (the objective's gradient per row is about 2 / K).
RATE_PENALTY = 1.0
RATE_AIM = 0.98
RATE_WATCH = 0.8
#: Points of each piece of the executed curve (fractions of it) whose clearance is watched.
FRACTIONS = np.array([0.25, 0.5, 0.75])
#: Fractions of an iteration's moves tried in turn, until every node converges back onto its target
#: with its clearance and the merit falls (else the trust region is halved).
LINE_SEARCH = (1.0, 0.5, 0.25)
#: Halvings of one node's move that fails before the node stays where it was.
NODE_HALVINGS = 2
#: Gauss-Newton steps at most that bring a moved node back onto its target (near a singular answer
#: the convergence is only linear).
CONVERGE_STEPS = 100


def smooth_path(
    problem, solver, nodes: np.ndarray, opts, *, first_free: bool = False, watch: dict | None = None
) -> tuple[np.ndarray, dict]:
    """``nodes`` (K, 2N) smoothed as the module says; returns ``(nodes, info)``.

    first_free: the first node moves too, pulled lightly towards the start (:data:`START`): its
    approach must then be planned for the node returned.
    watch: ``{piece: fractions}``, more points of the executed curve to watch (:func:`worst_points`:
    where a piece's certificate failed).  Each is held over the cushioned margin in the merit too, not
    only in the rows, since a point between the margin and the cushion may be what the certificate
    could not prove.
    """
    from ..motion.timing import time_task

    settings, node_time = problem.motion, problem.node_time

    def slowdown(q):
        return time_task(q, node_time, settings).slowdown

    # each node's rate and acceleration as fractions of the limits, at the task's own node times
    rates = (1.0 / (settings.max_velocity * node_time), 1.0 / (settings.max_acceleration * node_time**2))
    start = problem.start.reshape(-1) if first_free else None
    path = _Path(problem, solver, start, rates, watch)
    q = nodes.copy()
    merit, clear = path.merit(q)
    info = {"slowdown_before": slowdown(q), "merit_before": merit, "iterations": 0, "accepted": 0}
    done = info["slowdown_before"] <= 1.0 and clear
    if len(nodes) <= path.first or done:
        info["slowdown_after"] = info["slowdown_before"]
        return q, info
    tol = dict(pos_tol=opts.pos_tol * 0.5, dir_tol=solver.dir_tol * 0.5)
    q, merit = _descend(path, q, merit, tol, slowdown, info)
    info["merit_after"] = merit
    info["slowdown_after"] = slowdown(q)
    if info["slowdown_after"] > 1.0:  # the squares stalled short of the limits: bound the peaks
        path.rates_capped = True
        merit = path.merit(q)[0]
        before = info["iterations"]
        q, merit = _descend(path, q, merit, tol, slowdown, info)
        info["rate_iterations"] = info["iterations"] - before
        info["merit_after"] = merit
        info["slowdown_after"] = slowdown(q)
    return q, info


def _descend(path, q, merit, tol, slowdown, info) -> tuple[np.ndarray, float]:
    """Iterations of :func:`smooth_path` on ``path`` from ``q`` (of merit ``merit``) until the timing needs no
    slowing with every sample clear, a stall or :data:`ITERATIONS`; counted into ``info``."""
    solver, tg = path.solver, path.targets
    lb, ub = solver.limits.lb, solver.limits.ub
    step = STEP
    for _ in range(ITERATIONS):
        if step < MIN_STEP:
            break
        info["iterations"] += 1
        dq = path.step(q, step, lb, ub)
        if dq is None:
            step *= 0.5
            continue
        for scale in LINE_SEARCH:
            trial = _moved(solver, q, scale * dq, path.first, tg, (lb, ub), tol)
            new, clear = path.merit(trial)
            log.debug("smoothing: step %.3g rad x %g, merit %.6g -> %.6g", step, scale, merit, new)
            if new < merit - 1e-9 * merit:
                break
        else:
            step *= 0.5
            continue
        q, merit, gain = trial, new, (merit - new) / merit
        info["accepted"] += 1
        if gain < STALL or (slowdown(q) <= 1.0 and clear):
            break
        step = min(2 * step, MAX_STEP)
    return q, merit


#: Evenly spaced points of a piece (its two nodes included) at which :func:`worst_points` measures it.
SCAN = 33


def worst_points(body, curve, pieces) -> dict[int, np.ndarray]:
    """``{piece: [fraction]}``: the point of each of ``pieces`` of ``curve`` (an
    :class:`~eqplan.motion.timing.ExecutedCurve`) with the least clearance, of :data:`SCAN` evenly
    spaced ones without the two nodes (watched anyway): the ``watch`` of :func:`smooth_path` for pieces
    whose certificate failed."""
    pieces = np.asarray(pieces, dtype=int)
    fracs = np.linspace(0.0, 1.0, SCAN)[1:-1]
    configs = curve.at(np.repeat(pieces, len(fracs)), np.tile(fracs, len(pieces)))
    c = body.along(body.centres(configs), np.inf).reshape(len(pieces), len(fracs))
    return {int(k): fracs[[int(np.argmin(row))]] for k, row in zip(pieces, c, strict=True)}


def smooth_with_first(problem, solver, nodes: np.ndarray, opts, quick, had_quick) -> tuple[np.ndarray, dict, object]:
    """:func:`smooth_path` with the first node free, unless that costs the first node its quick approach.

    quick: ``quick(q) -> approach or None``, the approach found without sampling to a first node at
    ``q``; had_quick: ``had_quick() -> bool``, whether the first node of ``nodes`` has one.  When the
    first node moves and its new configuration has no quick approach but its old one had, the nodes
    are smoothed again with the first node kept.  Returns ``(nodes, info, approach)``: the quick
    approach to the new first node, or None (none found, or the first node was kept).
    """
    out, info = smooth_path(problem, solver, nodes, opts, first_free=True)
    if np.array_equal(out[0], nodes[0]):
        return out, info, None
    approach = quick(out[0])
    if approach is None and had_quick():
        out, info = smooth_path(problem, solver, nodes, opts)
        info["first_node_kept"] = True  # its quick approach is kept
    return out, info, approach


class _Path:
    """The QP of one iteration and the merit it lowers, for one problem's nodes."""

    def __init__(self, problem, solver, start, rates: tuple[float, float], watch: dict | None = None):
        nodes, dof = problem.targets.nodes, problem.arm.dof
        self.solver, self.targets, self.start = solver, problem.targets, start
        self.settings, self.node_time, self.box = problem.motion, problem.node_time, problem.arm.joint_limit
        self.first = 1 if start is None else 0  # the first node that moves
        self.nodes, self.dof = nodes, dof
        self.m = (nodes - self.first) * dof
        self.w1 = START * rates[0]
        self.ops = _operators(nodes, dof, start is not None, rates)  # (K', K n): the motion's rows
        moving = self.ops[:, self.first * dof :]
        self.p = (moving.T @ moving).tocsc()
        self.moving = moving.T.tocsr()
        self.limits = (problem.motion.max_velocity, problem.motion.max_acceleration)
        self.rates_capped = False
        """The second round: the executed curve's extreme rates bounded (:func:`smooth_path`)."""
        watch = watch or {}
        pieces = np.repeat(np.arange(nodes - 1), len(FRACTIONS))
        fracs = np.tile(FRACTIONS, max(nodes - 1, 0))
        self.pieces = np.concatenate([pieces, np.repeat(list(watch), [len(v) for v in watch.values()])]).astype(int)
        self.fracs = np.concatenate([fracs, *(np.asarray(v, dtype=float) for v in watch.values())])
        # what each sample's clearance is held over in the merit: the margin, and for the watched points of
        # failed certificates the cushioned margin (the nodes first, then the pieces' points)
        self.aim = np.full(nodes - self.first + len(self.fracs), solver.clear.body.margin)
        self.aim[nodes - self.first + len(fracs) :] += CUSHION

    def _rates(self, q: np.ndarray) -> tuple[np.ndarray, object]:
        """The executed curve's extreme rates as fractions of their limits (signed), and their gradient
        in the moving nodes (:func:`eqplan.motion.path.hermite_rates`)."""
        from ..motion.path import hermite_rates

        values, gradient, order = hermite_rates(q, self.node_time)
        limit = np.where(order == 1, self.limits[0], self.limits[1])
        return values / limit, sp.diags(1.0 / limit) @ gradient[:, self.first * self.dof :]

    def _rate_excess(self, q: np.ndarray) -> float:
        """The rates' total excess over their limits (fractions of them): 0 when no slowing is needed."""
        if not self.rates_capped:
            return 0.0
        return float(np.maximum(np.abs(self._rates(q)[0]) - 1.0, 0.0).sum())

    def _rows(self, q: np.ndarray) -> np.ndarray:
        """The motion's rows at ``q``: the scaled rates and accelerations whose squares are summed."""
        out = self.ops @ q.reshape(-1)
        if self.start is not None:  # the first node's offset from the start
            out[: self.dof] -= self.start * self.w1
        return out

    def _samples(self, q: np.ndarray) -> tuple[np.ndarray, list]:
        """The configurations whose clearance the rows and the merit watch: every moving node, and
        :data:`FRACTIONS` of every piece of the curve that the motion executes between nodes
        (:class:`eqplan.motion.timing.ExecutedCurve`); with, for each, the nodes it moves with and
        their weights (the chord's, to first order)."""
        from ..motion.timing import ExecutedCurve

        curve = ExecutedCurve(q, self.settings, self.node_time, self.box)
        pieces, fracs = self.pieces, self.fracs
        configs = np.vstack([q[self.first :], curve.at(pieces, fracs)]) if len(q) > 1 else q[self.first :]
        weights = [((k, 1.0),) for k in range(self.first, len(q))]
        weights += [((int(i), 1.0 - t), (int(i) + 1, float(t))) for i, t in zip(pieces, fracs, strict=True)]
        return configs, weights

    def _depths(self, q: np.ndarray) -> np.ndarray:
        """How far each sample of :meth:`_samples` is below the margin itself [m] (0: not); a watched point
        of a failed certificate, below the cushioned margin."""
        body = self.solver.clear.body
        c = body.along(body.centres(self._samples(q)[0]), float(self.aim.max()))
        return np.where(np.isfinite(c), np.maximum(self.aim - c, 0.0), 0.0)

    def merit(self, q: np.ndarray) -> tuple[float, bool]:
        """The joint motion plus :data:`PENALTY` times the depths of :meth:`_depths` (the cushion is only
        the rows' aim: the executed curve moves with its nodes nonlinearly, so the samples' clearance
        within the cushion is not what the rows predict), and whether every sample keeps the margin."""
        depths = self._depths(q)
        merit = np.sum(self._rows(q) ** 2) / self.nodes + PENALTY * depths.sum() + RATE_PENALTY * self._rate_excess(q)
        return float(merit), not depths.any()

    def _clearance_rows(self, configs, weights_of):
        """The soft clearance rows of every sample and the hard rows of every moving node (blocks for
        :func:`_stacked`, and their right-hand sides)."""
        solver, f, kk = self.solver, self.first, self.nodes
        hard, hard_h, soft, soft_h = [], [], [], []
        hard_rows = soft_rows = 0  # the rows so far of each
        for i, (config, weights) in enumerate(zip(configs, weights_of, strict=True)):
            gc, hc = solver.clear.rows(config, damper=1.0)
            if i < kk - f:
                gl, hl = solver.linear_rows(config)  # the clearance part from the same linearisation
                if gl is not None:
                    hard.append((hard_rows, i, gl))
                    hard_h.append(hl)
                    hard_rows += len(hl)
            if gc is None:
                continue
            soft.extend((soft_rows, j - f, w * gc) for j, w in weights if j >= f)
            soft_h.append(hc - CUSHION)
            soft_rows += len(hc)
        return hard, hard_h, soft, soft_h

    def _rate_rows(self, q: np.ndarray) -> tuple[object, np.ndarray]:
        """The second round's rows ``G dq - e <= h`` of the rates above :data:`RATE_WATCH` times the aim
        (each on the side of its sign): ``(G (R, moving angles), h (R,))``, none in the first round."""
        if not self.rates_capped:
            return sp.csr_matrix((0, self.m)), np.zeros(0)
        values, gradient = self._rates(q)
        near = np.flatnonzero(np.abs(values) > RATE_WATCH * RATE_AIM)
        sign = np.sign(values[near])
        return sp.diags(sign) @ gradient[near], RATE_AIM - sign * values[near]

    def step(self, q: np.ndarray, step: float, lb, ub):
        """The moves (K - first, 2N) of the moving nodes that the QP asks for, or None."""
        solver, tg, kk, n, m, f = self.solver, self.targets, self.nodes, self.dof, self.m, self.first
        a_rows, b_rows = [], []
        for k in range(f, kk):
            rows, rhs = solver.task_rows(q[k], tg.positions[k], tg.directions[k])
            a_rows.append((len(b_rows) * 5, k - f, rows))
            b_rows.append(rhs)
        # every sample (the moving nodes, then points of the executed curve): its clearance rows over
        # the cushioned margin, the whole gap (the penalty decides), softly; a node's own rows (qp's
        # damped clearance, the relaxed limit) also hard; all samples' clearances linearised at once
        configs, weights_of = self._samples(q)
        with solver.clear.batch(configs):
            hard, hard_h, soft, soft_h = self._clearance_rows(configs, weights_of)
        ns = sum(map(len, soft_h))
        rate_g, rate_h = self._rate_rows(q)
        nr = len(rate_h)
        width = m + ns + nr
        x_lb = np.concatenate([np.maximum(lb - q[f:], -step).reshape(-1), np.zeros(ns + nr)])
        x_ub = np.concatenate([np.minimum(ub - q[f:], step).reshape(-1), np.full(ns + nr, np.inf)])
        p = self.p / self.nodes
        p_mat = sp.block_diag([p, sp.eye(ns + nr) * 1e-9], format="csc") if ns + nr else p
        q_vec = np.concatenate(
            [self.moving @ self._rows(q) / self.nodes, np.full(ns, PENALTY), np.full(nr, RATE_PENALTY)]
        )
        a_mat = _stacked(a_rows, 5 * len(b_rows), n, width).tocsc()
        g_parts = []
        if hard:
            g_parts.append(_stacked(hard, sum(map(len, hard_h)), n, width))
        if ns:
            slack = sp.hstack([sp.csr_matrix((ns, m)), sp.eye(ns), sp.csr_matrix((ns, nr))]).tocsr()
            g_parts.append(_stacked(soft, ns, n, width) - slack)
        if nr:  # sign * (rate + its gradient dq) <= aim + slack
            g_parts.append(sp.hstack([rate_g, sp.csr_matrix((nr, ns)), -sp.eye(nr)]).tocsr())
        g_mat = sp.vstack(g_parts).tocsc() if g_parts else None
        h_vec = np.concatenate(hard_h + soft_h + [rate_h]) if g_parts else None
        problem = qpsolvers.Problem(p_mat, q_vec, g_mat, h_vec, a_mat, np.concatenate(b_rows), x_lb, x_ub)
        # Clarabel warns when it ends short of its tolerances (the merit decides): log, do not warn the user
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            solution = qpsolvers.solve_problem(problem, solver="clarabel")
        for w in caught:
            log.debug("smoothing: %s", w.message)
        x = solution.x if solution.found else None
        if x is None:
            info = solution.extras.get("info")
            log.debug("smoothing: Clarabel: %s", getattr(info, "status", "?"))
        return None if x is None else x[:m].reshape(kk - f, n)


def _operators(nodes: int, dof: int, from_start: bool, rates: tuple[float, float]):
    """The rows (sparse, acting on every node's angles) whose squares make the joint motion: the
    first differences over ``v T`` and the second differences over ``a T^2`` (each node's rate and
    acceleration as fractions of their limits), at rest at both ends; ``from_start``: the first
    node's offset from the start too (the caller subtracts the start)."""
    w1, w2 = rates
    d1 = sp.eye(nodes - 1, nodes, k=1) - sp.eye(nodes - 1, nodes)
    # the second differences of the interior nodes; at rest at both ends: the Hermite curve out of rest at
    # node 0 towards a node 1 passed at the chord's rate accelerates at 4 (q_1 - q_0) / T^2 (and so into
    # the last node); entries row by row, in increasing columns
    inner = np.arange(1, nodes - 1)
    rows, cols = np.repeat(inner, 3), (inner[:, None] + np.arange(-1, 2)).ravel()
    vals = np.tile([1.0, -2.0, 1.0], len(inner))
    if nodes > 1:
        rows = np.concatenate([[0, 0], rows, [nodes - 1, nodes - 1]])
        cols = np.concatenate([[0, 1], cols, [nodes - 2, nodes - 1]])
        vals = np.concatenate([[-REST, REST], vals, [REST, -REST]])
    d2 = sp.csr_matrix((vals, (rows, cols)), shape=(nodes, nodes))
    parts = [w1 * d1, w2 * d2]
    if from_start:
        parts.insert(0, START * w1 * sp.eye(1, nodes))
    return sp.kron(sp.vstack(parts), sp.eye(dof), format="csr")


def _stacked(parts: list, height: int, n: int, width: int):
    """A sparse (height, width) matrix with the blocks ``[(first row, moving node j, block (r, n)), ...]``
    (blocks on the same rows add up)."""
    if not parts:
        return sp.csr_matrix((height, width))
    # every block's entries row by row, their rows and columns from one index over all of them
    sizes = np.array([block.size for _, _, block in parts])
    first = np.repeat(np.cumsum(sizes) - sizes, sizes)  # each entry's block's first entry
    e = np.arange(int(sizes.sum())) - first  # each entry's index in its block
    r0 = np.repeat([r0 for r0, _, _ in parts], sizes)
    k0 = np.repeat([k * n for _, k, _ in parts], sizes)
    values = np.concatenate([block.ravel() for _, _, block in parts])
    return sp.csr_matrix((values, (r0 + e // n, k0 + e % n)), shape=(height, width))


def _moved(solver, q, dq, first: int, targets, bounds, tol):
    """Every node ``k >= first`` of ``q`` moved by ``dq[k - first]`` and converged back onto its target
    with its clearance kept; a node for which that fails is tried with its move halved
    (:data:`NODE_HALVINGS` times), then stays where it was."""
    lb, ub = bounds
    out = q.copy()
    for k in range(first, len(q)):
        p_t, a_t = targets.positions[k], targets.directions[k]
        step = dq[k - first]
        for _ in range(NODE_HALVINGS + 1):
            q_try = solver.inside(q[k] + step, lb, ub)
            if solver.clear.free(q_try):
                q2, ok = solver.converge(q_try, p_t, a_t, bounds, posture=False, max_iter=CONVERGE_STEPS, **tol)[:2]
                if ok and solver.clear.free(q2):
                    out[k] = q2
                    break
            step = 0.5 * step
        else:
            log.debug("smoothing: node %d stays", k)
    return out
