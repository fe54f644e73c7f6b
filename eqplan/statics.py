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
found for many configurations at once by :func:`distribute`: a semismooth
Newton method on the QP's dual, ``t(lambda) = clip(A^T lambda, lo, hi)``,
vectorised over the configurations (numpy); the rows it does not settle
within :data:`NEWTON_ITERATIONS` go to DAQP one by one, which also decides
infeasibility.  At the answer the KKT conditions hold with the bounds exact
and the equilibrium to round-off (:data:`EQUILIBRIUM_TOL` relative).  A
configuration with no distribution within the bounds is not holdable; it
gets the distribution of least equilibrium error within the bounds instead,
flagged ``feasible = False``.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .kinematics.arm import Arm, shared
from .kinematics.body import centres_sym
from .kinematics.cables import Cables, displacements_sym
from .kinematics.evaluate import BatchFunction, FastFunction, compiled

log = logging.getLogger(__name__)

#: Largest equilibrium residual of an accepted distribution, relative to ``|b| + |A| |t|`` (max norms).
EQUILIBRIUM_TOL = 1e-10
#: Newton steps on the dual before a row goes to DAQP.
NEWTON_ITERATIONS = 40
#: Newton steps of a row that starts from its neighbour's answer before it goes to DAQP.
WARM_ITERATIONS = 4
#: Halvings of a Newton step before the row waits for the next iteration.
LINE_SEARCH = 30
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
        q = arm.q_sym
        self.count = cables.per_segment * arm.segments
        t = ca.SX.sym("t", self.count)
        a = ca.densify(ca.jacobian(displacements_sym(arm, cables, q), q)).T  # (2N, N m)
        b = -ca.densify(ca.gradient(potential_sym(arm, masses, q), q))
        self.loads_function, self.equilibrium_function, self._many, self._one = shared(
            arm, ("statics_functions", cables.without_tensions, masses), lambda _: _functions(q, t, a, b)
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


def _functions(q, t, a, b):
    """The functions of :class:`StaticsModel` (built once per layout and masses); the equilibrium's
    compiled form is made on first use (only the planners under a cap need it)."""
    loads = ca.Function("statics_loads", [q], [ca.vertcat(ca.vec(a), b)])
    res = a @ t - b
    equilibrium = ca.Function("statics_equilibrium", [q, t], [res, ca.densify(ca.jacobian(res, q)), a])
    return loads, equilibrium, BatchFunction(loads, chunk=CHUNK), _Lazy(equilibrium)


class _Lazy:
    """A :class:`FastFunction` of a compiled Function, compiled on its first call (thread-safe)."""

    def __init__(self, f: ca.Function):
        self.f, self._fast, self._lock = f, None, threading.Lock()

    def __call__(self, *args):
        if self._fast is None:
            with self._lock:
                if self._fast is None:
                    self._fast = FastFunction(compiled(self.f))
        return self._fast(*args)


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


def _dual_value(a, b, lam, lo, hi):
    """The dual function of every row and its minimiser ``t = clip(A^T lambda, lo, hi)``."""
    z = np.matmul(lam[:, None, :], a)[:, 0]  # A^T lambda per row
    t = np.clip(z, lo, hi)
    return 0.5 * (t * t).sum(1) - (z * t).sum(1) + (lam * b).sum(1), t


def _newton(a, b, lam, lo, hi, iterations: int):
    """Semismooth Newton ascent on the dual of ``min |t|^2/2, A t = b, lo <= t <= hi`` for every row
    (regularised, with an Armijo line search: globally convergent); returns ``(t, lam, converged)``.

    Each iteration works on the rows not yet converged only.
    """
    n = a.shape[1]
    gram_scale = np.maximum(np.einsum("sij,sij->s", a, a) / n, 1e-300)  # trace(A A^T) / 2N [m^2]
    a_max, b_max = np.abs(a).max((1, 2)), np.abs(b).max(1)
    value, t = _dual_value(a, b, lam, lo, hi)
    converged = np.zeros(len(a), dtype=bool)
    todo = np.arange(len(a))
    eye = np.eye(n)
    for it in range(iterations + 1):
        at, bt, lt = a[todo], b[todo], lam[todo]
        r = bt - np.matmul(at, t[todo][..., None])[..., 0]
        ok = np.abs(r).max(1) <= EQUILIBRIUM_TOL * (b_max[todo] + a_max[todo] * np.abs(t[todo]).max(1) + 1e-300)
        converged[todo[ok]] = True
        keep = ~ok
        todo, at, bt, lt, r = todo[keep], at[keep], bt[keep], lt[keep], r[keep]
        if not len(todo) or it == iterations:
            break
        z = np.matmul(lt[:, None, :], at)[:, 0]
        free = ((z > lo) & (z < hi)).astype(float)
        m = np.matmul(at * free[:, None, :], at.transpose(0, 2, 1))  # A D A^T
        # Levenberg-Marquardt regularisation, shrinking with the relative residual: A D A^T is singular
        # while fewer than 2N cables are free, and the dual is flat along its null space
        rel = np.linalg.norm(r, axis=1) / (np.linalg.norm(bt, axis=1) + 1e-300)
        m += (gram_scale[todo] * np.maximum(1e-14, 1e-2 * np.minimum(1.0, rel) ** 1.5))[:, None, None] * eye
        try:
            step = np.linalg.solve(m, r[..., None])[..., 0]
        except np.linalg.LinAlgError:  # a singular row: the rest still step; DAQP takes it
            step = np.zeros_like(r)
            for i in range(len(todo)):
                with contextlib.suppress(np.linalg.LinAlgError):
                    step[i] = np.linalg.solve(m[i], r[i])
        slope = (r * step).sum(1)
        alpha = np.ones(len(todo))
        base = value[todo]
        pending = np.arange(len(todo))
        for _ in range(LINE_SEARCH):  # Armijo backtracking on the concave dual
            trial = lt[pending] + alpha[pending, None] * step[pending]
            v_new, t_new = _dual_value(at[pending], bt[pending], trial, lo, hi)
            good = v_new >= base[pending] + 1e-4 * alpha[pending] * slope[pending] - 1e-15 * np.abs(base[pending])
            rows = todo[pending[good]]
            lam[rows], t[rows], value[rows] = trial[good], t_new[good], v_new[good]
            pending = pending[~good]
            if not len(pending):
                break
            alpha[pending] *= 0.5
    return t, lam, converged


def distribute(a: np.ndarray, b: np.ndarray, lower: float, upper: float) -> Distribution:
    """The least-``sum t^2`` distributions ``A t = b``, ``lower <= t <= upper`` of many rows.

    a: (S, 2N, N m) [m]; b: (S, 2N) [N m]; upper may be ``inf``.
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    s, n, m = a.shape
    lo, hi = float(lower), float(upper)
    # rows along a path, in passes: every WARM**2-th row first, by Newton from the least-norm solution
    # of A t = b (bounds ignored: lambda = (A A^T)^-1 b); then every WARM-th, then the rest, each row
    # from the nearest row already solved: its active set solved exactly and accepted where its KKT
    # conditions hold (then it is the optimum), else Newton from that row's multipliers
    first = np.arange(0, s, WARM * WARM)
    gram = np.matmul(a[first], a[first].transpose(0, 2, 1))
    gram += (1e-12 * np.maximum(np.trace(gram, axis1=1, axis2=2), 1e-300) / n)[:, None, None] * np.eye(n)
    lam = np.empty((s, n))
    lam[first] = np.linalg.solve(gram, b[first][..., None])[..., 0]
    t = np.empty((s, m))
    done = np.zeros(s, dtype=bool)
    t[first], lam[first], done[first] = _newton(a[first], b[first], lam[first], lo, hi, NEWTON_ITERATIONS)
    solved = first
    for stride in (WARM, 1):
        rows = np.setdiff1d(np.arange(0, s, stride), solved)
        if not len(rows):
            continue
        near = solved[np.clip(np.searchsorted(solved, rows), 1, len(solved) - 1) - 1]
        after = solved[np.clip(np.searchsorted(solved, rows), 0, len(solved) - 1)]
        near = np.where(np.abs(after - rows) < np.abs(rows - near), after, near)
        t[rows], lam[rows], done[rows] = _active_set(a[rows], b[rows], t[near], lo, hi)
        redo = ~done[rows]
        if redo.any():
            r, nr = rows[redo], near[redo]
            t[r], lam[r], done[r] = _newton(a[r], b[r], lam[nr].copy(), lo, hi, WARM_ITERATIONS)
        solved = np.union1d(solved, rows)
    feasible = done.copy()
    rest = np.flatnonzero(~done)
    if len(rest):
        log.debug("statics: %d of %d rows to DAQP", len(rest), s)
    polish = []
    for row in rest:
        x, lam_row, ok = _daqp_row(a[row], b[row], lo, hi)
        if ok:
            t[row], lam[row], feasible[row] = np.clip(x, lo, hi), lam_row, True
            polish.append(row)
        else:
            t[row] = _least_error(a[row], b[row], lo, hi)
    if polish:  # DAQP's answers hold their bounds to 1e-6 only: polished together from its multipliers
        rows = np.array(polish)
        t_p, _, conv = _newton(a[rows], b[rows], lam[rows].copy(), lo, hi, NEWTON_ITERATIONS)
        t[rows[conv]] = t_p[conv]
    res = np.abs(np.matmul(a, t[..., None])[..., 0] - b).max(1)
    scale = np.abs(b).max(1) + np.abs(a).max((1, 2)) * np.abs(t).max(1)
    return Distribution(t, feasible, res, scale)


def _active_set(a, b, guess, lo, hi):
    """For every row, the distribution with the active set of ``guess`` (S, N m): the cables at a bound
    in ``guess`` held there, the others ``A_F^T lambda`` with ``A t = b``; ``(t, lambda, optimal)``,
    ``optimal`` where the KKT conditions hold (the free cables within their bounds, the bound ones
    pressing outwards, the equilibrium to :data:`EQUILIBRIUM_TOL`)."""
    n = a.shape[1]
    band = 1e-9 * np.maximum(np.abs(guess).max(1, keepdims=True), 1.0)
    at_lo, at_hi = guess <= lo + band, guess >= hi - band
    free = ~(at_lo | at_hi)
    fixed = np.where(at_lo, lo, np.where(at_hi, hi, 0.0))
    af = a * free[:, None, :]
    m = np.matmul(af, a.transpose(0, 2, 1))
    m += (1e-13 * np.maximum(np.trace(m, axis1=1, axis2=2), 1e-300) / n)[:, None, None] * np.eye(n)
    rhs = b - np.matmul(a, fixed[..., None])[..., 0]
    # a row whose free cables cannot meet the equilibrium (fewer of them than 2N) gets a huge or
    # non-finite answer here, and fails the checks below: it goes on to Newton
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        try:
            lam = np.linalg.solve(m, rhs[..., None])[..., 0]
        except np.linalg.LinAlgError:
            return guess.copy(), np.zeros_like(b), np.zeros(len(a), dtype=bool)
        z = np.matmul(lam[:, None, :], a)[:, 0]
        t = np.where(free, z, fixed)
        tol = 1e-9 * np.maximum(np.abs(t).max(1, keepdims=True), 1.0)
        r = b - np.matmul(a, t[..., None])[..., 0]
        scale = np.abs(b).max(1) + np.abs(a).max((1, 2)) * np.abs(t).max(1) + 1e-300
        ok = np.abs(r).max(1) <= EQUILIBRIUM_TOL * scale
        ok &= np.all(~free | ((t >= lo) & (t <= hi)), axis=1)
        ok &= np.all(~at_lo | (z <= lo + tol), axis=1) & np.all(~at_hi | (z >= hi - tol), axis=1)
    good = np.isfinite(lam).all(1)
    lam = np.where(good[:, None], lam, 0.0)
    return np.where(ok[:, None], np.clip(t, lo, hi), guess), lam, ok & good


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
