"""Statics (ARM.md section 10): the cable tensions that hold the arm at rest under gravity and a payload.

The model, written once in CasADi (:class:`StaticsModel`):

* the potential ``V(q) = sum_k m_k (-g) . c_k(q) + m_p (-g) . p_tip(q)``, ``c_k``
  the midpoint of link ``k`` (the joint centres of :mod:`eqplan.kinematics.body`,
  exact), ``q`` the 2N active angles; the passive joints follow ideally, so the
  coupling does no work;
* the cable Jacobian ``J_L = dL/dq`` (N m x 2N) of :mod:`eqplan.kinematics.cables`;
* equilibrium: ``A t = b`` with ``A = J_L^T`` (2N x N m) [m] and ``b = -dV/dq``
  (2N) [N m]: a tension resists paying its cable out.

The reported distribution is the unique ``t`` of least ``sum t^2`` with
``A t = b`` and ``min_tension <= t <= max_tension`` (a strictly convex QP),
found for many configurations at once by :func:`distribute`: along a path,
each row's active set is taken from its neighbour's and solved exactly, for
all rows in one compiled call, and accepted where the KKT conditions hold;
DAQP solves the rest one by one and decides infeasibility.  At the answer
the KKT conditions hold with the bounds exact and the equilibrium to
round-off (:data:`EQUILIBRIUM_TOL` relative).  A
configuration with no distribution within the bounds is not holdable; it
gets the distribution of least equilibrium error within the bounds instead,
flagged ``feasible = False``.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .kinematics.arm import Arm, shared
from .kinematics.body import centres_sym
from .kinematics.cables import Cables, displacements_sym
from .kinematics.evaluate import BatchFunction, LazyFunction

log = logging.getLogger(__name__)

#: Largest equilibrium residual of an accepted distribution, relative to ``|b| + |A| |t|`` (max norms).
EQUILIBRIUM_TOL = 1e-10
#: Rows along a path solved first, one in this many; the others start from the nearest of them.
WARM = 8
#: Configurations per compiled map call.
CHUNK = 512
STANDARD_GRAVITY = (0.0, 0.0, -9.81)


@dataclass(frozen=True)
class Masses:
    """The masses of ARM.md section 10: kg, m/s^2."""

    link: tuple[float, ...]
    """Mass of each link of segment ``i`` [kg] (one number per segment), at the link's midpoint."""
    payload: float = 0.0
    """Mass at the tip (joint centre N n) [kg]."""
    gravity: tuple[float, float, float] = STANDARD_GRAVITY
    """Gravity in the base frame [m/s^2]."""


def potential_sym(arm: Arm, masses: Masses, q: ca.SX) -> ca.SX:
    """``V(q)`` [J] of the flat active vector ``q`` (SX)."""
    c = centres_sym(arm, q)  # (N n + 1, 3)
    up = -ca.DM(masses.gravity)
    per_link = np.repeat(masses.link, arm.joints_per_segment)
    v = 0
    for k, m in enumerate(per_link):
        if m:
            v += m * ca.dot(up, 0.5 * (c[k, :] + c[k + 1, :]).T)
    if masses.payload:
        v += masses.payload * ca.dot(up, c[-1, :].T)
    return v if isinstance(v, ca.SX) else ca.SX(v)


