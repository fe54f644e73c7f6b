"""The node solver: Gauss-Newton with QP steps towards one tip target at a time, within the limits.

This is the component that ``qp`` plans every node with, that ``nlp`` polishes
its least-squares answers and seeds with, and that the workspace map reaches
its targets with.  Its parts:

* :class:`Limits`: the feasible set of the active angles (the constraints of
  :func:`eqplan.constraints.node_constraints`), its linearised rows, its
  projection and its exact check;
* :class:`QPBackend`: one QP of a step (DAQP called directly, every other
  back-end through qpsolvers);
* :class:`NodeSolver`: :meth:`~NodeSolver.converge` (damped Gauss-Newton from a
  start, each step a QP: the box and the rate limit as bounds, the relaxed
  limit and the clearance as linearised rows, the exact step near singular
  answers), :meth:`~NodeSolver.search` (the homotopy from the current tip and
  the seeded restarts, within a budget of steps) and :meth:`~NodeSolver.hold`
  (the null-space repair of a node its cables cannot hold);
* :func:`task_rows_of`: the tip task linearised as 5 independent rows.

The options are the ``qp`` planner's (:class:`eqplan.planners.qp.QPOptions`):
the solver reads ``solver``, ``limits``, ``max_rate``, ``damping``,
``max_step``, ``posture_weight``, ``max_iter``, ``pos_tol``, ``dir_tol_deg``,
``scene``, ``search_budget`` and ``restarts``.  The algorithm and its
constants are described in :mod:`eqplan.planners.qp`.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import logging
import math
import warnings
from typing import TYPE_CHECKING

import numpy as np

from ..constraints import Constraint, Kind, by_kind, intersect_bounds, named, node_constraints
from ..kinematics.directions import slerp, tangent_basis
from ..problem import Problem
from .base import tip_model
from .compiled_loop import SceneRows, loop_of

if TYPE_CHECKING:
    from ..constraints.clearance import ClearanceLimit
    from ..constraints.tension import TensionLimit
    from .qp import QPOptions

log = logging.getLogger(__name__)

#: Levenberg-Marquardt damping beyond which a node is given up from this start [m^2/rad^2].
_MAX_DAMPING = 1e6
#: How far below ``damping`` the damping may fall while convergence is only linear.
_SLOW_DAMPING = 1e-6
#: Halvings of a step whose end a constraint refuses (:meth:`eqplan.constraints.Constraint.admits`)
#: before the step is refused.
HALVINGS = 12

#: DAQP's tolerance on a bound's violation [rad] (the compiled loop's ``PRIMAL_TOL``, nodeloop.c).  DAQP's
#: default, 1e-6, lets the unconstrained step through a bound it crosses by less than that; the clip that
#: follows makes the Gauss-Newton step inexact and its convergence linear: from the workspace map's seeds
#: (512 targets of the paper arm) 216 converged directly against 245 in C, and 248 with this tolerance.
DAQP_PRIMAL_TOL = 1e-12

_SOLVER_SETTINGS = {
    # OSQP is a first-order method: ask for an accurate answer (Gauss-Newton needs exact steps).
    "osqp": {"eps_abs": 1e-12, "eps_rel": 1e-12, "max_iter": 20000, "raise_error": False},
}


class Limits:
    """The feasible set of the active angles and its projection; one loop over the constraints' kinds.

    constraints: default :func:`eqplan.constraints.node_constraints` of the options (``limits``,
    ``max_rate``, ``scene``, ``tensions``).  A constraint with :attr:`~eqplan.constraints.Constraint.auxiliary`
    unknowns (the tension limit) is not among the rows of :meth:`inequalities`: its rows join a step
    with their unknowns (:meth:`eqplan.constraints.tension.TensionLimit.augmented`).
    """

    def __init__(self, problem: Problem, opts, constraints: list[Constraint] | None = None):
        self.dof = problem.arm.dof
        self._group(node_constraints(problem, opts) if constraints is None else list(constraints))

    def replacing(self, new: Constraint) -> Limits:
        """These limits with ``new`` in place of the constraint of its name (e.g. the clearance with
        another margin)."""
        out = copy.copy(self)
        out._group([new if c.name == new.name else c for c in self.constraints])
        return out

    def _group(self, constraints: list[Constraint]) -> None:
        self.constraints = constraints
        kinds = by_kind([c for c in self.constraints if not c.auxiliary])
        self.bounds_of, self.coupled = kinds[Kind.BOUND], kinds[Kind.COUPLED_BOUND]
        self.rows_of, self.coupled_rows = kinds[Kind.ROW], kinds[Kind.COUPLED_ROW]
        self.projections = [c.project for c in self.constraints if c.project is not None]
        # checked exactly at a step's end: the constraints held only to first order by their rows
        self.checked = [c for c in self.constraints if c.checked]
        self.lb, self.ub = self.node_bounds(None)

    @property
    def couples(self) -> bool:
        """Some constraint couples each node to the previous one."""
        return bool(self.coupled or self.coupled_rows)

    @property
    def box_only(self) -> bool:
        """Only bounds on the angles of a node, besides the local rows (the clearance, no projection): a
        clip is the projection."""
        return not (any(not c.local for c in self.rows_of) or self.coupled_rows)

    def named(self, name: str) -> Constraint | None:
        """The constraint called ``name``, or None."""
        return named(self.constraints, name)

    def node_bounds(self, q_prev) -> tuple[np.ndarray, np.ndarray]:
        """Bounds on a node's angles: every bound, and the coupled ones from the previous node ``q_prev``."""
        return intersect_bounds(self.bounds_of + (self.coupled if q_prev is not None else []), self.dof, q_prev)

    def project(self, q: np.ndarray) -> np.ndarray:
        """Onto the bounds, then onto each row constraint by its projection (so that the iterate holds it
        to the last bit)."""
        q = np.minimum(np.maximum(q, self.lb), self.ub)  # np.clip, without its dispatch (a few us)
        for project in self.projections:
            q = project(q)
        return q

    def inequalities(self, q: np.ndarray, q_prev=None):
        """(G, h) of the constraints that are not bounds, linearised at ``q`` (``G dq <= h``; the coupled
        ones only with the previous node ``q_prev``), or (None, None) when there are no rows."""
        rows = [c.rows(q) for c in self.rows_of] + [c.rows(q, q_prev) for c in self.coupled_rows if q_prev is not None]
        rows = [r for r in rows if len(r[1])]
        if not rows:
            return None, None
        if len(rows) == 1:
            return rows[0]
        return np.vstack([g for g, _ in rows]), np.concatenate([h for _, h in rows])

    def admits(self, q: np.ndarray, held: bool = True) -> bool:
        """Whether ``q`` holds every constraint that is checked exactly (the clearance; with ``held``, the
        constraints with auxiliary unknowns too: a step from a configuration that holds them keeps them)."""
        return all(c.admits(q) for c in self.checked if held or not c.auxiliary)


