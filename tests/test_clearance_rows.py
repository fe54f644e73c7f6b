"""nlp's clearance rows computed numerically (:mod:`eqplan.constraints.clearance_rows`) against CasADi's
own derivatives of the same rows written symbolically (:meth:`BodyClearance.symbolic`), against finite
differences, and assembled into the program's Jacobian and Hessian as CasADi assembles them."""

import casadi as ca
import numpy as np
import pytest

import eqplan
from eqplan.constraints.clearance import BodyClearance
from eqplan.constraints.clearance_rows import PairRows
from eqplan.kinematics.directions import tangent_basis
from eqplan.planners import nlp


@pytest.fixture(scope="module")
def scene_problem():
    """A 3 x 4 arm beside one obstacle of each kind, with self-collision: every kernel has pairs."""
    data = {
        "arm": {"segments": 3, "joints_per_segment": 4, "link_length": 0.08, "joint_limit_deg": 20.0}
        | {"link_radius": 0.01},
        "task": {
            "kind": "waypoints",
            "points": [[0.1, 0.05, 0.9], [0.12, 0.0, 0.88], [0.1, -0.05, 0.9]],
            "direction": [0.2, 0.0, 1.0],
            "node_time": 0.1,
        },
        "scene": {
            "margin": 0.01,
            "self_collision": True,
            "obstacles": [
                {"kind": "sphere", "center": [0.2, 0.0, 0.5], "radius": 0.05},
                {"kind": "capsule", "a": [-0.2, 0.1, 0.2], "b": [-0.15, -0.1, 0.7], "radius": 0.03},
                {"kind": "box", "center": [0.0, 0.25, 0.6], "size": [0.1, 0.05, 0.2], "rpy_deg": [10, 20, 30]},
                {"kind": "halfspace", "point": [0.0, 0.0, -0.05], "normal": [0.1, 0.0, 1.0]},
            ],
        },
    }
    return eqplan.problem.problem_from_dict(data, name="every kind")


def _configurations(problem, seed: int) -> np.ndarray:
    """(nodes, 2N) random angles within the box."""
    arm = problem.arm
    rng = np.random.default_rng(seed)
    return rng.uniform(-arm.joint_limit, arm.joint_limit, (problem.targets.nodes, arm.dof))


def _every_pair(body: BodyClearance, x: np.ndarray) -> list:
    """Every pair at every node (nothing is far within 10 m)."""
    return [body.near(q, 10.0) for q in x]


def _symbolic(body: BodyClearance, near: list, dof: int):
    """CasADi's rows of ``near`` at each node, their Jacobian and the per-node Hessians of ``lam . rows``:
    a Function of one node's angles and multipliers, per node."""
    out = []
    for pairs in near:
        q = ca.MX.sym("q", dof)
        rows = body.symbolic(q, pairs)
        lam = ca.MX.sym("lam", rows.shape[0])
        hess = ca.hessian(ca.dot(lam, rows), q)[0]
        out.append(ca.Function("rows", [q, lam], [rows, ca.jacobian(rows, q), hess]))
    return out


def test_rows_values_gradients_and_hessians_are_casadis(scene_problem):
    """Same rows as the symbolic form: values to 1e-12 m (the same kernel expressions, compiled against
    CasADi's VM: round-off), gradients to 1e-10 m/rad and the Hessians of a random ``lam . rows`` to
    1e-9 of their largest entry (the chain rule summed in another order)."""
    body = BodyClearance(scene_problem)
    x = _configurations(scene_problem, 3)
    near = _every_pair(body, x)
    kernels = {p.kernel for pairs in near for p in pairs}
    assert kernels == {"segment_segment", "segment_box", "segment_halfspace"}
    assert any(p.self for pairs in near for p in pairs)
    rows = PairRows(body, near)
    lam = np.random.default_rng(5).normal(size=rows.count)
    values, grads, hess = rows.evaluate(x, lam)
    at = 0
    for k, f in enumerate(_symbolic(body, near, scene_problem.arm.dof)):
        n = f.size1_out(0)
        v, j, h = (np.asarray(o) for o in f(x[k], lam[at : at + n]))
        assert np.abs(values[at : at + n] - v.ravel()).max() <= 1e-12
        assert np.abs(grads[at : at + n] - j).max() <= 1e-10
        assert np.abs(hess[k] - h).max() <= 1e-9 * max(1.0, np.abs(h).max())
        at += n
    assert at == rows.count


