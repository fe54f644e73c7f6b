"""Geometric paths through configurations: the first stage of the motion.

:class:`HermitePath` is the piecewise cubic Hermite curve through waypoints
``q_0 .. q_M`` of the active angles at the path positions ``s = 0 .. M``,
with *shape-preserving* slopes (Fritsch-Carlson / Fritsch-Butland, as in
PCHIP): at a waypoint where a coordinate changes direction its slope is 0,
elsewhere the harmonic mean of the neighbouring secants, and 0 at both ends.
Each coordinate is then monotone between two consecutive waypoints, so the
curve never leaves the box spanned by them: a path through configurations
inside the hardware box stays inside it (no overshoot between two nodes near
a limit).  Two waypoints give the straight line between them.

The same slopes serve the task timing (in time instead of ``s``).  The path
implements toppra's ``AbstractGeometricPath``; with a cable model it also
carries the cable displacements as extra coordinates (their first and second
derivatives from the chain rule), so that toppra's joint velocity and
acceleration constraints bound the cables too.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError


def monotone_slopes(y: np.ndarray, h: np.ndarray, ends: str = "rest") -> np.ndarray:
    """Shape-preserving slopes (M+1, d) of waypoints ``y`` (M+1, d) at spacings ``h`` (M,).

    ends: ``rest`` (slope 0 at both ends: a curve in time that starts and
    stops at rest) or ``secant`` (the end intervals' secants: a regular path
    for toppra, whose rest comes from the path velocity).

    Interior slope: the weighted harmonic mean of the two secants where they
    have the same sign (Fritsch-Butland), else 0.  Every slope is at most
    3 times either secant, the Fritsch-Carlson condition for monotone pieces.
    """
    y = np.asarray(y, dtype=float)
    d = np.zeros_like(y)
    delta = np.diff(y, axis=0) / h[:, None]
    if ends == "secant":
        d[0], d[-1] = delta[0], delta[-1]
    if len(y) < 3:
        return d
    h0, h1 = h[:-1, None], h[1:, None]
    w1, w2 = 2 * h1 + h0, h1 + 2 * h0
    a, b = delta[:-1], delta[1:]
    same = (a * b) > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        hm = (w1 + w2) / (w1 / a + w2 / b)
    d[1:-1] = np.where(same, hm, 0.0)
    return d


def _basis(t, order: int):
    """The cubic Hermite basis on ``[0, 1]`` (for ``y0, h d0, y1, h d1``) or its derivative of ``order``
    (0, 1 or 2) in ``t``, at ``t``."""
    if order == 0:
        return 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t, -2 * t**3 + 3 * t**2, t**3 - t**2
    if order == 1:
        return 6 * t**2 - 6 * t, 3 * t**2 - 4 * t + 1, -6 * t**2 + 6 * t, 3 * t**2 - 2 * t
    return 12 * t - 6, 6 * t - 4, -12 * t + 6, 6 * t - 2


def hermite_rates(y: np.ndarray, h: float):
    """The extreme rates of :class:`HermiteCurve` through ``y`` (M+1, d) at the knots ``0, h, .., M h``
    (rest at both ends), and their gradients in ``y``: every value whose largest magnitude is
    :meth:`HermiteCurve.derivative_bounds`.

    Returns ``(values, gradient, order)``: ``values`` (R,), the first derivative at every interior
    knot and at every piece's vertex of ``y'`` inside it, and the second derivative at both ends of
    every piece; ``gradient``, (R, (M+1) d) sparse (CSR), their derivatives in ``y`` flattened row
    by row, with the shape-preserving slopes (:func:`monotone_slopes`) differentiated where their
    secants share a sign (elsewhere a slope is 0 and stays 0 nearby); ``order`` (R,), 1 or 2.  The
    vertices' positions are held fixed (the rate there is stationary in them).  For the linearised
    rate limits of the whole-path smoothing (:mod:`eqplan.planners.smoothing`).
    """
    import scipy.sparse as sp

    y = np.asarray(y, dtype=float)
    m, dim = len(y) - 1, y.shape[1]
    if m < 1:
        return np.zeros(0), sp.csr_matrix((0, y.size)), np.zeros(0, dtype=int)
    slopes = monotone_slopes(y, np.full(m, h))
    delta = np.diff(y, axis=0) / h
    # each slope's derivatives in the secants before and after it (uniform knots: d = 2ab / (a + b))
    da, db = np.zeros_like(y), np.zeros_like(y)
    if m > 1:
        a, b = delta[:-1], delta[1:]
        same = a * b > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            da[1:-1] = np.where(same, 2 * b**2 / (a + b) ** 2, 0.0)
            db[1:-1] = np.where(same, 2 * a**2 / (a + b) ** 2, 0.0)
    # the values: (piece, joint, t, order)
    piece, joint = np.meshgrid(np.arange(m), np.arange(dim), indexing="ij")
    piece, joint = piece.ravel(), joint.ravel()
    d0, d1 = slopes[:-1].ravel() * h, slopes[1:].ravel() * h
    y0, y1 = y[:-1].ravel(), y[1:].ravel()
    qa = 6 * y0 + 3 * d0 - 6 * y1 + 3 * d1
    qb = -6 * y0 - 4 * d0 + 6 * y1 - 2 * d1
    with np.errstate(divide="ignore", invalid="ignore"):
        tv = np.where(qa != 0, -qb / (2 * qa), -1.0)
    inside = (tv > 0) & (tv < 1)
    knot = piece > 0
    sel = [knot, inside, np.ones_like(knot), np.ones_like(knot)]
    ts = [np.zeros(m * dim), tv, np.zeros(m * dim), np.ones(m * dim)]
    orders = [1, 1, 2, 2]
    i = np.concatenate([piece[k] for k in sel])
    j = np.concatenate([joint[k] for k in sel])
    t = np.concatenate([ts[c][sel[c]] for c in range(4)])
    order = np.concatenate([np.full(int(sel[c].sum()), orders[c]) for c in range(4)])
    first = order == 1
    # the Hermite basis's derivatives at t, for y0, h d0, y1, h d1, over h^order
    c0, c1, c2, c3 = np.empty((4, len(t)))
    for rows_of, k in ((first, 1), (~first, 2)):
        c0[rows_of], c1[rows_of], c2[rows_of], c3[rows_of] = _basis(t[rows_of], k)
    scale = np.where(first, 1.0 / h, 1.0 / h**2)
    values = scale * (c0 * y[i, j] + c1 * h * slopes[i, j] + c2 * y[i + 1, j] + c3 * h * slopes[i + 1, j])
    # gradient: y_i and y_(i+1) directly; each slope d_k through y_(k-1), y_k, y_(k+1)
    rows = np.arange(len(values))
    entries = [(i, scale * c0), (i + 1, scale * c2)]
    for k, w in ((i, scale * c1 * h), (i + 1, scale * c3 * h)):
        entries += [(k - 1, -w * da[k, j] / h), (k, w * (da[k, j] - db[k, j]) / h), (k + 1, w * db[k, j] / h)]
    r = np.concatenate([rows] * len(entries))
    node = np.concatenate([n for n, _ in entries])
    v = np.concatenate([w for _, w in entries])
    ok = (node >= 0) & (node <= m) & (v != 0)
    cols = node[ok] * dim + np.concatenate([j] * len(entries))[ok]
    gradient = sp.csr_matrix((v[ok], (r[ok], cols)), shape=(len(values), y.size))
    return values, gradient, order


class HermiteCurve:
    """Piecewise cubic Hermite curve through ``y`` (M+1, d) at knots ``x`` (M+1,) with slopes ``d``."""

    def __init__(self, x: np.ndarray, y: np.ndarray, ends: str = "rest"):
        self.x = np.asarray(x, dtype=float)
        self.y = np.asarray(y, dtype=float)
        self.h = np.diff(self.x)
        if np.any(self.h <= 0):
            raise InputError("knots must increase")
        self.d = monotone_slopes(self.y, self.h, ends)

    def __call__(self, x, order: int = 0) -> np.ndarray:
        """Values (order 0), first or second derivatives at ``x`` (n,) -> (n, d)."""
        x = np.atleast_1d(np.asarray(x, dtype=float))
        i = np.clip(np.searchsorted(self.x, x, side="right") - 1, 0, len(self.h) - 1)
        h = self.h[i][:, None]
        t = ((x - self.x[i]) / self.h[i])[:, None]
        y0, y1, d0, d1 = self.y[i], self.y[i + 1], self.d[i] * h, self.d[i + 1] * h
        if order not in (0, 1, 2):
            raise InputError(f"order must be 0, 1 or 2, got {order}")
        b00, b10, b01, b11 = _basis(t, order)
        return (b00 * y0 + b10 * d0 + b01 * y1 + b11 * d1) / h**order

    def ppoly(self) -> tuple[np.ndarray, np.ndarray]:
        """The curve as a piecewise polynomial: knots ``x`` (M+1,) and coefficients (4, M, d), the highest
        power first, in ``x - x_i`` on piece ``i`` (scipy's ``PPoly`` layout)."""
        h = self.h[:, None]
        y0, y1, d0, d1 = self.y[:-1], self.y[1:], self.d[:-1], self.d[1:]
        secant = (y1 - y0) / h
        return self.x, np.stack([(d0 + d1 - 2 * secant) / h**2, (3 * secant - 2 * d0 - d1) / h, d0, y0])

    def derivative_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact largest ``|y'|`` and ``|y''|`` of each coordinate over the whole curve, each (d,).

        On a piece ``y'`` is a quadratic (its extreme at an end or at its
        vertex) and ``y''`` is linear (its extreme at an end).
        """
        h = self.h[:, None]
        y0, y1, d0, d1 = self.y[:-1], self.y[1:], self.d[:-1] * h, self.d[1:] * h
        # y'(t) h = A t^2 + B t + C on t in [0, 1]
        a = 6 * y0 + 3 * d0 - 6 * y1 + 3 * d1
        b = -6 * y0 - 4 * d0 + 6 * y1 - 2 * d1
        c = d0
        cand = [np.abs(c), np.abs(a + b + c)]
        with np.errstate(divide="ignore", invalid="ignore"):
            tv = np.where(a != 0, -b / (2 * a), -1.0)
        inside = (tv > 0) & (tv < 1)
        cand.append(np.where(inside, np.abs(a * tv**2 + b * tv + c), 0.0))
        vel = np.max(np.stack(cand), axis=0) / h
        acc = np.maximum(np.abs(b), np.abs(2 * a + b)) / h**2
        return vel.max(axis=0), acc.max(axis=0)


class SplineCurve:
    """The C2 cubic spline (not-a-knot) through ``y`` at knots ``x``, with the interface of :class:`HermiteCurve`.

    Built and evaluated by the compiled :mod:`.topp` library where it is available (and ``compiled``), else
    by scipy's ``CubicSpline``: the same spline to round-off (tested)."""

    def __init__(self, x: np.ndarray, y: np.ndarray, compiled: bool = True):
        from . import topp

        self.x = np.ascontiguousarray(x, dtype=float)
        self.y = np.ascontiguousarray(y, dtype=float)
        if len(self.x) < 2 or np.any(np.diff(self.x) <= 0):
            raise InputError("knots must increase")
        self._lib = topp.library() if compiled else None
        if self._lib is not None:
            self._c = topp.spline_coefficients(self._lib, self.x, self.y)
        else:
            from scipy.interpolate import CubicSpline

            self._spline = CubicSpline(self.x, self.y)
            self._c = np.ascontiguousarray(self._spline.c)

    @property
    def d(self) -> np.ndarray:
        """The slopes at the knots (M+1, d)."""
        return self(self.x, 1)

    def __call__(self, x, order: int = 0) -> np.ndarray:
        from . import topp

        x = np.atleast_1d(np.asarray(x, dtype=float))
        if self._lib is None:
            return self._spline(x, order)
        if order not in (0, 1, 2, 3):
            raise InputError(f"order must be 0, 1, 2 or 3, got {order}")
        return topp.spline_at(self._lib, self.x, self._c, x, order)

    def ppoly(self) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`HermiteCurve.ppoly` (the spline's own coefficients)."""
        return self.x, self._c

    def largest_magnitude(self) -> float:
        """The exact largest ``|y|`` over the whole curve and every coordinate: on each piece at its ends
        or where its derivative, a quadratic, vanishes inside it (its roots in the form without
        cancellation: a parabola's round-off cubic term is tiny)."""
        from . import topp

        if self._lib is not None:
            return topp.spline_largest(self._lib, self.x, self._c)
        c3, c2, c1, c0 = self._c
        h = np.diff(self.x)[:, None]
        cand = [np.abs(c0), np.abs(((c3 * h + c2) * h + c1) * h + c0)]
        # 3 c3 t^2 + 2 c2 t + c1 = 0 for 0 < t < h (the linear case where c3 = 0)
        qa, qb, qc = 3 * c3, 2 * c2, c1
        disc = qb * qb - 4 * qa * qc
        with np.errstate(divide="ignore", invalid="ignore"):  # the roots without cancellation
            w = -0.5 * (qb + np.copysign(np.sqrt(np.maximum(disc, 0.0)), qb))
            roots = [w / qa, qc / w, -qc / qb]
        real = (qa != 0) & (disc >= 0)
        valid = [real, real & (w != 0), (qa == 0) & (qb != 0)]
        for t, ok in zip(roots, valid, strict=True):
            inside = ok & (t > 0) & (t < h)
            t = np.where(inside, t, 0.0)
            cand.append(np.where(inside, np.abs(((c3 * t + c2) * t + c1) * t + c0), 0.0))
        return float(np.max(cand))


class HermitePath:
    """The curve through configurations (M+1, 2N) at their chord lengths ``s``, for toppra; optionally with cables.

    Its end slopes are the end secants, so that ``q'(s)`` vanishes only at
    interior waypoints where a coordinate turns back (where every coordinate
    does, the path has a stop: :func:`.timing.time_optimal` times the parts
    on either side apart).  With ``smooth`` the curve is the C2 cubic spline
    instead: its ``q''`` is continuous, so the constraints that toppra holds
    at its grid points also hold between them (the shape-preserving curve is
    only C1: its ``q''`` jumps at the waypoints, where toppra's motion on the
    paper's arc was measured 12 % over the acceleration limit), but it may
    overshoot between waypoints: the timing falls back to the
    shape-preserving curve where the spline leaves the box.

    With ``cables`` (a :class:`eqplan.kinematics.cables.CableModel`) the path's
    coordinates are ``(q, L(q))``: 2N angles [rad] then N m cable
    displacements [m].
    """

    def __init__(self, waypoints: np.ndarray, cables=None, smooth: bool = False, curve=None):
        """``curve``: the curve through ``waypoints`` at their chord lengths already built (a
        :class:`SplineCurve` of an earlier ``HermitePath(waypoints, smooth=True)``), used as it is."""
        w = np.asarray(waypoints, dtype=float)
        if curve is not None:
            self.curve = curve
        else:
            # chord-length knots: |q'(s)| ~ 1, which toppra's solver needs (index knots on the
            # paper's arc, 6e-4 rad apart, were measured 'not controllable')
            knots = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(w, axis=0), axis=1))])
            smooth = smooth and len(w) > 2
            self.curve = SplineCurve(knots, w) if smooth else HermiteCurve(knots, w, ends="secant")
        self.cables = cables
        self.angles = w.shape[1]

    def __call__(self, path_positions, order: int = 0) -> np.ndarray:
        scalar = np.ndim(path_positions) == 0
        s = np.atleast_1d(np.asarray(path_positions, dtype=float))
        out = self.curve(s, order)
        if self.cables is not None:
            out = np.hstack([out, self._cables_at(s)[order]])
        return out[0] if scalar else out

    def _cables_at(self, s: np.ndarray):
        """``(L, L', L'')`` at ``s``; toppra asks for the three orders at the same points in turn."""
        cached = getattr(self, "_cache", None)
        if cached is not None and cached[0].shape == s.shape and np.array_equal(cached[0], s):
            return cached[1]
        value = self.cables.along(self.curve(s, 0), self.curve(s, 1), self.curve(s, 2))
        self._cache = (s.copy(), value)
        return value

    @property
    def dof(self) -> int:
        return self.angles + (0 if self.cables is None else self.cables.count)

    @property
    def path_interval(self) -> np.ndarray:
        return np.array([0.0, float(self.curve.x[-1])])

    # the rest of toppra's AbstractGeometricPath, which toppra's code calls (duck-typed: toppra is not
    # imported for the path)
    @property
    def waypoints(self):
        return None

    def eval(self, s):
        return self(s, 0)

    def evald(self, s):
        return self(s, 1)

    def evaldd(self, s):
        return self(s, 2)