class QPBackend:
    """One QP ``min 1/2 x'Hx + g'x  s.t.  lb <= x <= ub, G x <= h, A x = b``; None when no answer.

    DAQP is called directly (bounds and rows in its own form, no conversions);
    every other back-end through qpsolvers.  Only the back-ends' own failures
    (an exit flag, ``qpsolvers.SolverError``) become None; anything else is a
    bug and raises.
    """

    def __init__(self, solver: str, dof: int):
        self.solver = solver
        self.direct = solver == "daqp"
        self.settings = _SOLVER_SETTINGS.get(solver, {})
        self.sparse = False  # DAQP's matrices are dense
        self.solves = 0
        if not self.direct:  # qpsolvers and scipy only here (0.3 s of a plan's start): DAQP needs neither
            import qpsolvers

            self.sparse = solver in qpsolvers.sparse_solvers and solver not in qpsolvers.dense_solvers
        else:
            import daqp

            self._daqp = functools.partial(daqp.solve, primal_tol=DAQP_PRIMAL_TOL)
            self._no_rows = np.zeros((0, dof))
            self._box_sense = np.zeros(dof, dtype=np.intc)

    def __call__(self, h, g, lb, ub, G=None, hh=None, A=None, b=None):
        self.solves += 1
        if self.direct:
            return self._solve_daqp(h, g, lb, ub, G, hh, A, b)
        return self._solve_qpsolvers(h, g, lb, ub, G, hh, A, b)

    def _solve_daqp(self, h, g, lb, ub, G, hh, A, b):
        if G is None and A is None:
            x, _, flag, _ = self._daqp(h, g, self._no_rows, ub, lb, self._box_sense)
            return x if flag > 0 else None
        rows = [m for m in (G, A) if m is not None]
        upper = [ub] + [v for v in (hh, b) if v is not None]
        n_in = 0 if G is None else len(G)
        n_eq = 0 if A is None else len(A)
        blower = np.concatenate([lb, np.full(n_in + n_eq, -1e30)])
        bupper = np.concatenate(upper)
        sense = np.zeros(len(bupper), dtype=np.intc)
        if n_eq:
            sense[len(lb) + n_in :] = 5  # equality rows
        x, _, flag, _ = self._daqp(h, g, np.vstack(rows), bupper, blower, sense)
        return x if flag > 0 else None

    def _solve_qpsolvers(self, h, g, lb, ub, G, hh, A, b):
        import qpsolvers
        from scipy import sparse

        if self.sparse:
            h = sparse.csc_matrix(h)
            G = None if G is None else sparse.csc_matrix(G)
            A = None if A is None else sparse.csc_matrix(A)
        # OSQP warns when it ends inaccurate: the caller handles that; log, do not warn the user
        quiet = warnings.catch_warnings(record=True) if self.sparse else contextlib.nullcontext([])
        try:
            with quiet as caught:
                if self.sparse:
                    warnings.simplefilter("always")
                x = qpsolvers.solve_qp(h, g, G=G, h=hh, A=A, b=b, lb=lb, ub=ub, solver=self.solver, **self.settings)
            for w in caught:
                log.debug("QP solver %s: %s", self.solver, w.message)
            return x
        except qpsolvers.SolverError as exc:  # the back-end's own failure: no step
            log.debug("QP solver %s raised %s", self.solver, exc)
            return None