def test_one_call_for_the_nodes_bodies_is_the_models_calls_to_the_bit(scene_problem):
    """The busy nodes' joint centres and Jacobians in one compiled call (the clearance library calls the
    body model's own build per node) are :class:`~eqplan.kinematics.body.BodyModel`'s calls one by one,
    bit for bit; and the rows, gradients and Hessians with it are those of the Python loop over the
    nodes (the fallback without a compiler)."""
    from eqplan.constraints.compiled_clearance import library_of
    from eqplan.kinematics.body import body_model

    body = BodyClearance(scene_problem)
    x = _configurations(scene_problem, 12)
    model = body_model(scene_problem.arm)
    v = library_of(scene_problem.arm).bodies(x)
    n3 = 3 * model.count
    for k, q in enumerate(x):
        centres, jac = model(q)
        assert np.array_equal(v[k, :n3].reshape(model.count, 3), centres)
        assert np.array_equal(v[k, n3:].reshape(model.dof, n3).T.reshape(model.count, 3, model.dof), jac)
    near = _every_pair(body, x)
    rows, loop = PairRows(body, near), PairRows(body, near)
    loop._library = None
    lam = np.random.default_rng(3).uniform(-1, 1, rows.count)
    for a, b in zip(rows.evaluate(x, lam), loop.evaluate(x, lam), strict=True):
        assert np.array_equal(a, b)
    assert np.array_equal(rows.evaluate(x + 1e-3, gradients=False)[0], loop.evaluate(x + 1e-3, gradients=False)[0])


@pytest.mark.parametrize("rows", [1, 8, 13, 130])
def test_a_column_maps_chunks_in_one_call_are_its_python_loops_to_the_bit(rows):
    """:class:`~eqplan.constraints.distance.ColumnMap` through :c:func:`eq_map_rows` (whole chunks, the
    last padded with zeros) against its loop over the chunks from Python, for each kernel's curvature
    (8 columns) and distance (64): the same compiled map, so the same values to the bit."""
    from eqplan.constraints.clearance_rows import pair_curvature
    from eqplan.constraints.distance import KERNELS, pair_kernel

    rng = np.random.default_rng(rows)
    for name in KERNELS:
        for m in (pair_curvature(name)._map, pair_kernel(name)._map):
            assert m._rows is not None
            x = rng.uniform(-1, 1, (rows, m.width))
            one = m(x)
            rows_call, m._rows = m._rows, None
            try:
                loop = m(x)
            finally:
                m._rows = rows_call
            assert one.shape == (rows, m.out) and np.array_equal(one, loop)


def test_values_alone_are_the_curvatures_values_to_the_bit(scene_problem):
    """The values alone (IPOPT's ``g``: the distance kernels without their Hessians) are the values that
    the Jacobian's and Hessian's evaluation gives, bit for bit, on every kernel: the same expressions
    and the same joint centres; and a values-only call at a point the curvature was kept for reads it."""
    body = BodyClearance(scene_problem)
    x = _configurations(scene_problem, 11)
    near = _every_pair(body, x)
    alone = PairRows(body, near).evaluate(x, gradients=False)
    assert alone[1] is None and alone[2] is None
    rows = PairRows(body, near)
    values = rows.evaluate(x, np.ones(rows.count))[0]
    assert {g[0] for g in rows.groups} == {"segment_segment", "segment_box", "segment_halfspace"}
    assert np.array_equal(alone[0], values)
    assert np.array_equal(rows.evaluate(x, gradients=False)[0], values)
    other = rows.evaluate(x + 1e-3, gradients=False)[0]  # a new point: not the kept curvature's values
    assert np.abs(other - values).max() > 1e-6


