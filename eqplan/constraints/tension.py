"""The tension limit (ARM.md section 10): every planned configuration can be held by its cables.

A configuration ``q`` is *holdable* when some tensions ``t`` with
``min_tension <= t <= cap`` hold it at rest: ``A(q) t = b(q)``, ``A = J_L^T``,
``b = -dV/dq`` (:mod:`eqplan.statics`).  The planners keep nodes holdable
within ``cap = (1 - margin) max_tension``, so that the motion between two
nodes stays within ``max_tension`` itself; where the sampled lines between
the nodes still break it (:meth:`TensionLimit.lines_held`) they plan again
with the next of :data:`MARGINS`.  The tensions are auxiliary unknowns of
the constraint (its :attr:`~eqplan.constraints.Constraint.auxiliary` unknowns),
not functions of ``q``:

* ``nlp`` makes them decision variables of its program, one set per node,
  with ``A(q_k) t_k - b(q_k) = 0`` as constraints and ``[min_tension, cap]``
  as their bounds (:meth:`TensionLimit.symbolic`, :meth:`TensionLimit.bounds`);
* ``qp`` linearises ``A(q) t - b(q) = 0`` in ``(q, t)`` around the current
  configuration and its distribution ``t0``.  In a Gauss-Newton step from a
  held configuration the tension change ``dt`` joins the step's unknowns, so
  that every step keeps the configuration held to first order
  (:meth:`TensionLimit.augmented`); a node that cannot be reached that way
  is repaired with the least joint change that keeps the tip task to first
  order (:meth:`TensionLimit.repair_step`), where a heavily weighted slack
  on the equilibrium keeps the QP feasible far from held configurations.
  Every configuration it accepts is checked exactly (:meth:`TensionLimit.holdable`).

Its violation (for :func:`eqplan.solve` and ``summary.json``'s
``constraint_violations``) is each node's excess [N] over ``max_tension``
of the least-norm distribution that holds it with no upper bound: 0 at a
node held within ``[min_tension, max_tension]``, ``inf`` at one that no
tensions >= ``min_tension`` hold (``null`` in JSON).  A plan that breaks it
is ``tension_infeasible``.
"""

from __future__ import annotations

import logging

import numpy as np

from ..errors import InputError
from ..statics import StaticsModel, statics_model
from . import Constraint, Kind, builder

log = logging.getLogger(__name__)

#: Nodes are planned within this fraction below ``max_tension`` (room for the motion between nodes) ...
MARGIN = 0.01
#: ... and again with these, in turn, while the lines between the planned nodes break ``max_tension``.
MARGINS = (0.01, 0.03, 0.08, 0.2)
#: Samples per line between consecutive nodes (and on the line from the start) in :meth:`TensionLimit.lines_held`.
LINE_SAMPLES = 8
#: Weight of the equilibrium slack against the joint change in the repair QP (both scaled, see below).
SLACK_WEIGHT = 1e3
#: Weight of the (scaled) tension change: small, it only makes the QP strictly convex (1e-6 with the
#: slack at 1e4 was measured too ill-conditioned for DAQP: no answer).
TENSION_WEIGHT = 1e-3
#: Weight of the (scaled) tension change in a Gauss-Newton step, relative to the step's mean curvature.
STEP_TENSION_WEIGHT = 1e-9
#: The repair aims this fraction of the band ``[min_tension, cap]`` inside it: a linear step that only
#: reaches the band's edge is at the mercy of round-off and of the QP solver's tolerance (DAQP: 1e-6).
AIM = 0.02