class StaticsModel:
    """The equilibrium of one arm, cable layout and masses, compiled.

    * :meth:`loads`: ``A = J_L^T`` (S, 2N, N m) [m] and ``b = -dV/dq`` (S, 2N) [N m] of many
      configurations (S, 2N);
    * :meth:`equilibrium`: at one configuration and tensions, the residual ``A t - b`` (2N),
      its Jacobian in ``q`` (2N, 2N) and ``A`` (2N, N m): what a planner linearises;
    * :meth:`distribute`: the reported distributions of many configurations.

    Thread-safe (see :mod:`eqplan.kinematics.evaluate`).
    """

    def __init__(self, arm: Arm, cables: Cables, masses: Masses):
        """cables: the layout and the tension bounds ``[min_tension, max_tension]`` (the default bounds
        of :meth:`distribute`); the compiled functions depend on the layout only, and are shared."""
        self.arm, self.cables, self.masses = arm, cables, masses
        self.count = cables.per_segment * arm.segments
        layout = cables.without_tensions
        self.loads_function, self.equilibrium_function, self._many, self._one = shared(
            arm, ("statics_functions", layout, masses), lambda _: _functions(arm, layout, masses)
        )
        self.lower = float(cables.min_tension)
        self.upper = float(cables.max_tension) if cables.max_tension is not None else np.inf

    def loads(self, q) -> tuple[np.ndarray, np.ndarray]:
        """``(A, b)`` of many flat configurations ``q`` (S, 2N) [rad]: (S, 2N, N m) [m], (S, 2N) [N m]."""
        q = np.asarray(q, dtype=float).reshape(-1, self.arm.dof)
        out = self._many(q)
        n, m = self.arm.dof, self.count
        a = out[:, : n * m].reshape(len(q), m, n).transpose(0, 2, 1)  # column-major vec(A)
        return np.ascontiguousarray(a), out[:, n * m :].copy()

    def equilibrium(self, q, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A t - b, d(A t - b)/dq, A)`` at one flat configuration ``q`` and tensions ``t``."""
        res, jac, a = self._one(np.asarray(q, dtype=float), np.asarray(t, dtype=float))
        n = self.arm.dof
        return res.copy(), jac.reshape(n, n).T.copy(), a.reshape(self.count, n).T.copy()

    def solve_one(self, q, upper: float | None = None) -> tuple[np.ndarray, np.ndarray | None, bool]:
        """One flat configuration by DAQP alone (a planner's check: tens of microseconds, bounds held to
        DAQP's tolerance, 1e-6): ``(t, lambda, feasible)``; where no distribution exists, ``t`` is the one
        of least equilibrium error and ``lambda`` None.  ``lambda`` (2N) is the equilibrium's multiplier:
        ``t = clip(A^T lambda)``, and ``-d(A t - b)/dq^T lambda`` the gradient of ``|t|^2 / 2`` in ``q``."""
        a, b = self.loads(np.asarray(q, dtype=float)[None])
        hi = self.upper if upper is None else upper
        x, lam, ok = _daqp_row(a[0], b[0], self.lower, hi)
        if ok:
            return np.clip(x, self.lower, hi), lam, True
        return _least_error(a[0], b[0], self.lower, hi), None, False

    def distribute(self, q, upper: float | None = None) -> Distribution:
        """The reported distribution of each flat configuration ``q`` (S, 2N), within
        ``[min_tension, upper]`` (default: ``max_tension``, or none)."""
        a, b = self.loads(q)
        return distribute(a, b, self.lower, self.upper if upper is None else upper)


def _functions(arm: Arm, cables: Cables, masses: Masses):
    """The functions of :class:`StaticsModel` (built once per layout and masses); the equilibrium's
    compiled form is made on first use (only the planners under a cap need it)."""
    q = arm.q_sym
    t = ca.SX.sym("t", cables.per_segment * arm.segments)
    a = ca.densify(ca.jacobian(displacements_sym(arm, cables, q), q)).T  # (2N, N m)
    b = -ca.densify(ca.gradient(potential_sym(arm, masses, q), q))
    loads = ca.Function("statics_loads", [q], [ca.vertcat(ca.vec(a), b)])
    res = a @ t - b
    equilibrium = ca.Function("statics_equilibrium", [q, t], [res, ca.densify(ca.jacobian(res, q)), a])
    return loads, equilibrium, BatchFunction(loads, chunk=CHUNK), LazyFunction(equilibrium)


@dataclass
class Distribution:
    """Tension distributions of many configurations."""

    tensions: np.ndarray
    """(S, N m) [N], segment-major."""
    feasible: np.ndarray
    """(S,) whether a distribution within the bounds exists (the configuration can be held)."""
    residual: np.ndarray
    """(S,) ``|A t - b|_inf`` [N m]."""
    scale: np.ndarray
    """(S,) ``|b|_inf + |A|_inf |t|_inf`` [N m]: what the residual is relative to."""


def distribute(a: np.ndarray, b: np.ndarray, lower: float, upper: float) -> Distribution:
    """The least-``sum t^2`` distributions ``A t = b``, ``lower <= t <= upper`` of many rows.

    a: (S, 2N, N m) [m]; b: (S, 2N) [N m]; upper may be ``inf``.

    Rows along a path are solved in passes: every ``WARM**2``-th row by DAQP, then every ``WARM``-th,
    then the rest, each from the nearest row already solved.  A row's answer is the equality-constrained
    least-norm solution on the active set of its guess (the cables at a bound held there), computed for
    all the rows of a pass in one compiled call (:func:`_polish_function`) and accepted where the KKT
    conditions hold: then it is the optimum.  A row whose guess fails goes to DAQP, whose answer is
    polished the same way (DAQP holds bounds to 1e-6 only).
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    s, n, m = a.shape
    lo, hi = float(lower), float(upper)
    t = np.zeros((s, m))
    feasible = np.zeros(s, dtype=bool)
    settled = np.zeros(s, dtype=bool)  # solved: optimal, or decided infeasible
    polish = _polisher(n, m)
    solved = np.zeros(0, dtype=int)
    for stride in (WARM * WARM, WARM, 1):
        rows = np.setdiff1d(np.arange(0, s, stride), solved)
        if not len(rows):
            continue
        if len(solved):  # from the nearest row already solved
            pos = np.clip(np.searchsorted(solved, rows), 1, len(solved)) - 1
            after = solved[np.minimum(pos + 1, len(solved) - 1)]
            near = np.where(np.abs(after - rows) < np.abs(rows - solved[pos]), after, solved[pos])
            t[rows], ok = polish(a[rows], b[rows], t[near], lo, hi)
            feasible[rows], settled[rows] = ok, ok
        rest = rows[~settled[rows]]
        for row in rest:  # DAQP decides; its answer polished on its own active set
            x, _, ok = _daqp_row(a[row], b[row], lo, hi)
            if ok:
                t[row], feasible[row] = np.clip(x, lo, hi), True
            else:
                t[row] = _least_error(a[row], b[row], lo, hi)
            settled[row] = True
        held = rest[feasible[rest]]
        if len(held):
            polished, ok = polish(a[held], b[held], t[held], lo, hi)
            t[held[ok]] = polished[ok]
        solved = np.union1d(solved, rows)
    res = np.abs(np.matmul(a, t[..., None])[..., 0] - b).max(1)
    scale = np.abs(b).max(1) + np.abs(a).max((1, 2)) * np.abs(t).max(1)
    return Distribution(t, feasible, res, scale)


#: Finite stand-in for an infinite upper bound in compiled code [N].
_NO_BOUND = 1e30
_polishers: dict[tuple[int, int], BatchFunction] = {}
_polishers_lock = threading.Lock()


def _polish_function(n: int, m: int) -> ca.Function:
    """``[vec(A), b, guess, lo, hi] -> [t, optimal]``: for one row (``A`` 2N x N m), the least-norm ``t``
    with ``A t = b`` whose cables at a bound in ``guess`` stay there (``t_F = A_F^T lambda`` on the
    others), and whether it satisfies the KKT conditions: the free cables within their bounds, the bound
    ones pressing outwards (``A^T lambda`` beyond their bound), the equilibrium to :data:`EQUILIBRIUM_TOL`."""
    x = ca.SX.sym("x", n * m + n + m + 2)
    a, b, guess = ca.reshape(x[: n * m], n, m), x[n * m : n * m + n], x[n * m + n : n * m + n + m]
    lo, hi = x[-2], x[-1]
    band = 1e-9 * ca.fmax(ca.mmax(ca.fabs(guess)), 1.0)
    at_lo, at_hi = guess <= lo + band, guess >= hi - band
    free = 1 - ca.fmax(at_lo, at_hi)
    fixed = ca.if_else(at_lo, lo, 0) + ca.if_else(at_hi, hi, 0)
    gram = (a @ ca.diag(free)) @ a.T
    gram += 1e-13 * ca.fmax(ca.trace(gram), 1e-300) / n * ca.DM.eye(n)
    lam = ca.solve(gram, b - a @ fixed)
    z = a.T @ lam
    t = free * z + (1 - free) * fixed
    tol = 1e-9 * ca.fmax(ca.mmax(ca.fabs(t)), 1.0)
    scale = ca.mmax(ca.fabs(b)) + ca.mmax(ca.fabs(a)) * ca.mmax(ca.fabs(t)) + 1e-300
    ok = ca.mmax(ca.fabs(a @ t - b)) <= EQUILIBRIUM_TOL * scale
    ok = ca.logic_and(ok, ca.mmin(ca.if_else(free, (t >= lo) * (t <= hi), 1)) > 0.5)
    ok = ca.logic_and(ok, ca.mmin(ca.if_else(at_lo, z <= lo + tol, 1)) > 0.5)
    ok = ca.logic_and(ok, ca.mmin(ca.if_else(at_hi, z >= hi - tol, 1)) > 0.5)
    return ca.Function("statics_polish", [x], [ca.vertcat(ca.fmin(ca.fmax(t, lo), hi), ok)])


def _polisher(n: int, m: int):
    """The compiled :func:`_polish_function` of rows of this size, mapped over many rows (built once):
    ``polish(a, b, guess, lo, hi) -> (t, optimal)``."""
    with _polishers_lock:
        if (n, m) not in _polishers:
            _polishers[(n, m)] = BatchFunction(_polish_function(n, m), chunk=CHUNK, compile_one=True)
    batch = _polishers[(n, m)]

    def polish(a, b, guess, lo, hi):
        rows = len(a)
        bounds = np.tile([lo, min(hi, _NO_BOUND)], (rows, 1))
        x = np.hstack([a.transpose(0, 2, 1).reshape(rows, -1), b, guess, bounds])  # vec(A): column-major
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            out = batch(x)
        ok = (out[:, -1] > 0.5) & np.isfinite(out[:, :-1]).all(axis=1)
        return np.where(ok[:, None], out[:, :-1], guess), ok

    return polish


def _daqp_row(a, b, lo, hi):
    """One row by DAQP: ``(t, lambda, feasible)``."""
    import daqp

    n, m = a.shape
    big = 1e30
    upper = np.concatenate([np.full(m, min(hi, big)), b])
    lower = np.concatenate([np.full(m, lo), b])
    sense = np.concatenate([np.zeros(m), np.full(n, 5)]).astype(np.intc)
    x, _, flag, info = daqp.solve(np.eye(m), np.zeros(m), np.ascontiguousarray(a), upper, lower, sense)
    if flag <= 0:
        return None, None, False
    return np.asarray(x), -np.asarray(info["lam"])[m:], True


def _least_error(a, b, lo, hi) -> np.ndarray:
    """The tensions within the bounds of least equilibrium error ``|A t - b|`` (a bounded least squares)."""
    import daqp

    m = a.shape[1]
    h = a.T @ a
    h += 1e-9 * max(np.trace(h) / m, 1e-300) * np.eye(m)
    big = 1e30
    x, _, flag, _ = daqp.solve(
        h, -a.T @ b, np.zeros((0, m)), np.full(m, min(hi, big)), np.full(m, lo), np.zeros(m, dtype=np.intc)
    )
    return np.clip(np.asarray(x), lo, hi) if flag > 0 else np.full(m, lo)


def statics_model(problem) -> StaticsModel | None:
    """The :class:`StaticsModel` of a problem with masses and cables (built once per process), else None."""
    if problem.masses is None or problem.cables is None:
        return None
    key = ("statics", problem.cables, problem.masses)  # cheap: its compiled functions are shared
    return shared(problem.arm, key, lambda arm: StaticsModel(arm, problem.cables, problem.masses))


def tension_names(problem) -> list[str]:
    """Column names ``tension_i_k`` (segment-major), or [] without statics."""
    if problem.masses is None or problem.cables is None:
        return []
    return [n.replace("cable_", "tension_", 1) for n in problem.cables.names(problem.arm.segments)]
