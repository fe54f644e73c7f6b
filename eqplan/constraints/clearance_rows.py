"""``nlp``'s clearance rows evaluated numerically: values, Jacobian and Hessian from compiled pieces.

``nlp`` constrains ``clearance(pair) >= margin`` for the pairs near contact at each node of its guess
(:meth:`~eqplan.constraints.clearance.BodyClearance.near`).  Written as one symbolic expression per
program, IPOPT's exact Hessian had to be derived through every pair's distance and every node's
joint centres by CasADi each time: 4-9 s for a few hundred rows on 101 nodes, more than IPOPT's
solve.  Here the rows of one program are a fixed list of pairs, and their derivatives come from the
chain rule through functions built once per arm and kernel:

* the joint centres ``c(q)`` and their Jacobian ``dc/dq`` (:class:`~eqplan.kinematics.body.BodyModel`);
* each kernel's distance ``d(P)``, its gradient and its Hessian in the pair's points ``P``
  (:mod:`.distance`, the same expressions);
* the second derivative of a weighted sum of joint centres, ``d^2 (W . c(q)) / dq^2``
  (:class:`CentresCurvature`).

The values alone (IPOPT's ``g`` at each trial point of its line search, about twice per iteration) come
from the distance kernels without their Hessians (:func:`~.distance.pair_kernel`, the same expressions:
the same values to the bit): 1.8 ms against 7.5 ms with the curvature that the Jacobian and the
Hessian need, for 1,147 rows on 101 nodes, and 1.7 ms against 3.2 ms for 233.  The joint centres and
their Jacobian at every node with rows come from one compiled call
(:meth:`~eqplan.constraints.compiled_clearance.ClearanceLibrary.bodies`: the body model's own build,
called per node from C, the same values to the bit as the calls from Python, which stay the fallback).

A row is ``r_i(q) = d_i(P_i(q)) - offset_i`` with ``P_i`` the joint centres of its link ends (and of
the other link's, for a pair of links).  Its gradient is ``J_P^T grad d``, and the Hessian of
``sum_i lambda_i r_i`` at one node is ``sum_i lambda_i J_P^T (d^2 d_i) J_P + d^2 (W . c) / dq^2``,
where ``W`` gathers ``lambda_i grad_P d_i`` onto the centres.  These are the exact derivatives of the
same rows as the symbolic form (the tests compare them with CasADi's and with finite differences).
"""

from __future__ import annotations

import threading

import casadi as ca
import numpy as np

from ..kinematics.arm import shared
from ..kinematics.body import body_model, centres_sym
from .clearance import BodyClearance, Pairs, moving_ends
from .compiled_clearance import library_of
from .distance import KERNELS, ColumnMap, pair_kernel

_kernels: dict[str, PairCurvature] = {}
_lock = threading.Lock()


#: Pairs per call of a compiled :class:`PairCurvature` map.  A map computes all its columns, and a
#: kernel's Hessian is costly (segment-box about 15 us a pair): ``nlp``'s rows are often a dozen pairs
#: a kernel, where 8 columns cost 4.3x less than 64 (segment-box, 12 pairs: 243 us against 1039 us a
#: call; segment-segment 54 us against 176 us) and 100 pairs the same (1934 us against 1904 us).
PAIR_COLUMNS = 8


