"""``nlp``'s program with numeric rows after its own: a built IPOPT program and
:class:`~eqplan.constraints.clearance_rows.PairRows` joined without deriving anything symbolically.

:func:`joined` takes a program CasADi has built (its ``nlp_f``, ``nlp_g``, ``nlp_grad_f``,
``nlp_jac_g`` and ``nlp_hess_l`` functions, generated once) and gives the same program with the rows
appended to ``g``: IPOPT's ``jac_g`` and ``hess_lag`` are the program's own functions with the rows'
gradients and per-node Hessian blocks added (CasADi callbacks: Python around compiled calls).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..constraints.clearance_rows import PairRows


def _angles(rows: PairRows, x) -> np.ndarray:
    """The nodes' angles (nodes, 2N) among the decision variables ``x`` (the first ``nodes x 2N``)."""
    return np.asarray(x).reshape(-1)[: rows.nodes * rows.arm.dof].reshape(rows.nodes, -1)


def _row_sparsity(rows: PairRows, nx: int) -> tuple[ca.Sparsity, np.ndarray]:
    """The sparsity of the rows' Jacobian (each row: its node's 2N angles) and the order that takes their
    gradients, row by row, to its nonzeros (column-major)."""
    dof = rows.arm.dof
    r = np.repeat(np.arange(rows.count), dof)
    c = (rows.row_nodes[:, None] * dof + np.arange(dof)).reshape(-1)
    return ca.Sparsity.triplet(rows.count, nx, r.tolist(), c.tolist()), np.lexsort((r, c))


class _RowValues(ca.Callback):
    """``x -> `` the clearance rows of :class:`~eqplan.constraints.clearance_rows.PairRows` (the decision
    variables' first ``nodes x 2N`` are the nodes' angles)."""

    def __init__(self, rows: PairRows, nx: int):
        ca.Callback.__init__(self)
        self.rows, self.nx = rows, nx
        self.construct("clearance_rows", {})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.nx, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.rows.count, 1)

    def eval(self, arg):
        values, _, _ = self.rows.evaluate(_angles(self.rows, arg[0]), gradients=False)
        return [ca.DM(values)]

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jacobian = _RowJacobian(name, self.rows, self.nx, opts)  # kept: CasADi holds no Python reference
        return self._jacobian


class _RowJacobian(ca.Callback):
    """``(x, rows) -> d rows / dx`` (:class:`_RowValues`'s Jacobian, for CasADi's own derivative passes)."""

    def __init__(self, name, rows: PairRows, nx: int, opts):
        ca.Callback.__init__(self)
        self.rows, self.nx = rows, nx
        self.sparsity, self.order = _row_sparsity(rows, nx)
        self.construct(name, opts)

    def get_n_in(self):
        return 2

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.nx, 1) if i == 0 else ca.Sparsity.dense(self.rows.count, 1)

    def get_sparsity_out(self, i):
        return self.sparsity

    def eval(self, arg):
        _, grads, _ = self.rows.evaluate(_angles(self.rows, arg[0]))
        return [ca.DM(self.sparsity, grads.reshape(-1)[self.order])]


class _JacobianG(ca.Callback):
    """``(x, p) -> (g, dg/dx)`` of the scene-free program's rows (its own function) and the clearance rows
    after them."""

    def __init__(self, rows: PairRows, free: ca.Function):
        ca.Callback.__init__(self)
        self.rows, self.free = rows, free
        self.clear, self.order = _row_sparsity(rows, free.size2_out(1))
        self.construct("clearance_jac_g", {})

    def get_n_in(self):
        return 2

    def get_n_out(self):
        return 2

    def get_sparsity_in(self, i):
        return self.free.sparsity_in(i)

    def get_sparsity_out(self, i):
        if i == 0:
            return ca.Sparsity.dense(self.free.size1_out(0) + self.rows.count, 1)
        return ca.vertcat(self.free.sparsity_out(1), self.clear)

    def eval(self, arg):
        g, jac = self.free(arg[0], arg[1])
        values, grads, _ = self.rows.evaluate(_angles(self.rows, arg[0]))
        return [ca.vertcat(g, ca.DM(values)), ca.vertcat(jac, ca.DM(self.clear, grads.reshape(-1)[self.order]))]


class _HessianL(ca.Callback):
    """``(x, p, lam_f, lam_g) -> `` the upper triangle of the Lagrangian's Hessian: the scene-free
    program's (its own function) and the clearance rows' per-node blocks."""

    def __init__(self, rows: PairRows, free: ca.Function, free_rows: int):
        ca.Callback.__init__(self)
        self.rows, self.free, self.free_rows = rows, free, free_rows
        dof, nx = rows.arm.dof, free.size1_out(0)
        a, b = np.triu_indices(dof)
        self.nodes = np.unique(rows.row_nodes)
        r = (self.nodes[:, None] * dof + a).reshape(-1)
        c = (self.nodes[:, None] * dof + b).reshape(-1)
        self.blocks = ca.Sparsity.triplet(nx, nx, r.tolist(), c.tolist())
        self.order = np.lexsort((r, c))
        self.triu = (a, b)
        self.out = free.sparsity_out(0) + self.blocks
        self.construct("clearance_hess_lag", {})

    def get_n_in(self):
        return 4

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        if i == 3:
            return ca.Sparsity.dense(self.free_rows + self.rows.count, 1)
        return self.free.sparsity_in(i)

    def get_sparsity_out(self, i):
        return self.out

    def eval(self, arg):
        lam = np.asarray(arg[3]).reshape(-1)
        hess = self.free(arg[0], arg[1], arg[2], arg[3][: self.free_rows])
        _, _, blocks = self.rows.evaluate(_angles(self.rows, arg[0]), lam[self.free_rows :])
        values = blocks[self.nodes][:, self.triu[0], self.triu[1]].reshape(-1)[self.order]
        return [ca.project(hess + ca.DM(self.blocks, values), self.out)]


def joined(free: ca.Function, rows: PairRows, options: dict) -> tuple[ca.Function, tuple]:
    """The program ``free`` (a built ``nlpsol``) with ``rows`` after its constraints, as an IPOPT
    ``nlpsol`` of the same variables and parameters with ``options``; and the callbacks it calls, which
    the caller keeps as long as the program (CasADi holds no reference to them)."""
    f_fun, g_fun = free.get_function("nlp_f"), free.get_function("nlp_g")
    nx, npar = f_fun.size1_in(0), f_fun.size1_in(1)
    x, p = ca.MX.sym("x", nx), ca.MX.sym("p", npar)
    values = _RowValues(rows, nx)
    jac = _JacobianG(rows, free.get_function("nlp_jac_g"))
    hess = _HessianL(rows, free.get_function("nlp_hess_l"), g_fun.size1_out(0))
    nlp = {"x": x, "p": p, "f": f_fun(x, p), "g": ca.vertcat(g_fun(x, p), values(x))}
    derivatives = {"jac_g": jac, "hess_lag": hess, "grad_f": free.get_function("nlp_grad_f")}
    return ca.nlpsol("trajectory", "ipopt", nlp, dict(options, expand=False, **derivatives)), (values, jac, hess)