class TensionLimit(Constraint):
    """The tension limit of a problem with masses, cables and ``max_tension``: a row constraint
    ``A(q) t - b(q) = 0`` with the tensions ``t`` as :attr:`auxiliary` unknowns in ``[min_tension, cap]``."""

    def __init__(self, problem, margin: float = MARGIN):
        model = statics_model(problem)
        if model is None or problem.cables.max_tension is None:
            raise InputError("the tension limit needs masses, [cables] and max_tension")
        self.model: StaticsModel = model
        self.min_tension = float(problem.cables.min_tension)
        self.max_tension = float(problem.cables.max_tension)
        self.margin = margin
        self.cap = self.max_tension * (1 - margin)
        self.auxiliary = model.count
        self.checks = 0
        dof = problem.arm.dof
        zero = np.zeros(dof)
        # the structure of a program built with it: the cable layout and the masses (the bounds are the solve's)
        key = (model.cables.without_tensions, model.masses)
        super().__init__(
            "tension", Kind.ROW, self._expression, zero, zero, dof, self._measure, "N", key, status="tension_infeasible"
        )

    @property
    def count(self) -> int:
        """The tensions of one node (N m): the :attr:`auxiliary` unknowns."""
        return self.auxiliary

    def _expression(self, q, q_prev):
        raise InputError("the tension limit's rows hold with its tensions: use TensionLimit.equilibrium(q, t)")

    def _measure(self, active, _start) -> np.ndarray:
        q = active.reshape(len(active), -1)
        held = self.model.distribute(q).feasible
        out = np.zeros(len(q))
        if not held.all():
            free = self.model.distribute(q[~held], upper=np.inf)
            need = np.where(free.feasible, free.tensions.max(axis=1, initial=0.0) - self.max_tension, np.inf)
            out[~held] = np.maximum(need, 0.0)
        return out

    def admits(self, q) -> bool:
        """Whether ``q`` can be held within ``[min_tension, cap]`` (:meth:`holdable`)."""
        return self.holdable(q)

    @classmethod
    def of(cls, problem, margin: float = MARGIN) -> TensionLimit | None:
        """The problem's tension limit, or None when it has none (no masses, cables or ``max_tension``)."""
        if statics_model(problem) is None or problem.cables.max_tension is None:
            return None
        return cls(problem, margin)

    def lines_held(self, start, nodes) -> int | None:
        """Whether the straight lines from the flat start (2N) through the nodes (K, 2N) can be held
        within ``max_tension`` itself, sampled :data:`LINE_SAMPLES` times each: the first line that
        cannot (0: from the start to node 0, k: from node k - 1 to node k), or None."""
        way = np.vstack([np.asarray(start, dtype=float).reshape(1, -1), np.asarray(nodes).reshape(len(nodes), -1)])
        s = np.arange(1, LINE_SAMPLES + 1) / LINE_SAMPLES
        q = (way[:-1, None, :] + s[None, :, None] * (way[1:] - way[:-1])[:, None, :]).reshape(-1, way.shape[1])
        held = self.model.distribute(q).feasible.reshape(len(way) - 1, LINE_SAMPLES).all(axis=1)
        return None if held.all() else int(np.flatnonzero(~held)[0])

    # ------------------------------------------------------------------ exact
    def solve(self, q):
        """``(t, lambda, holdable)`` of one flat configuration within ``[min_tension, cap]``
        (:meth:`eqplan.statics.StaticsModel.solve_one`)."""
        self.checks += 1
        return self.model.solve_one(q, upper=self.cap)

    def holdable(self, q) -> bool:
        """Whether one flat configuration ``q`` [rad] can be held within ``[min_tension, cap]``."""
        return self.solve(q)[2]

    def distributions(self, q_many) -> np.ndarray:
        """(S, N m) tensions of many flat configurations within the planning bounds (least-error where
        none holds)."""
        return self.model.distribute(q_many, upper=self.cap).tensions

    # ------------------------------------------------------------------ nlp
    def equilibrium(self, q, t):
        """``A(q) t - b(q)`` (2N): equal to 0 at an equilibrium.  ``q``, ``t``: CasADi symbols."""
        return self.model.equilibrium_function(q, t)[0]

    def tension_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) bounds of one node's tensions [N]."""
        return np.full(self.count, self.min_tension), np.full(self.count, self.cap)

    # ------------------------------------------------------------------ qp
    def augmented(self, qp, q):
        """A QP back-end with the same call as ``qp`` (on ``dq``) that adds the tension change ``dt`` as
        unknowns and the equilibrium linearised at ``q`` and its distribution ``t0``,
        ``d(A t - b)/dq dq + A dt = -(A t0 - b)``, with ``t0 + dt`` in ``[min_tension, cap]``: every step
        it returns keeps the configuration holdable to first order.  Its answer is ``dq`` only."""
        n, m = self.dof, self.count
        t0 = self.solve(q)[0]
        res, jac, a = self.model.equilibrium(q, t0)
        # dt = big_t u, with big_t [N/rad] the tension change that a unit joint change calls for, so
        # that u is of the size of dq: its weight in the objective then damps the step no more than
        # the step's own damping does (a heavier weight was measured to make Gauss-Newton linear)
        big_t = max(float(np.abs(jac).max() / max(np.abs(a).max(), 1e-300)), 1e-9)
        # the band aimed at: below the cap by AIM (t0 always inside); down to min_tension itself, where
        # the least-norm distribution puts many cables
        ulo = (self.min_tension - t0) / big_t
        uhi = (np.maximum(t0, self.cap - AIM * (self.cap - self.min_tension)) - t0) / big_t
        eq_rows = np.hstack([jac, a * big_t])

        def solve(h, g, lb, ub, G=None, hh=None, A=None, b=None):
            hx = np.zeros((n + m, n + m))
            hx[:n, :n] = h
            hx[n:, n:] = STEP_TENSION_WEIGHT * np.trace(h) / n * np.eye(m)
            gx = np.concatenate([g, np.zeros(m)])
            rows = None if G is None else np.hstack([G, np.zeros((len(G), m))])
            eq = eq_rows if A is None else np.vstack([np.hstack([A, np.zeros((len(A), m))]), eq_rows])
            rhs = -res if b is None else np.concatenate([b, -res])
            x = qp(hx, gx, np.concatenate([lb, ulo]), np.concatenate([ub, uhi]), rows, hh, eq, rhs)
            return None if x is None else x[:n]

        return solve

    def repair_step(self, qp, q, task_rows, task_rhs, dlb, dub, gin=None, hin=None):
        """The least joint change ``dq`` towards a holdable configuration that keeps the task to first
        order, or None when the QP has no answer.

        qp: a :class:`eqplan.planners.node_solver.QPBackend`; task_rows (5, 2N) and task_rhs (5,): the
        linearised task ``task_rows dq = task_rhs``; dlb, dub: bounds on ``dq``; gin, hin: other
        linearised rows ``gin dq <= hin`` (the clearance).

        Unknowns, scaled to unit size: ``dq`` [rad]; ``u = dt / T`` with ``T`` the cap [N];
        ``w = s / S``, the equilibrium slack relative to ``S = |b|`` [N m].
        """
        n, m = self.dof, self.count
        t0 = self.solve(q)[0]
        res, jac, a = self.model.equilibrium(q, t0)
        big_t = max(self.cap, 1e-9)
        big_s = max(float(np.abs(a @ t0 - res).max() + np.abs(a).max() * np.abs(t0).max()), 1e-12)  # |b| + |A||t|
        size = n + m + n
        h = np.zeros((size, size))
        h[:n, :n] = np.eye(n)
        h[n : n + m, n : n + m] = TENSION_WEIGHT * np.eye(m)
        h[n + m :, n + m :] = SLACK_WEIGHT * np.eye(n)
        g = np.zeros(size)
        inset = AIM * (self.cap - self.min_tension)
        lb = np.concatenate([dlb, (self.min_tension + inset - t0) / big_t, np.full(n, -1e20)])
        ub = np.concatenate([dub, (self.cap - inset - t0) / big_t, np.full(n, 1e20)])
        eq = np.zeros((len(task_rhs) + n, size))
        eq[: len(task_rhs), :n] = task_rows
        eq[len(task_rhs) :, :n] = jac
        eq[len(task_rhs) :, n : n + m] = a * big_t
        eq[len(task_rhs) :, n + m :] = -big_s * np.eye(n)
        rhs = np.concatenate([task_rhs, -res])
        rows = None if gin is None else np.hstack([gin, np.zeros((len(gin), m + n))])
        x = qp(h, g, lb, ub, rows, hin, eq, rhs)
        return None if x is None else x[:n]


def plan_within_margins(problem, plan_once, name: str):
    """``plan_once(limit)`` with the tension limit of each of :data:`MARGINS` in turn, until the plan is
    not ``ok`` or the lines between its nodes can be held (:meth:`TensionLimit.lines_held`); the last
    plan, with ``info["tension_margin"]``.  ``name``: the planner's, for the log."""
    from ..planners.base import Status

    for margin in MARGINS:
        limit = TensionLimit.of(problem, margin)
        plan = plan_once(limit)
        line = limit.lines_held(problem.start, plan.active) if plan.status is Status.OK else None
        plan.info["tension_margin"] = margin
        if line is None:
            break
        log.info(
            "%s: line %d breaks max_tension with nodes %.0f %% below it: again, further below", name, line, 100 * margin
        )
    return plan


@builder
def of(problem, opts) -> TensionLimit | None:
    """The tension limit, at the first of :data:`MARGINS`, when the options keep it (``tensions``) and the
    problem has one."""
    return TensionLimit.of(problem) if getattr(opts, "tensions", False) else None