class PairCurvature:
    """A kernel's distance, gradient and Hessian in its points, compiled and mapped over
    :data:`PAIR_COLUMNS` pairs (a :class:`~eqplan.constraints.distance.ColumnMap`).  Thread-safe."""

    def __init__(self, name: str):
        build, self.points, params = KERNELS[name]
        x = ca.SX.sym("x", 3 * self.points + params)
        d = build()(x)[0]
        pts = x[: 3 * self.points]
        hess = ca.densify(ca.hessian(d, pts)[0])
        self._map = ColumnMap(
            ca.Function(name + "_curvature", [x], [ca.vertcat(d, ca.densify(ca.gradient(d, pts)), ca.vec(hess))]),
            PAIR_COLUMNS,
        )

    def __call__(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x: (P, width) pair rows.  Returns the distances (P,), gradients (P, 3 points) and Hessians
        (P, 3 points, 3 points) in the points."""
        k = 3 * self.points
        out = self._map(x)
        return out[:, 0], out[:, 1 : 1 + k], out[:, 1 + k :].reshape(len(x), k, k)


def pair_curvature(name: str) -> PairCurvature:
    """The compiled :class:`PairCurvature` of kernel ``name``, built once per process."""
    try:
        return _kernels[name]
    except KeyError:
        with _lock:
            if name not in _kernels:
                _kernels[name] = PairCurvature(name)
            return _kernels[name]


#: Nodes per call of the compiled map of :class:`CentresCurvature` (a round's nodes with rows are
#: often a few: a wide map would mostly compute padding).
CURVATURE_COLUMNS = 16


class CentresCurvature:
    """``(q, w) -> d^2 (w . c(q)) / dq^2`` (B, 2N, 2N): the curvature of weighted sums of the joint
    centres ``c`` (K x 3) of many flat configurations ``q`` (B, 2N), weights ``w`` (B, K, 3); one
    compiled map.  Thread-safe."""

    def __init__(self, arm):
        self.dof = arm.dof
        q = arm.q_sym
        flat = ca.vec(centres_sym(arm, q).T)  # x0, y0, z0, x1, ...
        w = ca.SX.sym("w", flat.shape[0])
        hess = ca.densify(ca.hessian(ca.dot(w, flat), q)[0])
        f = ca.Function("centres_curvature", [ca.vertcat(q, w)], [ca.vec(hess)])
        self._map = ColumnMap(f, CURVATURE_COLUMNS)

    def __call__(self, q: np.ndarray, w: np.ndarray) -> np.ndarray:
        out = self._map(np.hstack([q, w.reshape(len(q), -1)]))
        return out.reshape(len(q), self.dof, self.dof)  # symmetric: column-major is row-major


def centres_curvature(arm) -> CentresCurvature:
    """The :class:`CentresCurvature` of ``arm``, built once per process."""
    return shared(arm, "centres_curvature", CentresCurvature)


def prepare(body: BodyClearance) -> None:
    """Build (and compile) what the rows of ``body``'s scene need, once per process: the curvature of
    each kernel its pairs use (and the kernel without it, for the values alone) and of the arm's joint
    centres."""
    for kernel in body.kernels:
        pair_curvature(kernel)
        pair_kernel(kernel)
    centres_curvature(body.arm)


class PairRows:
    """The clearance rows of fixed pairs at each node: ``near[k]`` the pairs of node ``k``.

    Rows are in node order, then in the order of each node's pairs (as
    :meth:`BodyClearance.symbolic` writes them).  :meth:`evaluate` takes the
    nodes' flat configurations ``x`` (nodes, 2N).  Not thread-safe (it keeps the
    last configurations' kernel values): one per program.
    """

    def __init__(self, body: BodyClearance, near: list[list[Pairs]]):
        self.arm = body.arm
        self.model = body_model(body.arm)
        self.nodes = len(near)
        groups: dict[str, list] = {}
        row = 0
        for k, pairs in enumerate(near):
            for p in pairs:
                ka, kb = moving_ends(p.kernel, p.link)
                for i in range(len(p.link)):
                    ends = [int(ka[i]), int(kb[i])]
                    if p.self:
                        ends += [int(p.other[i]), int(p.other[i]) + 1]
                        rest = np.zeros(0)
                    else:
                        rest = np.asarray(p.rows[i, 6:], dtype=float)
                    groups.setdefault(p.kernel, []).append((row, k, ends, rest, float(p.offset[i])))
                    row += 1
        self.count = row
        self.row_nodes = np.zeros(self.count, dtype=int)
        self.groups = []
        for kernel, items in groups.items():
            _, points, params = KERNELS[kernel]
            rows = np.array([it[0] for it in items])
            node = np.array([it[1] for it in items])
            # each pair's points: a joint centre of the body (its index), or fixed in its rows (-1: an
            # obstacle's segment ends, for the segment kernel; its parameters follow the points)
            index = np.full((len(items), points), -1)
            fixed = np.zeros((len(items), 3 * points + params))
            for j, (_, _, ends, rest, _) in enumerate(items):
                index[j, : len(ends)] = ends
                fixed[j, 3 * len(ends) :] = rest
            offset = np.array([it[4] for it in items])
            self.groups.append((kernel, rows, node, index, fixed, offset))
            self.row_nodes[rows] = node
        self.busy = np.unique(self.row_nodes)
        """The nodes that have rows."""
        self._last: tuple[bytes, tuple] | None = None
        self._library = library_of(self.arm)  # the body model of all busy nodes in one call (or None)

    def _bodies(self, x: np.ndarray, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """The joint centres (nodes, K, 3) of the busy nodes at ``x`` (the others 0), and with ``jacobian``
        their Jacobian (nodes, K, 3, 2N): the body model's calls, in one compiled call (the same library
        as the calls one by one from Python, the fallback: the same values to the bit)."""
        count, dof, busy = self.model.count, self.arm.dof, self.busy
        centres = np.zeros((self.nodes, count, 3))
        jac = np.zeros((self.nodes, count, 3, dof)) if jacobian else None
        if self._library is None:
            for k in busy:
                c, j = self.model(x[k])
                centres[k] = c
                if jacobian:
                    jac[k] = j
            return centres, jac
        v = self._library.bodies(x[busy])
        n3 = 3 * count
        centres[busy] = v[:, :n3].reshape(len(busy), count, 3)
        if jacobian:  # each node's Jacobian column by column (as BodyModel.__call__ reads it)
            jac[busy] = v[:, n3:].reshape(len(busy), dof, n3).transpose(0, 2, 1).reshape(len(busy), count, 3, dof)
        return centres, jac

    def _inputs(self, centres: np.ndarray) -> list[np.ndarray]:
        """Per group the kernel's input rows (the pairs' points and parameters) at the joint centres
        ``centres`` (nodes, K, 3)."""
        out = []
        for _, _, node, index, fixed, _ in self.groups:
            inputs = fixed.copy()
            for m in range(index.shape[1]):
                on = index[:, m] >= 0
                inputs[on, 3 * m : 3 * m + 3] = centres[node[on], index[on, m]]
            out.append(inputs)
        return out

    def _kernels(self, x: np.ndarray):
        """Per node with rows its joint centres' Jacobian, and per group the kernels' distances, gradients
        and Hessians in the points, at ``x`` (the last ``x``'s kept)."""
        key = x.tobytes()
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        centres, jac = self._bodies(x, jacobian=True)
        out = [pair_curvature(g[0])(inputs) for g, inputs in zip(self.groups, self._inputs(centres), strict=True)]
        self._last = (key, (jac, out))
        return jac, out

    def _rows_of(self, distances: list[np.ndarray]) -> np.ndarray:
        """The rows' values (R,) from each group's distances: ``d - offset``, in row order."""
        values = np.zeros(self.count)
        for (_, rows, _, _, _, offset), d in zip(self.groups, distances, strict=True):
            values[rows] = d - offset
        return values

    def _values(self, x: np.ndarray) -> np.ndarray:
        """The rows' values at ``x``: from the curvature kept for ``x`` if there is one, else from the
        distance kernels alone (the same joint centres and distances, to the bit)."""
        if self._last is not None and self._last[0] == x.tobytes():
            return self._rows_of([d for d, _, _ in self._last[1][1]])
        inputs = self._inputs(self._bodies(x, jacobian=False)[0])  # the same centres as _kernels
        return self._rows_of([pair_kernel(g[0])(i)[:, 0] for g, i in zip(self.groups, inputs, strict=True)])

    def evaluate(self, x, lam=None, gradients: bool = True):
        """``(values (R,), gradients (R, 2N) or None, node Hessians (nodes, 2N, 2N) of sum lam_i r_i or
        None)`` at the flat configurations ``x`` (nodes, 2N)."""
        x = np.ascontiguousarray(x, dtype=float).reshape(self.nodes, -1)
        if not gradients and lam is None:
            return self._values(x), None, None
        jac, kernels = self._kernels(x)
        dof = self.arm.dof
        values = self._rows_of([d for d, _, _ in kernels])
        grads = np.zeros((self.count, dof))
        hess = None if lam is None else np.zeros((self.nodes, dof, dof))
        weights = None if lam is None else np.zeros((self.nodes, self.model.count, 3))
        for (_, rows, node, index, _, _), (_, g, h) in zip(self.groups, kernels, strict=True):
            points = index.shape[1]
            jp = np.zeros((len(rows), 3 * points, dof))  # the points' Jacobian (fixed points: 0)
            for m in range(points):
                on = index[:, m] >= 0
                jp[on, 3 * m : 3 * m + 3] = jac[node[on], index[on, m]]
            grads[rows] = np.einsum("pa,paj->pj", g, jp)
            if lam is not None:
                li = lam[rows]
                np.add.at(hess, node, np.einsum("p,pai,pab,pbj->pij", li, jp, h, jp, optimize=True))
                for m in range(points):
                    on = index[:, m] >= 0
                    np.add.at(weights, (node[on], index[on, m]), li[on, None] * g[on, 3 * m : 3 * m + 3])
        if lam is not None:
            hess[self.busy] += centres_curvature(self.arm)(x[self.busy], weights[self.busy])
        return values, grads, hess
