"""Constraints of one node, each written once: ``lower <= g(q, q_prev) <= upper``.

``q`` is a node's flat active angles ``(pitch_1, yaw_1, ...)`` [rad] and
``q_prev`` the previous node's (for constraints that couple consecutive
nodes).  Each constraint is one module that builds a :class:`Constraint`
from a planner's options (its ``of(problem, opts)``, listed in
:data:`BUILDERS`).  A constraint has a name and a :class:`Kind`:

* ``BOUND``: ``g = q``, bounds on the node's angles (the box);
* ``ROW``: rows ``g(q)`` of one node (the paper's relaxed limit);
* ``COUPLED_BOUND``: ``g = q - q_prev``, bounds on the angles that move with
  the previous node (the rate limit);
* ``COUPLED_ROW``: rows ``g(q, q_prev)``.

The planners use it as it is, each with one loop over the kinds:

* ``qp`` intersects the bounds (a coupled bound shifted by the previous
  node) into bounds on each step, and linearises rows at each Gauss-Newton
  step into rows of the step's QP, ``lower - g <= (dg/dq) dq <= upper - g``
  (:meth:`Constraint.rows`); a constraint's optional :attr:`Constraint.project`
  brings an iterate back onto it exactly;
* ``nlp`` puts bounds on its variables and every row (a coupled one from the
  second node on) into the NLP; its cache key is the constraints' keys.

:meth:`Constraint.violation` measures a trajectory against the constraint in
numpy, for :func:`eqplan.solve`'s check and the summary; a plan that breaks a
constraint gets the constraint's :attr:`Constraint.status` (``failed``, or
``collision`` for the clearance, ``tension_infeasible`` for the tension
limit).  Two properties extend the interface for the constraints whose rows
are not one fixed expression:

* :attr:`Constraint.local`: the rows are those of the pairs near contact at
  the configuration they are linearised at (the clearance): ``qp`` asks
  :meth:`Constraint.rows` at each step as for any row; ``nlp`` takes the
  expressions of the pairs it selects at its guess (the constraint's own
  methods, see :mod:`.clearance`);
* :attr:`Constraint.auxiliary`: the rows hold with unknowns of their own
  besides the angles (the tension limit's tensions): ``qp`` adds them to the
  step's QP from a configuration that holds the constraint, ``nlp`` to its
  decision variables (see :mod:`.tension`).

Rows are first order in a step, so :meth:`Constraint.admits` checks a
configuration exactly where no projection holds a row (:attr:`Constraint.checked`):
``qp`` halves a step whose end it refuses.

The modules, in :data:`BUILDERS`' order: :mod:`.box` (the hardware box, or
the box that contains the paper's relaxed set), :mod:`.relaxed` (paper eq.
29), :mod:`.rate` (a joint rate limit between consecutive nodes),
:mod:`.clearance` (the body's clearance from the scene and from itself) and
:mod:`.tension` (the cables hold every node within ``max_tension``).
"""

from __future__ import annotations

import enum
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..errors import InputError
from ..kinematics.evaluate import FastFunction, compiled


class Kind(enum.Enum):
    """What a constraint constrains (see the module's docstring)."""

    BOUND = "bound"
    ROW = "row"
    COUPLED_BOUND = "coupled bound"
    COUPLED_ROW = "coupled row"

    # members are singletons: identity's C-level hash (Enum's own hashes the name in Python, a microsecond
    # a plan's every lookup by kind)
    __hash__ = object.__hash__

    @property
    def coupled(self) -> bool:
        """The constraint holds between consecutive nodes (it reads ``q_prev``), from the second on."""
        return self in (Kind.COUPLED_BOUND, Kind.COUPLED_ROW)

    @property
    def bound(self) -> bool:
        """``g`` is the angles themselves (less the previous node's, when coupled)."""
        return self in (Kind.BOUND, Kind.COUPLED_BOUND)


