"""Automatic Jacobians against central finite differences.

Central differences with step h = 1e-6 rad have truncation error ~h^2 |f'''|
(~1e-12 for an arm of a few metres) and round-off ~1e-16 |f| / h (~1e-10), so
an agreement to 1e-6 relative to the Jacobian's norm (the issue's bound) can
only fail when a derivative is wrong.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from eqplan import Arm
from eqplan.kinematics import evaluate
from eqplan.planners.base import tip_model

from .conftest import random_active

H = 1e-6
REL = 1e-6


def central_difference(f, x):
    cols = []
    for k in range(len(x)):
        dx = np.zeros_like(x)
        dx[k] = H
        cols.append((f(x + dx) - f(x - dx)) / (2 * H))
    return np.stack(cols, axis=-1)


def vee_of(rot_f, x):
    """Angular-velocity Jacobian by differences: column k is vee(dR/dq_k R^T)."""
    r = rot_f(x)
    d = central_difference(lambda y: rot_f(y).reshape(-1), x).reshape(3, 3, -1)
    w = np.einsum("ijk,lj->ilk", d, r)  # dR/dq_k R^T
    return np.stack([w[2, 1], w[0, 2], w[1, 0]])


def assert_close(auto, fd, what):
    err = np.abs(auto - fd).max() / max(np.abs(fd).max(), 1e-300)
    assert err <= REL, f"{what}: relative error {err:.3g}"


@pytest.mark.parametrize(("segments", "joints"), [(1, 1), (2, 3), (3, 4), (5, 6), (4, 7)])
def test_tip_jacobian_active(segments, joints):
    rng = np.random.default_rng(segments * 10 + joints)
    arm = Arm(segments, joints, tuple(rng.uniform(0.05, 0.15, segments)), np.radians(15))
    configs = list(random_active(rng, arm, 4))
    configs.append(np.zeros((segments, 2)))  # the straight arm, where (beta, alpha) is singular
    for active in configs:
        p, r, jp, jw = arm.tip_jacobian(active)
        x = active.reshape(-1)
        pos = lambda y: arm.fk_chain(y.reshape(-1, 2))[:3, 3]  # noqa: E731  (differences on the chain)
        rot = lambda y: arm.fk_chain(y.reshape(-1, 2))[:3, :3]  # noqa: E731
        assert_close(jp, central_difference(pos, x), "dp/dq")
        assert_close(jw, vee_of(rot, x), "angular Jacobian")


def test_planner_task_jacobian():
    """The QP planner's residual Jacobian (6 x 2N) and its J^T J, J^T r."""
    rng = np.random.default_rng(5)
    arm = Arm(3, 5, (0.1, 0.1, 0.08), np.radians(15))
    model = tip_model(arm)
    p_t, a_t = np.array([0.1, 0.0, 1.2]), np.array([0.0, 0.6, 0.8])
    for active in random_active(rng, arm, 4):
        x = active.reshape(-1)
        s = model(x, p_t, a_t)
        fd = central_difference(lambda y: model(y, p_t, a_t).r, x)
        assert_close(s.jac, fd, "task Jacobian")
        np.testing.assert_allclose(s.jtj, s.jac.T @ s.jac, rtol=0, atol=1e-13)
        np.testing.assert_allclose(s.jtr, s.jac.T @ s.r, rtol=0, atol=1e-13)


def test_equivalent_jacobian_paper_coordinates():
    """J_Eq with respect to the paper's (beta, alpha), eqs. 7-12, away from alpha = 0."""
    rng = np.random.default_rng(6)
    arm = Arm(4, 6, (0.1,) * 4, np.radians(15))
    f = arm.paper_jacobian_function
    for _ in range(4):
        e = np.stack([rng.uniform(-np.pi, np.pi, 4), rng.uniform(0.05, 0.35, 4)], axis=-1).reshape(-1)
        p, a, jac = (np.asarray(v) for v in f(e))
        pos = lambda y: np.asarray(f(y)[0]).ravel()  # noqa: E731
        assert_close(jac[:3], central_difference(pos, e), "J_v wrt (beta, alpha)")
        # the angular rows: a's derivative is (angular velocity) x a
        da = central_difference(lambda y: np.asarray(f(y)[1]).ravel(), e)
        assert_close(np.cross(jac[3:].T, a.ravel()).T, da, "J_w wrt (beta, alpha)")


def test_jacobians_finite_at_straight_arm():
    """Reverse-mode derivatives through the straight segment's series stay finite.  The expressions are
    evaluated in CasADi's virtual machine: finiteness is the expression's, and the compiled
    ``tip_jacobian`` is checked against differences by ``test_tip_jacobian_active`` (its compilation here
    cost the cold suite about 4 s for nothing more)."""
    for segments, joints in [(5, 6), (5, 2), (8, 1)]:
        arm = Arm(segments, joints, (0.1,) * segments, np.radians(15))
        f = arm.paper_jacobian_function
        assert np.all(np.isfinite(np.asarray(f(np.zeros(2 * segments))[2])))
        assert np.all(np.isfinite(np.asarray(arm.jacobian_function(np.zeros(2 * segments))[2])))


