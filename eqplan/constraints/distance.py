"""Exact distances between a link and each kind of set, written once in CasADi.

Each kernel is a CasADi Function of one pair's geometry, returning the
distance and its gradient with respect to the link's end points (and the
other link's, for a pair of links):

* :func:`segment_segment` (a link against another link, a capsule's axis, or a
  sphere's centre as a segment of length 0): the clamped interior solution
  and the four ends against the other segment are the candidates, the least
  distance wins;
* :func:`segment_box`: the squared distance of ``a + t (b - a)`` to a box is
  convex and piecewise quadratic in ``t``, its pieces bounded where a
  coordinate crosses a face plane.  Its minimum over ``[0, 1]`` is at an
  end, at a crossing, or at the minimiser of the quadratic of one of the 27
  face patterns (below, inside or above on each axis): 35 candidates, the
  least distance wins;
* :func:`segment_halfspace`: the signed distance of the link's lower end.

The same expressions are what ``qp`` linearises (compiled and mapped over
many pairs, :class:`PairKernel`) and what ``nlp`` constrains (symbolically);
:mod:`eqplan.scene` measures the plans with its own, independent numpy
implementation, and the tests compare both with coal.

Gradients: a distance between convex sets is differentiable wherever it is
positive (envelope theorem); the derivative of the winning candidate is
that gradient.  ``sqrt(|v|^2 + TINY)`` keeps the derivative finite at a
contact, where no planner goes (the value changes by 1e-150 m).
"""

from __future__ import annotations

import itertools
import threading

import casadi as ca
import numpy as np

from ..kinematics.evaluate import FastFunction, compiled

TINY = 1e-300


def _clamp01(x):
    return ca.fmin(ca.fmax(x, 0.0), 1.0)


def _safe(v):
    """``v`` where positive, else 1 (the quotient is then discarded)."""
    return ca.if_else(v > 0, v, 1.0)


def _norm(v):
    return ca.sqrt(ca.sumsqr(v) + TINY)


def _segment_segment_sx(p1, q1, p2, q2):
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = ca.dot(d1, d1), ca.dot(d2, d2), ca.dot(d2, r)
    c, b = ca.dot(d1, r), ca.dot(d1, d2)
    denom = a * e - b * b
    s = ca.if_else(denom > 1e-300, _clamp01((b * f - c * e) / _safe(denom)), 0.0)
    t = _clamp01(ca.if_else(e > 0, (b * s + f) / _safe(e), 0.0))
    s = _clamp01(ca.if_else(a > 0, (b * t - c) / _safe(a), 0.0))
    out = []
    for ss in (s, 0.0, 1.0):  # s fixed: the best t
        w = p1 + ss * d1
        tt = _clamp01(ca.if_else(e > 0, ca.dot(w - p2, d2) / _safe(e), 0.0))
        out.append(_norm(w - (p2 + tt * d2)))
    for tt in (0.0, 1.0):  # t at an end: the best s
        w = p2 + tt * d2
        ss = _clamp01(ca.if_else(a > 0, ca.dot(w - p1, d1) / _safe(a), 0.0))
        out.append(_norm(p1 + ss * d1 - w))
    return ca.mmin(ca.vertcat(*out))


def _segment_box_sx(a, b, centre, rot, half):
    la, ld = rot.T @ (a - centre), rot.T @ (b - a)  # in the box's axes
    ts = [0.0, 1.0]
    for i in range(3):
        for side in (1.0, -1.0):
            cross = (side * half[i] - la[i]) / ca.if_else(ld[i] != 0, ld[i], 1.0)
            ts.append(ca.if_else(ld[i] != 0, _clamp01(cross), 0.0))
    for pattern in itertools.product((-1.0, 0.0, 1.0), repeat=3):
        active = [i for i in range(3) if pattern[i] != 0]
        if not active:
            continue
        num = -sum(ld[i] * (la[i] - pattern[i] * half[i]) for i in active)
        den = sum(ld[i] ** 2 for i in active)
        ts.append(ca.if_else(den > 0, _clamp01(num / _safe(den)), 0.0))
    out = []
    for t in ts:
        x = la + t * ld
        out.append(_norm(x - ca.fmin(ca.fmax(x, -half), half)))
    return ca.mmin(ca.vertcat(*out))


def _segment_halfspace_sx(a, b, point, normal):
    return ca.fmin(ca.dot(a - point, normal), ca.dot(b - point, normal))


