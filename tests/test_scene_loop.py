"""qp's compiled converge and search with a scene (nodeloop.c with the clearance of clearance.c) against the
Python loop they replace.

Both take the same steps: the same model, the clearance's damped rows from the same compiled clearance,
DAQP with those rows (two builds: CasADi's, polished on its active set, and the Python package's), the
same halving of a step whose end breaks the margin.  One step therefore agrees to round-off where its QP
is well conditioned; over many steps the null space of a redundant arm amplifies round-off (as for the
box-only loop, tests/test_planners.py), so whole plans are held to the promises instead.  The search's
orchestration in C is compared bit for bit with the same search driven from Python, as without a scene.
"""

from __future__ import annotations

import numpy as np
import pytest

import eqplan
from eqplan.planners.compiled_loop import loop_of
from eqplan.planners.node_solver import LOOP_LIMITS, NodeSolver
from eqplan.planners.qp import QPOptions

from .conftest import ROOT


@pytest.fixture(scope="module")
def window():
    return eqplan.load_problem(ROOT / "problems" / "window.toml")


def test_one_step_with_clearance_rows_is_the_python_loops_step(window):
    """From collision-free starts with pairs near contact, the first Gauss-Newton step in C equals the Python
    loop's to 1e-10 rad.  A damping of 1e-2 keeps each QP's condition number below about 1e4 (|J|^2 of
    order 1), so round-off moves the answer by less than 1e-12; 1e-10 leaves room for the polish's own
    elimination.  The rows bind on some of the starts (their step differs from the box-only step)."""
    opts = QPOptions(damping=1e-2)
    compiled, python = NodeSolver(window, opts), NodeSolver(window, opts)
    python.scene_loop = None
    assert compiled.scene_loop is not None
    tg, rng = window.targets, np.random.default_rng(3)
    lb, ub = compiled.limits.lb, compiled.limits.ub
    kw = dict(pos_tol=1e-9, dir_tol=1e-9, posture=False, max_iter=1)
    compared = binding = 0
    while compared < 8:
        q = rng.uniform(lb, ub)
        if not compiled.clear.free(q) or not len(compiled.clear.rows(q)[1]):
            continue
        a = compiled.converge(q, tg.positions[0], tg.directions[0], (lb, ub), **kw)
        b = python.converge(q, tg.positions[0], tg.directions[0], (lb, ub), **kw)
        np.testing.assert_allclose(a[0], b[0], atol=1e-10, rtol=0)
        assert a[1:3] == b[1:3]
        box = compiled.scene_loop.converge(
            q,
            tg.positions[0],
            tg.directions[0],
            lb,
            ub,
            solves=np.zeros(1, np.intc),
            opts=opts,
            limits=LOOP_LIMITS,
            pos_tol=1e-9,
            dir_tol=1e-9,
            max_iter=1,
        )
        binding += np.abs(box[0] - a[0]).max() > 1e-6
        compared += 1
    assert binding >= 1


@pytest.mark.parametrize("seed", [1, 2])
def test_the_search_in_c_with_a_scene_is_the_search_driven_from_python(window, seed):
    """The whole search of a node in one C call, in a scene (restarts from collision-free draws only), against
    the same search driven from Python one compiled converge at a time: bit for bit the same answer, steps
    and QPs, and the generator left where Python leaves it.  (The clearances computed are counted, not
    compared: the C search keeps its one-configuration cache across its converges, a converge called from
    Python starts its own.)  3 steps per converge and 300 in all, from starts drawn in the box: the
    homotopy stalls and the restarts draw."""
    arm = window.arm
    opts = QPOptions(max_iter=3, search_budget=300, restarts=8)
    tg = window.targets
    results = []
    for in_c in (True, False):
        solver = NodeSolver(window, opts)
        solver.compiled_search = in_c
        rng = np.random.default_rng(seed)
        start = rng.uniform(solver.limits.lb, solver.limits.ub) * 0.3
        drawn_start = rng.bit_generator.state
        before = solver.clear.checks
        bounds = (solver.limits.lb, solver.limits.ub)
        q, ok, steps, ep, ed = solver.search(start, tg.positions[0], tg.directions[0], bounds, rng)
        checks = solver.clear.checks - before
        assert rng.bit_generator.state != drawn_start  # restarts were drawn
        results.append((q, ok, steps, ep, ed, solver.qp_solves, checks, rng.bit_generator.state))
    (qc, *restc, checks_c, state_c), (qp_, *restp, checks_p, state_p) = results
    np.testing.assert_array_equal(qc, qp_)
    assert restc == restp and state_c == state_p
    assert 0 < checks_c <= checks_p and restc[1] >= 3  # the clearance was checked; the homotopy ran
    assert loop_of(arm) is not None


@pytest.mark.parametrize("kind", ["window", "pipes", "clutter_arc"])
def test_a_scene_plan_in_c_keeps_the_python_loops_promises(kind):
    """Whole plans in a scene, the compiled converges against the Python loop: both ok, every node within
    1e-12 m and 1e-10 deg on the chain, in the box, the margin kept at every node and motion row."""
    problem = eqplan.load_problem(ROOT / "problems" / f"{kind}.toml")
    plans = {c: eqplan.solve(problem, "qp", compiled_loop=c) for c in (True, False)}
    assert plans[True].plan.info["compiled_scene"] and not plans[False].plan.info["compiled_scene"]
    for traj in plans.values():
        assert traj.status is eqplan.Status.OK, traj.plan.message
        s = traj.summary
        assert s["max_pos_err_m"] <= 1e-12 and s["max_dir_err_deg"] <= 1e-10
        assert s["max_limit_violation_deg"] == 0
        assert traj.measured.clearance_m.min() >= problem.scene.margin
        assert traj.motion.clearance_m.min() >= problem.scene.margin


def test_without_the_compiled_clearance_the_python_loop_plans_in_the_scene(window):
    """A scene whose clearance has no compiled call (no compiler, EQPLAN_NO_JIT) keeps the Python loop."""
    solver = NodeSolver(window, QPOptions())
    assert solver.scene_loop is not None
    solver.clear.body.compiled = None
    assert solver._scene_loop(window, QPOptions()) is None
    assert NodeSolver(window, QPOptions(compiled_loop=False)).scene_loop is None


def test_the_c_loops_constants_are_the_python_loops():
    """nodeloop.c spells two of the Python loop's constants itself: the halvings of a step whose end breaks
    the margin, and eq_clearance's ROWS mode.  They must agree (a drift would only show as other plans)."""
    import re

    from eqplan.constraints import compiled_clearance
    from eqplan.planners import compiled_loop, node_solver

    source = compiled_loop.SOURCE.read_text()
    assert int(re.search(r"#define HALVINGS (\d+)", source).group(1)) == node_solver.HALVINGS
    assert int(re.search(r"#define CLEARANCE_ROWS (\d+)", source).group(1)) == compiled_clearance.ROWS