def assert_program_derivatives(solver, split: int, seed: int, scale: float = 0.2) -> None:
    """IPOPT's gradient, Jacobian and Hessian of ``nlp``'s program ``solver`` (its own ``nlp_grad_f``,
    ``nlp_jac_g`` and ``nlp_hess_l``, assembled from one node's derivatives) equal CasADi's own derivatives
    of the program's ``f`` and ``g`` (the whole graph differentiated and expanded), at a random point
    (the variables before ``split``: angles within ``scale`` rad; after it: tensions of 2-50 N), random
    parameters and multipliers.  Tolerance 1e-12 relative to the largest entry of each block (the
    variables before and after ``split``): the same sums in another order (about 1e-16 each)."""
    import casadi as ca

    f_fun, g_fun = solver.get_function("nlp_f"), solver.get_function("nlp_g")
    nx, npar, ng = f_fun.size1_in(0), f_fun.size1_in(1), g_fun.size1_out(0)
    x, p, lf, lg = ca.MX.sym("x", nx), ca.MX.sym("p", npar), ca.MX.sym("lf"), ca.MX.sym("lg", ng)
    f, g = f_fun(x, p), g_fun(x, p)
    own = [ca.gradient(f, x), ca.jacobian(g, x), ca.triu(ca.hessian(lf * f + ca.dot(lg, g), x)[0])]
    reference = ca.Function("reference", [x, p, lf, lg], own).expand()
    rng = np.random.default_rng(seed)
    xv = np.concatenate([rng.uniform(-scale, scale, split), rng.uniform(2.0, 50.0, nx - split)])
    pv, lfv, lgv = rng.normal(size=npar), 0.7, rng.normal(size=ng)
    mine = (
        solver.get_function("nlp_grad_f")(xv, pv)[1],
        solver.get_function("nlp_jac_g")(xv, pv)[1],
        solver.get_function("nlp_hess_l")(xv, pv, lfv, lgv),
    )
    parts = [slice(0, split), slice(split, None)] if split < nx else [slice(None)]
    for want, got in zip(reference(xv, pv, lfv, lgv), mine, strict=True):
        want, got = np.asarray(ca.densify(want)), np.asarray(ca.densify(got))
        assert got.shape == want.shape
        for r in parts if want.shape[0] == nx else [slice(None)]:
            for c in parts if want.shape[1] == nx else [slice(None)]:
                assert np.abs(got[r, c] - want[r, c]).max() <= 1e-12 * np.abs(want[r, c]).max(), (r, c)


@pytest.mark.parametrize(
    ("segments", "joints", "options", "compiled"),
    [
        (3, 3, {}, False),
        (3, 3, {}, True),
        (3, 3, {"max_rate": 0.5, "limits": "relaxed"}, False),
        (2, 3, {"max_rate": 0.5}, False),
        (2, 3, {"max_rate": 0.5}, True),
    ],
)
def test_nlps_program_has_casadis_own_derivatives(segments, joints, options, compiled, monkeypatch):
    """``nlp``'s program (:func:`eqplan.planners.nlp._mapped_derivatives`): the task as constraints (3 x 3)
    with the rate limit between nodes and the relaxed limit's row, and the task's least squares (2 x 3);
    one node's derivatives in CasADi's VM, and compiled (as for long programs, ``COMPILED_WORK``)."""
    from eqplan.planners import nlp

    from .conftest import make_problem

    names = []
    monkeypatch.setattr(nlp, "compiled", lambda f: names.append(f.name()) or evaluate.compiled(f))
    monkeypatch.setattr(nlp, "COMPILED_WORK", 0 if compiled else math.inf)
    arm = make_problem(segments, joints).arm
    frames = arm.fk_chain(random_active(np.random.default_rng(4), arm, 5, limit=np.radians(10)))
    task = {"kind": "waypoints", "points": frames[:, :3, 3].tolist(), "direction": [0.0, 0.0, 1.0], "node_time": 1.0}
    problem = make_problem(segments, joints, task=task)
    monkeypatch.setattr(nlp, "_solvers", {})  # built here, and not kept for later tests
    solver, bounds, form = nlp._build(problem, nlp.NLPOptions(**options))
    assert form["least_squares"] == (arm.dof < 5) and len(bounds["lbx"]) == 5 * arm.dof
    assert_program_derivatives(solver, 5 * arm.dof, seed=segments)
    assert names == (["node_jac", "node_hess"] if compiled else [])


def test_a_nonlinear_row_between_nodes_expands_nlps_program(monkeypatch):
    """A row between nodes that is not linear (``|q - q_prev|^2 <= 0.01``) would put Hessian blocks across
    two nodes: the program is then expanded whole, and its derivatives are CasADi's own still."""
    import casadi as ca

    import eqplan.constraints as constraints
    from eqplan.constraints import Constraint, Kind
    from eqplan.planners import nlp

    from .conftest import make_problem

    arm = make_problem(3, 3).arm
    frames = arm.fk_chain(random_active(np.random.default_rng(6), arm, 4, limit=np.radians(10)))
    task = {"kind": "waypoints", "points": frames[:, :3, 3].tolist(), "direction": [0.0, 0.0, 1.0], "node_time": 1.0}
    problem = make_problem(3, 3, task=task)

    def step(problem, opts):
        g = lambda q, prev: ca.sumsqr(q - prev)  # noqa: E731
        return Constraint("step", Kind.COUPLED_ROW, g, np.array([-np.inf]), np.array([0.01]), arm.dof, None)

    answers = []
    mapped = nlp._mapped_derivatives
    monkeypatch.setattr(nlp, "_mapped_derivatives", lambda *a: answers.append(mapped(*a)) or answers[-1])
    monkeypatch.setattr(constraints, "BUILDERS", [*constraints.BUILDERS, step])
    monkeypatch.setattr(nlp, "_solvers", {})  # built here, and not kept for later tests
    solver, bounds, _ = nlp._build(problem, nlp.NLPOptions())
    assert answers == [None] and len(bounds["lbg"]) == solver.get_function("nlp_g").size1_out(0)
    assert_program_derivatives(solver, 4 * arm.dof, seed=6)
