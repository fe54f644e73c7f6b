"""The whole-path smoothing in a scene (:mod:`eqplan.planners.smoothing`): its objective's rows, and
what it promises of the nodes it returns."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import eqplan
from eqplan.motion.timing import time_task
from eqplan.planners.node_solver import NodeSolver
from eqplan.planners.qp import QPOptions
from eqplan.planners.smoothing import REST, START, _operators, smooth_path

from .conftest import ROOT

CLUTTER = ROOT / "problems" / "clutter_arc.toml"


def test_the_motion_rows_are_the_scaled_rates_and_accelerations():
    """Known answers: on a ramp ``q_k = q_0 + c k`` every first difference is ``w1 c`` and every interior
        second difference 0; the ends, at rest, accelerate by ``REST c w2`` (a cubic Hermite piece from
        slope 0 to the chord's slope: ``4 c / T^2``); ``from_start`` adds the first node's row ``START w1 q_0``
    (the caller subtracts the start's).
        Exact to round-off (1e-12 on values of order 10)."""
    nodes, dof, c = 6, 2, np.array([0.3, -0.7])
    w1, w2 = 2.0, 5.0
    q0 = np.array([0.1, 0.2])
    ramp = (q0 + np.arange(nodes)[:, None] * c).reshape(-1)
    rows = (_operators(nodes, dof, False, (w1, w2)) @ ramp).reshape(-1, dof)
    assert rows.shape == (nodes - 1 + nodes, dof)
    np.testing.assert_allclose(rows[: nodes - 1], np.tile(w1 * c, (nodes - 1, 1)), atol=1e-12)
    second = rows[nodes - 1 :]
    np.testing.assert_allclose(second[1:-1], 0.0, atol=1e-12)
    np.testing.assert_allclose(second[0], REST * w2 * c, atol=1e-12)
    np.testing.assert_allclose(second[-1], -REST * w2 * c, atol=1e-12)
    with_start = (_operators(nodes, dof, True, (w1, w2)) @ ramp).reshape(-1, dof)
    np.testing.assert_allclose(with_start[0], START * w1 * q0, atol=1e-12)
    np.testing.assert_allclose(with_start[1:], rows, atol=1e-12)


@pytest.fixture(scope="module")
def clutter_nodes():
    problem = eqplan.load_problem(CLUTTER)
    opts = QPOptions()
    nodes = eqplan.solve(problem, "qp", motion=False).active.reshape(problem.targets.nodes, -1)
    return problem, opts, NodeSolver(problem, opts), nodes


def _shaken(solver, problem, nodes, seed: int) -> np.ndarray:
    """Every interior node pushed by a seeded random 0.03 rad and converged back onto its target, kept where
    it stays collision-free."""
    rng = np.random.default_rng(seed)
    tg, lb, ub = problem.targets, solver.limits.lb, solver.limits.ub
    shaken = nodes.copy()
    for k in range(1, len(nodes) - 1):
        q, ok = solver.converge(
            np.clip(nodes[k] + rng.uniform(-0.03, 0.03, nodes.shape[1]), lb, ub),
            tg.positions[k],
            tg.directions[k],
            (lb, ub),
            posture=False,
            max_iter=100,
            pos_tol=0.5e-12,
            dir_tol=solver.dir_tol * 0.5,
        )[:2]
        if ok and solver.clear.free(q):
            shaken[k] = q
    return shaken


@pytest.mark.parametrize(("seed", "rounds"), [(3, 1), (4, 1), (5, 2)])
def test_smoothing_a_jerky_path_keeps_every_promise(clutter_nodes, seed, rounds):
    """qp's clutter-arc nodes, shaken within the task's null space (:func:`_shaken`), need the task slowed
    more than 1.2x; smoothed, the timing needs no slowing, the merit falls, every moved node is on its
    target to the planner's tolerance (1e-12 m, 1e-10 deg: the tolerance the planner promises), inside the
    box, at least the margin (exactly, with the planner's own check), and the first node is where it was.
    From seeds 3 and 4 the squares alone remove the slowdown; from seed 5 they stall at 7.3x (measured),
    and the second round, the exact extreme rates bounded, removes it."""
    problem, opts, solver, nodes = clutter_nodes
    shaken = _shaken(solver, problem, nodes, seed)
    lb, ub, tg = solver.limits.lb, solver.limits.ub, problem.targets
    assert time_task(shaken, problem.node_time, problem.motion).slowdown > 1.2
    with warnings.catch_warnings():  # Clarabel ends short of its tolerances on seed 3: logged, not warned
        warnings.simplefilter("error")
        out, info = smooth_path(problem, solver, shaken, opts)
    assert info["merit_after"] < info["merit_before"]
    assert ("rate_iterations" in info) == (rounds == 2)
    assert info["slowdown_after"] <= 1.0
    assert time_task(out, problem.node_time, problem.motion).slowdown <= 1.0
    np.testing.assert_array_equal(out[0], shaken[0])
    assert np.all(out >= lb) and np.all(out <= ub)
    for k in range(len(out)):
        s = solver.model(out[k], tg.positions[k], tg.directions[k])
        assert s.pos_err <= 1e-12 and np.degrees(s.dir_err) <= 1e-10
        assert solver.clear.nearest(out[k]).clearance >= problem.scene.margin


def test_the_stacked_blocks_are_the_dense_sum_of_the_blocks():
    """The smoothing QP's sparse rows: blocks ``(first row, node, (r, n) block)`` placed at columns
    ``node * n`` and added where they share rows, against the same sum in a dense array: equal where an
    entry has one block, and to 1e-13 where blocks share it (scipy adds duplicates in its own order:
    at most 40 normal terms, a few ulp of their sum; measured 1.8e-15)."""
    from eqplan.planners.smoothing import _stacked

    rng = np.random.default_rng(21)
    for _ in range(30):
        n, nodes = int(rng.integers(2, 13)), int(rng.integers(1, 20))
        parts, height = [], 0
        for _ in range(int(rng.integers(1, 40))):
            r, k = int(rng.integers(1, 6)), int(rng.integers(0, nodes))
            r0 = int(rng.integers(0, height + 1))  # at the end or over rows already used
            parts.append((r0, k, rng.normal(size=(r, n))))
            height = max(height, r0 + r)
        dense = np.zeros((height, nodes * n))
        for r0, k, block in parts:
            dense[r0 : r0 + len(block), k * n : (k + 1) * n] += block
        np.testing.assert_allclose(_stacked(parts, height, n, nodes * n).toarray(), dense, rtol=0, atol=1e-13)
        alone = np.zeros_like(dense)
        for r0, k, block in parts:
            alone[r0 : r0 + len(block), k * n : (k + 1) * n] += 1
        single = alone == 1  # entries of one block: that block's value exactly
        np.testing.assert_array_equal(_stacked(parts, height, n, nodes * n).toarray()[single], dense[single])
