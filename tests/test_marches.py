"""Whole-task restarts (:mod:`eqplan.planners.marches`): a plan whose smoothed timing still needs slowing
gets its nodes marched again from random starts, and keeps a march that follows the task at its pace."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import eqplan
from eqplan.planners import marches
from eqplan.planners.node_solver import NodeSolver
from eqplan.planners.qp import QPOptions

from .conftest import ROOT

PATH = ROOT / "tests" / "data" / "restart_path.toml"


@pytest.fixture(scope="module")
def problem():
    return eqplan.load_problem(PATH)


def test_without_the_restarts_the_path_needs_slowing(problem, monkeypatch):
    """The reference for the next test, measured independently of the restarts: with none drawn, qp's plan
    of tests/data/restart_path.toml keeps its march from the straight start, whose task timing must be
    slowed (6.0x measured; more than 5x asserted, far above the 1.2x the dense-motion promise allows)."""
    monkeypatch.setattr(marches, "MARCHES", 0)
    traj = eqplan.solve(problem, "qp")
    assert traj.status is eqplan.Status.TOO_FAST
    assert traj.motion.slowdown > 5.0
    assert traj.plan.info["restarts"] == {
        "slowdown_before": traj.motion.slowdown,
        "marches": 0,
        "complete": 0,
        "accepted": False,
    }


@pytest.mark.parametrize("planner", ["qp", "nlp"])
def test_a_march_from_another_start_follows_the_task_at_its_pace(problem, planner):
    """tests/data/restart_path.toml (feasible by construction with no slowing): with the restarts, qp's
    plan, and nlp's from it, is ``ok`` with no slowing at all. Every node is on target on the 2Nn-axis
    chain to the planners' promise (1e-12 m, 1e-10 deg), and every motion row (``control_period`` 0.002 s)
    keeps the margin."""
    traj = eqplan.solve(problem, planner)
    assert traj.status is eqplan.Status.OK, traj.plan.message
    assert traj.motion.slowdown == 1.0
    assert traj.measured.pos_err_m.max() <= 1e-12 and traj.measured.dir_err_deg.max() <= 1e-10
    assert traj.summary["min_clearance_motion_m"] >= problem.scene.margin
    if planner == "qp":
        restarts = traj.plan.info["restarts"]
        assert restarts["accepted"] and restarts["slowdown_before"] > 5.0 and restarts["slowdown_after"] == 1.0


def test_a_march_reaches_every_node_in_turn_or_stops_at_the_first_jump(problem):
    """:func:`marches.march` from the start with no step limit reaches every node: each on target to the
    half tolerances it is asked for (the model's own errors), and keeping the margin (the clearance rows
    hold every iterate, the exact check ends each step). With a step limit of 0 rad every step between
    nodes is a jump: the march stops at node 1."""
    opts = QPOptions()
    solver = NodeSolver(problem, opts)
    tol = dict(pos_tol=opts.pos_tol * 0.5, dir_tol=solver.dir_tol * 0.5)
    tg = problem.targets
    start = problem.start.reshape(-1).astype(float)
    nodes, reached = marches.march(solver, tg, start, opts, tol, np.inf, np.random.default_rng(0))
    assert reached == tg.nodes and nodes.shape == (tg.nodes, problem.arm.dof)
    for k, q in enumerate(nodes):
        e = solver.model(q, tg.positions[k], tg.directions[k])
        assert e.pos_err <= tol["pos_tol"] and e.dir_err <= tol["dir_tol"]
        assert solver.clear.free(q)
    assert marches.march(solver, tg, start, opts, tol, 0.0, np.random.default_rng(0)) == (None, 1)


BACKWARD = ROOT / "tests" / "data" / "backward_path.toml"


@pytest.mark.parametrize("ways", [("forward",), marches.WAYS])
def test_a_march_backward_from_the_last_node_follows_the_task_where_no_forward_one_does(monkeypatch, ways):
    """tests/data/backward_path.toml (feasible by construction with no slowing): every complete march from
    node 0 forward needs the task timing slowed (7.87x or more measured; the plan stays ``too_fast`` at more
    than 5x with the forward marches alone). Marched backward from the last node, the nodes follow the task
    at 1.24x before their smoothing; their first node has no quick approach, so it is sampled, and the plan
    is ``ok`` with no slowing: every node on target on the chain (1e-12 m, 1e-10 deg) and every motion row
    (``control_period`` 0.002 s) over the margin, the sampled approach included."""
    monkeypatch.setattr(marches, "WAYS", ways)
    problem = eqplan.load_problem(BACKWARD)
    traj = eqplan.solve(problem, "qp")
    restarts = traj.plan.info["restarts"]
    assert restarts["slowdown_before"] > 5.0
    if ways == ("forward",):
        assert traj.status is eqplan.Status.TOO_FAST and traj.motion.slowdown > 5.0
        assert restarts["way"] == "forward" and not restarts["accepted"]
        return
    assert traj.status is eqplan.Status.OK, traj.plan.message
    assert traj.motion.slowdown == 1.0
    assert restarts["way"] == "backward" and restarts["sampled_approach"] and restarts["accepted"]
    assert traj.plan.info["approach"]["method"] not in ("straight", "retraction")
    assert traj.measured.pos_err_m.max() <= 1e-12 and traj.measured.dir_err_deg.max() <= 1e-10
    assert traj.summary["min_clearance_motion_m"] >= problem.scene.margin


def test_a_backward_march_whose_sampled_approach_fails_is_not_taken(monkeypatch):
    """With every sampled approach failing (by monkeypatch; the quick ones are real), the backward march
    chosen on tests/data/backward_path.toml has no approach, and no march with a quick one needs less
    slowing than the plan (the forward ones need 7.87x or more against 5.16x): the restarts keep the plan,
    which stays ``too_fast`` (more than 5x), and nothing is smoothed."""
    real = marches.plan_approach

    def no_sampled(*args, sampling=True, **kwargs):
        found = real(*args, sampling=False, **kwargs)
        return found if found.ok or not sampling else dataclasses.replace(found, method="refused", ok=False)

    monkeypatch.setattr(marches, "plan_approach", no_sampled)
    traj = eqplan.solve(eqplan.load_problem(BACKWARD), "qp")
    restarts = traj.plan.info["restarts"]
    assert restarts["way"] == "backward" and restarts["sampled_approach"] is False
    assert not restarts["accepted"] and "slowdown_after" not in restarts
    assert traj.status is eqplan.Status.TOO_FAST and traj.motion.slowdown > 5.0