class NodeSolver:
    """Gauss-Newton with QP steps towards one target at a time."""

    def __init__(self, problem: Problem, opts: QPOptions, tension: TensionLimit | None = None):
        """tension: the tension limit to keep (at the margin the plan chooses), in place of the options'
        one; None: none (a node solver keeps the tension limit only when given one)."""
        self.problem, self.opts = problem, opts
        self.model = tip_model(problem.arm)
        constraints = [c for c in node_constraints(problem, opts) if c.name != "tension"]
        self.limits = Limits(problem, opts, constraints + ([] if tension is None else [tension]))
        self.box_only = self.limits.box_only
        self.dir_tol = math.radians(opts.dir_tol_deg)
        self.clear: ClearanceLimit | None = self.limits.named("clearance")
        """The clearance constraint, with a scene (the planners' algorithms read its pairs)."""
        self.tension: TensionLimit | None = tension
        self.compiled = None
        """The compiled loop (:mod:`.compiled_loop`) that :meth:`converge` hands its iterations to, when
        no node has rows besides its bounds (set by the plan)."""
        self.compiled_solves = np.zeros(1, dtype=np.intc)
        """Box QPs solved in compiled code."""
        self.compiled_search = True
        """With the compiled loop, :meth:`search` runs in one C call (``False``: the same search driven from
        Python, one compiled converge at a time; for the tests that compare the two)."""
        self.scene_loop = self._scene_loop(problem, opts)
        """The compiled loop that runs :meth:`converge` and :meth:`search` with the scene's clearance (its
        rows and checks from the compiled clearance), when the clearance is the only row constraint and
        the clip the only projection (no tension, rate limit or relaxed limit), else None."""
        self._scene_rows = None

    @functools.cached_property
    def qp(self) -> QPBackend:
        """The QP back-end of the steps taken in Python (made on first use: the compiled loop needs none)."""
        return QPBackend(self.opts.solver, self.problem.arm.dof)

    @functools.cached_property
    def eye(self) -> np.ndarray:
        """The identity of the angles (the Python loop's steps; made on first use)."""
        return np.eye(self.problem.arm.dof)

    def box_loop(self):
        """The compiled node loop (:mod:`.compiled_loop`) when a node has no rows besides its bounds (no scene,
        tension limit, rate limit or posture pull; DAQP), else None: what a caller that plans node by node
        sets :attr:`compiled` to, so that :meth:`converge` and :meth:`search` run in C."""
        opts, limits = self.opts, self.limits
        plain = (
            opts.compiled_loop
            and opts.solver == "daqp"
            and self.box_only
            and self.clear is None
            and self.tension is None
            and not limits.couples
            and opts.posture_weight == 0
        )
        if not plain:
            return None
        return loop_of(self.problem.arm)

    def _scene_loop(self, problem, opts):
        limits = self.limits
        plain = (
            self.clear is not None
            and opts.compiled_loop
            and opts.solver == "daqp"
            and self.tension is None
            and not limits.couples
            and not limits.projections
            and [c.name for c in limits.rows_of] == ["clearance"]
            and [c.name for c in limits.checked] == ["clearance"]
            and self.clear.body.compiled is not None
        )
        if not plain:
            return None
        return loop_of(problem.arm)

    def _scene(self):
        """The :class:`.compiled_loop.SceneRows` of the solver's clearance (at its margin) for
        :attr:`scene_loop`, or None."""
        if self.scene_loop is None or self.clear is None:
            return None
        rows = self._scene_rows
        if rows is None or rows.clear is not self.clear:
            rows = self._scene_rows = SceneRows(self.clear)
        return rows

    def with_clearance(self, clear: ClearanceLimit) -> NodeSolver:
        """A shallow copy of this solver that keeps ``clear`` (the scene's clearance at another margin)."""
        out = copy.copy(self)
        out.clear, out.limits = clear, self.limits.replacing(clear)
        return out

    def linear_rows(self, q, prev=None):
        """``(G, h)``, ``G dq <= h``: the rows of the constraints that are not bounds, linearised at ``q``
        (the relaxed limit, the coupled rows from the previous node ``prev``, the clearance), or
        ``(None, None)``."""
        return self.limits.inequalities(q, prev)

    @property
    def qp_solves(self) -> int:
        qp = self.__dict__.get("qp")  # not made by asking
        return (0 if qp is None else qp.solves) + int(self.compiled_solves[0])

    def converge(self, q, p_t, a_t, bounds, *, pos_tol, dir_tol, posture, max_iter, hold=False, prev=None):
        """Iterate from ``q`` towards ``(p_t, a_t)``.

        bounds: (lb, ub) on q for this node (box and rate limits); hold: from a configuration that the
        cables hold, keep every iterate held (the tension limit's linearised rows and exact checks);
        prev: the previous node, for coupled rows (None: the first node, which has none).
        Returns ``(q, converged, iterations, pos_err, dir_err)``.
        """
        lb, ub = bounds
        opts = self.opts
        if not hold and not (posture and opts.posture_weight > 0):
            kw = dict(pos_tol=pos_tol, dir_tol=dir_tol, max_iter=max_iter, opts=opts, limits=LOOP_LIMITS)
            if self.compiled is not None:
                return self.compiled.converge(q, p_t, a_t, lb, ub, solves=self.compiled_solves, **kw)
            scene = self._scene()
            if scene is not None:
                return self.scene_loop.converge(q, p_t, a_t, lb, ub, solves=self.compiled_solves, scene=scene, **kw)
        floor = opts.damping
        lam = floor
        s = self.model(q, p_t, a_t)
        it = 0
        slow = False  # the last accepted step reduced the cost by less than a factor 4
        # from a configuration its cables hold, every step keeps it held: the equilibrium enters the
        # step's QP linearised (tensions as extra unknowns) and each new configuration is checked exactly
        held = hold and self.tension is not None and self.tension.holdable(q)
        while it < max_iter:
            if s.pos_err <= pos_tol and s.dir_err <= dir_tol:
                return q, True, it, s.pos_err, s.dir_err
            it += 1
            dlb = np.maximum(lb - q, -opts.max_step)
            dub = np.minimum(ub - q, opts.max_step)
            gin, hin = self.linear_rows(q, prev)
            solve = self.qp if not held else self.tension.augmented(self.qp, q)
            dq = None
            first = posture and it == 1 and opts.posture_weight > 0
            if first:
                a_eq, b_eq = task_rows_of(s, a_t)
                dq = solve(self.eye, opts.posture_weight * q, dlb, dub, gin, hin, a_eq, b_eq)
            if slow and gin is None and not held:
                # near a singular answer DAQP's steps lose accuracy (H's condition ~ |J|^2 / lambda):
                # the exact unconstrained step, where it keeps the bounds
                try:
                    dq = np.linalg.solve(s.jtj + lam * self.eye, -s.jtr)
                except np.linalg.LinAlgError:  # singular to round-off: the QP, better damped
                    dq = None
                if dq is not None and not (np.all(dq >= dlb) and np.all(dq <= dub)):
                    dq = None
            while dq is None and lam <= _MAX_DAMPING:
                dq = solve(s.jtj + lam * self.eye, s.jtr, dlb, dub, gin, hin)
                if dq is None:  # the back-end gave up (OSQP near singular poses): better conditioned
                    lam *= 10
            if dq is None:
                return q, False, it, s.pos_err, s.dir_err
            # back inside the node's bounds (box and rate limits) to the last bit: QP solvers meet
            # their bounds only to their own tolerance (DAQP: 1e-6)
            q_new = self.inside(q + dq, lb, ub)
            if not self.keeps(q_new, held):
                # the rows are first order: shorten a step whose exact clearance falls below the margin
                # (or whose cables no longer hold it)
                for _ in range(HALVINGS):
                    dq = 0.5 * dq
                    q_new = self.inside(q + dq, lb, ub)
                    if self.keeps(q_new, held):
                        break
                else:
                    lam = max(lam, floor) * 10  # refused: a smaller, better-damped step next
                    if lam > _MAX_DAMPING:
                        return q, False, it, s.pos_err, s.dir_err
                    continue
            s_new = self.model(q_new, p_t, a_t)
            if s_new.cost <= s.cost or first:
                step = float(np.abs(q_new - q).max())
                slow = s_new.cost > 0.25 * s.cost  # linear convergence: a singular answer
                q, s = q_new, s_new
                lam = max(lam / 10, floor * _SLOW_DAMPING if slow else floor)
                if step < 1e-15 and not (s.pos_err <= pos_tol and s.dir_err <= dir_tol):
                    return q, False, it, s.pos_err, s.dir_err  # stalled: a local minimum (on the limits)
            else:
                lam = max(lam, floor) * 10
                if lam > _MAX_DAMPING:
                    return q, False, it, s.pos_err, s.dir_err
        ok = s.pos_err <= pos_tol and s.dir_err <= dir_tol
        return q, ok, it, s.pos_err, s.dir_err

    def task_rows(self, q, p_t, a_t) -> tuple[np.ndarray, np.ndarray]:
        """The tip task at ``q`` linearised as 5 independent rows ``rows dq = rhs`` (see :func:`_task_rows`)."""
        return task_rows_of(self.model(q, p_t, a_t), a_t)

    def inside(self, q, lb, ub) -> np.ndarray:
        """``q`` clipped to the node's bounds and, with the relaxed limit, projected onto it."""
        q = np.clip(q, lb, ub)
        return q if self.box_only else self.limits.project(q)

    def keeps(self, q, held: bool) -> bool:
        """Whether ``q`` keeps the constraints checked exactly (the clearance) and, from a held
        configuration (``held``), is held too."""
        return self.limits.admits(q, held)

    def hold(self, q, p_t, a_t, bounds) -> tuple[np.ndarray, bool]:
        """A converged node that its cables cannot hold moved, within the task's null space, until they
        can (:meth:`eqplan.constraints.tension.TensionLimit.repair_step`), each step followed by
        Gauss-Newton back onto the task and halved while that fails.  Returns ``(q, holdable)``."""
        tension = self.tension
        held = tension.holdable(q)
        for _ in range(HOLD_STEPS):
            if held:
                return q, True
            rows, rhs = task_rows_of(self.model(q, p_t, a_t), a_t)
            lb, ub = bounds
            dlb, dub = np.maximum(lb - q, -self.opts.max_step), np.minimum(ub - q, self.opts.max_step)
            gin, hin = self.linear_rows(q)
            dq = tension.repair_step(self.qp, q, rows, rhs, dlb, dub, gin, hin)
            q2 = None if dq is None else self._back_on_task(q, dq, p_t, a_t, bounds)
            if q2 is None:
                return q, False
            q = q2
            held = tension.holdable(q)
        return q, held

    def _back_on_task(self, q, dq, p_t, a_t, bounds):
        """``q + dq`` brought back onto the task by Gauss-Newton, ``dq`` halved while that fails (or the
        clearance breaks); None when no halving works."""
        lb, ub = bounds
        tol = dict(pos_tol=self.opts.pos_tol * 0.5, dir_tol=self.dir_tol * 0.5)
        for _ in range(HALVINGS):
            q_try = self.inside(q + dq, lb, ub)
            if self.limits.admits(q_try, held=False):
                q2, ok = self.converge(q_try, p_t, a_t, bounds, posture=False, max_iter=self.opts.max_iter, **tol)[:2]
                if ok:
                    return q2
            dq = 0.5 * dq
        return None

    def search(self, q, p_t, a_t, bounds, rng, direct=None, opts=None, prev=None):
        """Reach one target from ``q`` by any strategy.  Returns (q, ok, iterations, pos_err, dir_err).

        direct: the failed ``(q, pos_err, dir_err)`` of a plain iteration from ``q``
        that the caller already ran, so that it is not run again.  The search
        spends at most ``opts.search_budget`` Gauss-Newton steps (``opts``: the
        solver's own options by default; the search's fields may differ).
        """
        solver = self
        opts = opts or self.opts
        budget = opts.search_budget
        total = 0
        length = solver.problem.arm.length
        tol = dict(pos_tol=opts.pos_tol * 0.5, dir_tol=solver.dir_tol * 0.5)
        scene = None if self.compiled is not None else self._scene()
        if (self.compiled is not None or scene is not None) and self.compiled_search:
            # every converge below would be compiled: all in C
            loop = self.compiled if scene is None else self.scene_loop
            kw = dict(max_iter=opts.max_iter, budget=budget, restarts=opts.restarts, length=length, **tol)
            kw.update(scene=scene, restart_draws=RESTART_DRAWS)
            lb, ub = bounds
            return loop.search(
                q, p_t, a_t, lb, ub, rng, direct, opts=self.opts, limits=LOOP_LIMITS, solves=self.compiled_solves, **kw
            )

        def run(q0, pt, at, iters, **tols):
            nonlocal total
            iters = max(0, min(iters, budget - total))
            out = solver.converge(q0, pt, at, bounds, posture=False, max_iter=iters, prev=prev, **tols)
            total += out[2]
            return out

        if direct is None:
            q1, ok, it, ep, ed = run(q, p_t, a_t, opts.max_iter, **tol)
            if ok:
                return q1, True, total, ep, ed
        else:
            q1, ep, ed = direct
        best = (ep + ed * length, q1, ep, ed)
        # homotopy from the current tip pose
        s0 = solver.model(q, p_t, a_t)
        p0, a0 = s0.p.copy(), s0.a.copy()
        s, ds, qh = 0.0, 0.25, q
        loose = dict(pos_tol=1e-6, dir_tol=1e-6)
        while s < 1.0 and ds > 1e-3 and total < budget:
            s_try = min(1.0, s + ds)
            pt = p0 + s_try * (p_t - p0)
            at = slerp(a0, a_t, s_try)
            q2, ok2, _, _, _ = run(qh, pt, at, opts.max_iter, **loose)
            if ok2:
                s, qh = s_try, q2
                ds = min(ds * 2, 0.5)
            else:
                ds /= 2
        if s >= 1.0:
            q1, ok, it, ep, ed = run(qh, p_t, a_t, opts.max_iter, **tol)
            if ok:
                return q1, True, total, ep, ed
            best = min(best, (ep + ed * length, q1, ep, ed), key=lambda b: b[0])
        # seeded restarts
        lb, ub = bounds
        for _ in range(opts.restarts):
            if total >= budget:
                break
            q0 = solver.limits.project(rng.uniform(lb, ub))
            if solver.clear is not None:  # restarts from collision-free configurations only
                for _ in range(RESTART_DRAWS):
                    if solver.clear.free(q0):
                        break
                    q0 = solver.limits.project(rng.uniform(lb, ub))
                else:
                    continue
            q1, ok, it, ep, ed = run(q0, p_t, a_t, 3 * opts.max_iter, **tol)
            if ok:
                return q1, True, total, ep, ed
            best = min(best, (ep + ed * length, q1, ep, ed), key=lambda b: b[0])
        return best[1], False, total, best[2], best[3]


#: Repair steps of one node towards a holdable configuration before it is given up.
HOLD_STEPS = 25


def task_rows_of(s, a_t) -> tuple[np.ndarray, np.ndarray]:
    """The tip task linearised as 5 independent rows ``rows dq = rhs``: the position, and the direction
    error in the plane perpendicular to ``a_t``."""
    basis = tangent_basis(a_t)
    return np.vstack([s.jac[:3], basis @ s.jac[3:]]), -np.concatenate([s.r[:3], basis @ s.r[3:]])


#: Random draws for one collision-free restart before that restart is skipped.
RESTART_DRAWS = 50

#: The damping limits of :meth:`NodeSolver.converge`, for the compiled loop.
LOOP_LIMITS = {"max_damping": _MAX_DAMPING, "slow_damping": _SLOW_DAMPING}