def _kernel(name, build, points: int, params: int) -> ca.Function:
    """``f(x) -> [distance, d distance / d points]`` with ``x = (points 3 each, params)``."""
    x = ca.SX.sym("x", 3 * points + params)
    pts = [x[3 * i : 3 * i + 3] for i in range(points)]
    d = build(pts, x[3 * points :])
    return ca.Function(name, [x], [ca.vertcat(d, ca.gradient(d, x[: 3 * points]))])


def segment_segment() -> ca.Function:
    """``x = (p1, q1, p2, q2)`` (12): the distance between segments ``p1 q1`` and ``p2 q2`` and its gradient (12)."""
    return _kernel("segment_segment", lambda p, _: _segment_segment_sx(*p), 4, 0)


def segment_box() -> ca.Function:
    """``x = (a, b, centre, vec(R), half sizes)`` (21): distance of link ``a b`` to a box, and its gradient (6)."""
    return _kernel(
        "segment_box", lambda p, g: _segment_box_sx(p[0], p[1], g[0:3], ca.reshape(g[3:12], 3, 3), g[12:15]), 2, 15
    )


def segment_halfspace() -> ca.Function:
    """``x = (a, b, point, unit normal)`` (12): signed distance of link ``a b`` to a halfspace, and its gradient (6)."""
    return _kernel("segment_halfspace", lambda p, g: _segment_halfspace_sx(p[0], p[1], g[0:3], g[3:6]), 2, 6)


#: The kernels by name: (builder, points, parameters).
KERNELS = {
    "segment_segment": (segment_segment, 4, 0),
    "segment_box": (segment_box, 2, 15),
    "segment_halfspace": (segment_halfspace, 2, 6),
}

#: Pairs per call of a compiled kernel map.
COLUMNS = 64


class ColumnMap:
    """A one-input CasADi Function of one row, compiled as a map over ``columns`` rows (default
    :data:`COLUMNS`); ``__call__(x)`` on (B, nnz_in) rows for any B (padded to whole maps), (B, nnz_out)
    out.  Thread-safe (per-thread buffers, :class:`FastFunction`).

    The chunks of a call go through the map in one C call (:c:func:`eq_map_rows` of
    :mod:`.compiled_clearance`'s library, calling the map's own build: the same values to the bit),
    not one Python iteration each (about 10 us a chunk); the loop in Python stays the fallback."""

    def __init__(self, f: ca.Function, columns: int = COLUMNS):
        self.width, self.out, self.columns = f.nnz_in(0), f.nnz_out(0), columns
        x = ca.MX.sym("x", self.width, columns)  # MX: the map stays a loop in C
        name = f.name() + ("_map" if columns == COLUMNS else f"_map{columns}")
        mapped = ca.Function(name, [x], [f.map(columns, "serial")(x)])
        self._fast = FastFunction(compiled(mapped))
        from .compiled_clearance import map_rows  # (that module imports this one)

        self._rows = map_rows(mapped)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        rows, columns = len(x), self.columns
        if self._rows is not None and rows:
            return self._rows(np.ascontiguousarray(x, dtype=float).reshape(rows, self.width), self.out)
        out = np.empty((rows, self.out))
        for start in range(0, rows, columns):
            stop = min(start + columns, rows)
            chunk = np.zeros((columns, self.width))
            chunk[: stop - start] = x[start:stop]
            out[start:stop] = self._fast(chunk.reshape(-1))[0].reshape(columns, self.out)[: stop - start]
        return out


class PairKernel:
    """A kernel compiled and mapped over :data:`COLUMNS` pairs; ``__call__(X)`` for any number of rows.

    Thread-safe (per-thread buffers, :class:`FastFunction`).
    """

    def __init__(self, name: str):
        build, self.points, params = KERNELS[name]
        self.function = build()
        x1 = self.function.sx_in(0)
        self.value = ca.Function(name + "_value", [x1], [self.function(x1)[0]])
        """The distance alone, for symbolic use (``nlp``)."""
        self.width = 3 * self.points + params
        self.out = 1 + 3 * self.points
        self._map = ColumnMap(self.function)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """x: (P, width) pair rows.  Returns (P, 1 + 3 points): distance, then its gradient."""
        return self._map(x)


_kernels: dict[str, PairKernel] = {}
_lock = threading.Lock()


def pair_kernel(name: str) -> PairKernel:
    """The compiled :class:`PairKernel` ``name``, built once per process."""
    try:
        return _kernels[name]
    except KeyError:
        with _lock:
            if name not in _kernels:
                _kernels[name] = PairKernel(name)
            return _kernels[name]