@dataclass(eq=False)
class Constraint:
    """``lower <= g(q, q_prev) <= upper`` at one node (flat angles [rad]; the units of ``g``'s rows)."""

    name: str
    kind: Kind
    expression: Callable[[ca.SX, ca.SX], ca.SX]
    """``g(q, q_prev)``, a CasADi expression of the node's angles (and the previous node's)."""
    lower: np.ndarray
    upper: np.ndarray
    dof: int
    measure: Callable[[np.ndarray, np.ndarray], np.ndarray]
    """``measure(active, start)``: (K,) each node's excess over the constraint in :attr:`unit` (0 inside),
    for active angles (K, N, 2) [rad] from the flat start (2N); a coupled constraint's first node is 0."""
    unit: str = "deg"
    """The unit of :meth:`violation`."""
    key: tuple = ()
    """What the constraint depends on besides the arm: a cache key of the programs built from it."""
    project: Callable[[np.ndarray], np.ndarray] | None = None
    """Optional: a flat configuration brought onto the constraint (a ``ROW``'s exact projection)."""
    status: str = "failed"
    """The status (:class:`eqplan.planners.Status`'s value) of a plan that breaks the constraint."""
    _fast: FastFunction | None = field(default=None, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    #: The rows are the pairs near contact where they are linearised (see the module's docstring).
    local = False
    #: Unknowns of the constraint's own per node, besides the angles (see the module's docstring).
    auxiliary = 0

    @property
    def checked(self) -> bool:
        """``qp`` checks a step's end with :meth:`admits`: the constraint is held only to first order by its
        rows (a row of one node without a projection, a local or an auxiliary constraint)."""
        return self.local or bool(self.auxiliary) or (self.kind is Kind.ROW and self.project is None)

    def admits(self, q) -> bool:
        """Whether the flat configuration ``q`` holds the constraint exactly.  A bound, or a row with its
        projection, is held by construction: True; a row without one is evaluated; a local or auxiliary
        constraint checks itself.  (A coupled row needs the previous node: it is not checked here.)"""
        if self.kind is not Kind.ROW or self.project is not None:
            return True
        g = self._linear()(np.asarray(q, dtype=float), np.zeros(self.dof))[0]
        return bool(np.all(g >= self.lower) and np.all(g <= self.upper))

    def symbolic(self, q, q_prev=None):
        """``g`` of symbols (SX or MX) ``q`` and ``q_prev``."""
        if self.kind.coupled and q_prev is None:
            raise InputError(f"the {self.kind.value} constraint {self.name!r} needs the previous node")
        return self.expression(q, q_prev if q_prev is not None else ca.DM.zeros(self.dof))

    def bounds(self, q_prev=None) -> tuple[np.ndarray, np.ndarray]:
        """A bound's bounds on ``q`` itself (a coupled bound's shifted by the previous node ``q_prev``)."""
        if not self.kind.bound:
            raise InputError(f"{self.name!r} is a {self.kind.value}, not a bound")
        if not self.kind.coupled:
            return self.lower, self.upper
        shift = np.asarray(q_prev, dtype=float)
        return self.lower + shift, self.upper + shift

    def _linear(self) -> FastFunction:
        if self._fast is None:
            with self._lock:
                if self._fast is None:
                    q, qp = ca.SX.sym("q", self.dof), ca.SX.sym("q_prev", self.dof)
                    g = self.expression(q, qp)
                    name = "".join(ch if ch.isalnum() else "_" for ch in self.name)
                    f = ca.Function(name, [q, qp], [g, ca.densify(ca.jacobian(g, q))])
                    self._fast = FastFunction(compiled(f))
        return self._fast

    def rows(self, q, q_prev=None) -> tuple[np.ndarray, np.ndarray]:
        """``(G, h)`` with ``G dq <= h``: the constraint linearised at ``q`` (both sides where finite)."""
        if self.kind.coupled and q_prev is None:
            raise InputError(f"the {self.kind.value} constraint {self.name!r} needs the previous node")
        qp = np.zeros(self.dof) if q_prev is None else q_prev
        g, jac = self._linear()(np.asarray(q, dtype=float), np.asarray(qp, dtype=float))
        m = len(self.lower)
        jac = jac.reshape(self.dof, m).T  # column-major nonzeros of the dense Jacobian
        up, lo = np.isfinite(self.upper), np.isfinite(self.lower)
        G = np.vstack([jac[up], -jac[lo]])
        h = np.concatenate([(self.upper - g)[up], (g - self.lower)[lo]])
        return G, h

    def violation(self, active, start) -> np.ndarray:
        """(K,) each node's excess over the constraint in :attr:`unit`, 0 inside (see :attr:`measure`)."""
        a = np.asarray(active, dtype=float)
        return self.measure(a.reshape(len(a), -1, 2), np.asarray(start, dtype=float).reshape(-1))


#: The constraint modules' builders, ``of(problem, opts) -> Constraint | None``, in the order they are listed.
BUILDERS: list[Callable] = []


def builder(f: Callable) -> Callable:
    """Register a constraint module's ``of(problem, opts)``."""
    BUILDERS.append(f)
    return f


def node_constraints(problem, opts) -> list[Constraint]:
    """The constraints of a planner's options (``limits``, ``max_rate``, ...), from every builder."""
    return [c for c in (of(problem, opts) for of in BUILDERS) if c is not None]


_KINDS = tuple(Kind)  # iterating the Enum itself costs a few microseconds a plan


def by_kind(constraints: list[Constraint]) -> dict[Kind, list[Constraint]]:
    """The constraints grouped by their kind (every kind a key, in the order given)."""
    out: dict[Kind, list[Constraint]] = {k: [] for k in _KINDS}
    for c in constraints:
        out[c.kind].append(c)
    return out


def intersect_bounds(bounds: list[Constraint], dof: int, q_prev=None) -> tuple[np.ndarray, np.ndarray]:
    """The intersection of the bounds of ``bounds`` on one node's ``dof`` angles (coupled ones shifted by
    the previous node ``q_prev``)."""
    lb, ub = _NO_LOWER, _NO_UPPER
    for c in bounds:
        lo, hi = c.bounds(q_prev)
        lb, ub = np.maximum(lb, lo), np.minimum(ub, hi)
    # new arrays (np.maximum's, never a constraint's own) of the node's shape
    if lb.shape != (dof,):
        lb = np.full(dof, lb)
    if ub.shape != (dof,):
        ub = np.full(dof, ub)
    return lb, ub


_NO_LOWER, _NO_UPPER = np.float64(-np.inf), np.float64(np.inf)


def cache_key(constraints: list[Constraint]) -> tuple:
    """A key of a program built from ``constraints``: their names, kinds and keys (a :attr:`local`
    constraint's rows are chosen per solve, so they are not part of the program it keys)."""
    return tuple((c.name, c.kind.value, c.key) for c in constraints if not c.local)


def named(constraints: list[Constraint], name: str) -> Constraint | None:
    """The constraint called ``name`` in ``constraints``, or None."""
    return next((c for c in constraints if c.name == name), None)


# the modules register their builders, in this order
from . import box, relaxed, rate, clearance, tension  # noqa: E402, F401, I001