def test_rows_derivatives_are_the_finite_differences(scene_problem):
    """Central differences (step 1e-6 rad) of the rows give their gradients, and of ``lam . gradients`` the
    Hessians, to 1e-6 of the largest entry: truncation ~h^2 and round-off ~1e-16/h, far below it; a kink
    of a distance (a clamp or a change of the nearest candidate) within 1e-6 rad would break it, which
    these seeded configurations do not have."""
    body = BodyClearance(scene_problem)
    x = _configurations(scene_problem, 8)
    rows = PairRows(body, _every_pair(body, x))
    lam = np.random.default_rng(6).normal(size=rows.count)
    values, grads, hess = rows.evaluate(x, lam)
    h = 1e-6
    for k in range(len(x)):
        mine = rows.row_nodes == k
        for i in range(x.shape[1]):
            up, down = x.copy(), x.copy()
            up[k, i] += h
            down[k, i] -= h
            v_up, g_up, _ = rows.evaluate(up)
            v_down, g_down, _ = rows.evaluate(down)
            fd = (v_up - v_down)[mine] / (2 * h)
            assert np.abs(fd - grads[mine, i]).max() <= 1e-6 * max(1.0, np.abs(grads).max())
            fd_h = lam[mine] @ (g_up - g_down)[mine] / (2 * h)
            assert np.abs(fd_h - hess[k][i]).max() <= 1e-6 * max(1.0, np.abs(hess).max())
    assert np.all(values == rows.evaluate(x, gradients=False)[0])


def test_the_programs_jacobian_and_hessian_are_casadis_of_the_symbolic_program(scene_problem):
    """The program with numeric rows (the scene-free program's rows, then the clearance rows) gives the
    same ``g``, Jacobian and upper-triangular Lagrangian Hessian as CasADi derives for the same program
    written symbolically: to 1e-12 and 1e-9 of the largest entry (round-off of other summation orders)."""
    problem, opts = scene_problem, nlp.NLPOptions()
    arm, tg = problem.arm, problem.targets
    body = BodyClearance(problem)
    x = _configurations(problem, 11)
    near = _every_pair(body, x)
    _, _, form = nlp._make(problem, opts, (body, near))
    _, jac_cb, hess_cb = form["callbacks"]
    free = nlp._build(problem, opts)[0]
    f_fun, g_fun = free.get_function("nlp_f"), free.get_function("nlp_g")
    nx, npar = f_fun.size1_in(0), f_fun.size1_in(1)
    xs, ps = ca.MX.sym("x", nx), ca.MX.sym("p", npar)
    qs = ca.reshape(xs[: tg.nodes * arm.dof], arm.dof, tg.nodes)
    rows = ca.vertcat(*(body.symbolic(qs[:, k], pairs) for k, pairs in enumerate(near)))
    g = ca.vertcat(g_fun(xs, ps), rows)
    lf, lg = ca.MX.sym("lf"), ca.MX.sym("lg", g.shape[0])
    ref_jac = ca.Function("ref_jac_g", [xs, ps], [g, ca.jacobian(g, xs)])
    ref_hess = ca.Function(
        "ref_hess_l", [xs, ps, lf, lg], [ca.triu(ca.hessian(lf * f_fun(xs, ps) + ca.dot(lg, g), xs)[0])]
    )

    par = np.zeros((12 + arm.dof, tg.nodes))  # the parameters as nlp sets them: targets, bases, start
    par[0:3], par[3:6] = tg.positions.T, tg.directions.T
    for k in range(tg.nodes):
        par[6:12, k] = tangent_basis(tg.directions[k]).reshape(-1, order="F")
    par[12:, 0] = problem.start.reshape(-1)
    p = par.reshape(-1, order="F")
    xv = x.reshape(-1)
    lam = np.random.default_rng(12).normal(size=g.shape[0])

    def dense(m):
        return np.asarray(ca.densify(m))

    g_mine, j_mine = jac_cb(xv, p)
    g_ref, j_ref = ref_jac(xv, p)
    assert np.abs(dense(g_mine) - dense(g_ref)).max() <= 1e-12 * max(1.0, np.abs(dense(g_ref)).max())
    assert np.abs(dense(j_mine) - dense(j_ref)).max() <= 1e-9 * max(1.0, np.abs(dense(j_ref)).max())
    h_mine, h_ref = dense(hess_cb(xv, p, 0.7, lam)), dense(ref_hess(xv, p, 0.7, lam))
    assert np.abs(h_mine - h_ref).max() <= 1e-9 * max(1.0, np.abs(h_ref).max())
    assert np.all(np.tril(h_mine, -1) == 0)  # IPOPT's convention: the upper triangle only
