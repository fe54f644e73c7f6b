"""Certified connections between two nodes whose executed curve crosses an obstacle
(:mod:`eqplan.planners.connection`, :mod:`eqplan.motion.connections`).

The two nodes here are built so that the straight joint-space line between them sweeps the body through a
sphere (the arm passes straight up, where the sphere sits), while each node keeps the margin: a crossing
that no repair of the nodes removes.  The connection must go around it, and the motion that the robot
executes (every row of a dense ``motion.csv``, measured on the 2Nn-axis chain) must keep the margin."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from eqplan.constraints.clearance import BodyClearance
from eqplan.motion import MotionSettings, build_motion
from eqplan.motion.connections import SUBDIVISION, expand
from eqplan.motion.timing import ExecutedCurve, time_task
from eqplan.planners.approach import check_path, failing_pieces
from eqplan.planners.node_solver import Limits
from eqplan.planners.qp import QPOptions
from eqplan.problem import problem_from_dict
from eqplan.verify import body_clearances

MARGIN = 0.01


def _crossing_problem():
    """A 3 x 2 arm (10 cm links, 15 deg box, 1.5 cm radius) whose two nodes are bent 12 deg per joint to
    either side in pitch, with a 4 cm sphere just above the straight arm's fifth joint centre: at each node
    the body is more than 3 cm clear of it, halfway between them (the straight arm) the body is inside."""
    arm = {"segments": 3, "joints_per_segment": 2, "link_length": 0.1, "joint_limit_deg": 15.0, "link_radius": 0.015}
    q = np.zeros((2, 3, 2))
    q[0, :, 0], q[1, :, 0] = math.radians(12.0), -math.radians(12.0)
    base = problem_from_dict(
        {"arm": arm, "task": {"kind": "waypoints", "points": [[0, 0, 0.6]], "direction": [0, 0, 1], "node_time": 0.1}}
    )
    frames = base.arm.fk_chain(q)
    task = {
        "kind": "waypoints",
        "points": frames[:, :3, 3].tolist(),
        "directions": frames[:, :3, 2].tolist(),
        "node_time": 0.1,
    }
    scene = {"margin": MARGIN, "obstacles": [{"kind": "sphere", "center": [0.0, 0.0, 0.5], "radius": 0.04}]}
    start = {"active_deg": np.degrees(q[0]).tolist()}  # the straight start is inside the sphere
    data = {"arm": arm, "start": start, "task": task, "scene": scene, "motion": {"control_period": 0.002}}
    return problem_from_dict(data, name="crossing"), q.reshape(2, -1)


def test_the_connections_waypoints_are_followed_on_their_lines():
    """:func:`expand`: node ``k`` is waypoint ``index[k]`` at ``k * node_time``; a connection's lines are
    sampled at points on them (passed from rest to rest), so the task curve's shape-preserving slopes
    there are parallel to the line: away from the corners (the parts next to them) the executed curve is
    the line itself (to round-off, 1e-12 rad), and it passes every corner."""
    rng = np.random.default_rng(3)
    nodes = rng.uniform(-0.2, 0.2, (4, 6))
    corners = rng.uniform(-0.2, 0.2, (2, 6))
    w, knots, index = expand(nodes, {1: corners}, 0.1)
    np.testing.assert_array_equal(w[index], nodes)
    np.testing.assert_allclose(knots[index], np.arange(4) * 0.1, rtol=0, atol=1e-15)
    assert len(w) == 4 + 3 * SUBDIVISION - 1
    assert (np.diff(knots) > 0).all()
    curve = ExecutedCurve(nodes, MotionSettings(), 0.1, None, {1: corners})
    line = np.vstack([nodes[1], corners, nodes[2]])
    for j in range(3):  # the middle parts of each of the connection's 3 lines
        a, b = line[j], line[j + 1]
        for part in range(1, SUBDIVISION - 1):
            f = (j * SUBDIVISION + part + np.linspace(0.0, 1.0, 7)) / (3 * SUBDIVISION)
            q = curve.at(np.ones(len(f), dtype=int), f)
            s = (q - a) @ (b - a) / ((b - a) @ (b - a))
            np.testing.assert_allclose(q, a + s[:, None] * (b - a), rtol=0, atol=1e-12)
    for j, c in enumerate(corners, start=1):
        np.testing.assert_allclose(curve.at(np.array([1]), np.array([j / 3])), c[None], rtol=0, atol=1e-12)


def test_a_connection_without_corners_is_the_straight_line():
    """A connection with no corners (the straight line between the nodes is certified, the task curve
    between them was not): between the two nodes the executed curve is that line, except within the parts
    next to the nodes (where the slopes meet the neighbouring pieces'), to round-off (1e-12 rad)."""
    rng = np.random.default_rng(5)
    nodes = rng.uniform(-0.2, 0.2, (3, 4))
    curve = ExecutedCurve(nodes, MotionSettings(), 0.1, None, {1: np.zeros((0, 4))})
    a, b = nodes[1], nodes[2]
    f = np.linspace(1.0, SUBDIVISION - 1.0, 41) / SUBDIVISION
    q = curve.at(np.ones(len(f), dtype=int), f)
    s = (q - a) @ (b - a) / ((b - a) @ (b - a))
    np.testing.assert_allclose(q, a + s[:, None] * (b - a), rtol=0, atol=1e-12)
    assert (np.diff(s) > 0).all() and 0 < s[0] and s[-1] < 1


def test_a_connection_that_rests_at_its_nodes_follows_its_lines_from_them():
    """A connection whose corners begin and end with its nodes: the task curve comes to rest at both nodes
    (velocity 0 at their times, to round-off) and follows the first and last lines from and to them
    exactly (1e-12 rad), the parts next to the nodes included, whatever the neighbouring pieces do."""
    rng = np.random.default_rng(6)
    nodes = rng.uniform(-0.2, 0.2, (4, 4))
    corner = rng.uniform(-0.2, 0.2, (1, 4))
    connection = {1: np.vstack([nodes[1], corner, nodes[2]])}
    timed = time_task(nodes, 0.1, MotionSettings(), None, connection)
    np.testing.assert_allclose(timed.evaluate(timed.passes[[1, 2]])[1], 0.0, rtol=0, atol=1e-12)
    curve = ExecutedCurve(nodes, MotionSettings(), 0.1, None, connection)
    span = 2 * SUBDIVISION + 2  # the rest at each node, and the two lines' parts
    for a, b, first in ((nodes[1], corner[0], 1), (corner[0], nodes[2], SUBDIVISION + 1)):
        parts = range(first, first + SUBDIVISION - 1) if first == 1 else range(first + 1, first + SUBDIVISION)
        f = np.concatenate([(j + np.linspace(0.0, 1.0, 5)) / span for j in parts])
        q = curve.at(np.ones(len(f), dtype=int), f)
        s = (q - a) @ (b - a) / ((b - a) @ (b - a))
        np.testing.assert_allclose(q, a + s[:, None] * (b - a), rtol=0, atol=1e-12)


def test_time_task_passes_the_nodes_at_their_times_with_a_connection():
    """With a connection the task timing still reaches node ``k`` at ``k * node_time * f`` (one common
    stretch ``f``), at the node's angles (1e-12 rad: round-off of the cubic at its knots)."""
    rng = np.random.default_rng(4)
    nodes = rng.uniform(-0.2, 0.2, (5, 4))
    timed = time_task(nodes, 0.1, MotionSettings(), None, {2: rng.uniform(-0.2, 0.2, (3, 4))})
    assert timed.slowdown > 1  # the detour within one node interval breaks the default limits
    np.testing.assert_allclose(timed.passes, np.arange(5) * 0.1 * timed.slowdown, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(timed.evaluate(timed.passes)[0], nodes, rtol=0, atol=1e-12)


def test_a_crossing_between_clear_nodes_gets_a_certified_connection():
    """Without connections the executed curve between the two nodes is not certified (it sweeps the body
    through the sphere); with them it is, and the motion built from it keeps the margin at every row
    (0.002 s apart, measured on the chain), passes both nodes exactly (1e-12 rad) and holds the rate
    limits (the motion's own check, 1e-6 relative)."""
    problem, nodes = _crossing_problem()
    clear = BodyClearance(problem)
    clear.prepare()
    limits = Limits(problem, QPOptions())
    assert all(clear.free(q) for q in nodes)
    mid = body_clearances(problem.arm, problem.scene, np.zeros((1, 3, 2)))[0].clearance
    assert mid < 0  # the straight arm, halfway, is inside the sphere
    plain = check_path(problem, clear, nodes, [], limits)
    assert plain.crossing == [0] and not plain.connections
    checked = check_path(problem, clear, nodes, [], limits, connect=True)
    assert checked.crossing == [] and list(checked.connections) == [0]
    assert checked.info["connections"]["0"]["kept"] is True
    motion = build_motion(problem, nodes.reshape(2, 3, 2), approach=None, connections=checked.connections)
    assert motion.clearance_m.min() >= MARGIN
    rows = motion.active.reshape(len(motion.t), -1)
    np.testing.assert_allclose(rows[motion.node_rows], nodes, rtol=0, atol=1e-12)
    assert motion.info["fd_velocity_ratio"] <= 1 + 1e-6 and motion.info["fd_acceleration_ratio"] <= 1 + 1e-6
    assert motion.info["box_excess_rad"] == 0
    # without the connection the same motion runs through the sphere
    assert build_motion(problem, nodes.reshape(2, 3, 2)).clearance_m.min() < 0


def test_the_fastest_timing_follows_a_connection_too():
    """``timing = "fastest"``: the motion through the connection's waypoints keeps the margin at every row
    too (the connection was certified on the task curve; the fastest curve through the same waypoints is
    certified again here) and passes both nodes."""
    problem, nodes = _crossing_problem()
    clear = BodyClearance(problem)
    clear.prepare()
    checked = check_path(problem, clear, nodes, [], Limits(problem, QPOptions()), connect=True)
    settings = dataclasses.replace(problem.motion, timing="fastest")
    curve = ExecutedCurve(nodes, settings, problem.node_time, problem.arm.joint_limit, checked.connections)
    assert failing_pieces(clear, curve) == []
    motion = build_motion(problem, nodes.reshape(2, 3, 2), settings, connections=checked.connections)
    assert motion.clearance_m.min() >= MARGIN
    np.testing.assert_allclose(motion.active.reshape(len(motion.t), -1)[motion.node_rows], nodes, rtol=0, atol=1e-12)


@pytest.mark.parametrize("planner", ["qp", "nlp"])
def test_the_planners_connect_nodes_that_no_curve_in_the_task_timing_joins(planner):
    """The two targets of :func:`_crossing_problem`: ``qp`` reaches the second node from the first in the
    other homotopy class (the continuation cannot pass the sphere), ``nlp`` too (from the qp seed); both
    join them by a certified connection and report ``too_fast`` (the detour within one node interval needs
    the task slowed, by the factor given), with every node on target (1e-12 m, 1e-10 deg on the chain) and
    every row of the dense motion keeping the margin.  Before connections both were ``collision``."""
    import eqplan

    problem, _ = _crossing_problem()
    traj = eqplan.solve(problem, planner)
    assert traj.status is eqplan.Status.TOO_FAST, traj.plan.message
    assert list(traj.plan.connections) == [0]
    s = traj.summary
    assert s["max_pos_err_m"] <= 1e-12 and s["max_dir_err_deg"] <= 1e-10 and s["max_limit_violation_deg"] == 0
    assert traj.motion.clearance_m.min() >= MARGIN and s["min_clearance_m"] >= MARGIN
    assert traj.motion.slowdown > 1 and s["motion"]["slowdown_factor"] == traj.motion.slowdown


def _held_problem():
    """:func:`_crossing_problem` with a target between its two: a tip point at the sphere's centre, which no
    configuration reaches without its last link inside the sphere."""
    problem, nodes = _crossing_problem()
    frames = problem.arm.fk_chain(nodes.reshape(2, 3, 2))
    task = {
        "kind": "waypoints",
        "points": [frames[0, :3, 3].tolist(), [0.0, 0.0, 0.5], frames[1, :3, 3].tolist()],
        "directions": [frames[0, :3, 2].tolist(), [0.0, 0.0, 1.0], frames[1, :3, 2].tolist()],
        "node_time": 0.1,
    }
    arm = {"segments": 3, "joints_per_segment": 2, "link_length": 0.1, "joint_limit_deg": 15.0, "link_radius": 0.015}
    scene = {"margin": MARGIN, "obstacles": [{"kind": "sphere", "center": [0.0, 0.0, 0.5], "radius": 0.04}]}
    data = {
        "arm": arm,
        "start": {"active_deg": np.degrees(nodes[0]).reshape(3, 2).tolist()},
        "task": task,
        "scene": scene,
        "motion": {"control_period": 0.002},
    }
    return problem_from_dict(data, name="held")


@pytest.mark.parametrize("searched", [False, True], ids=["refused", "searched"])
@pytest.mark.parametrize("planner", ["qp", "nlp"])
def test_an_unreachable_node_is_held_and_the_motion_keeps_the_margin(planner, searched, monkeypatch):
    """A plan that misses a node still writes a motion the arm can run: the node is held at the last
    configuration reached (exactly), the motion waits there and then goes on to the next node, through a
    certified connection where the curve would cross; every row of the dense motion keeps the margin
    (measured on the chain).  The target is inside the sphere, so it is refused at once, the message
    naming the sphere (:mod:`eqplan.enclosure`); with that test made to prove nothing (as where a gap
    too narrow for the body is too wide for its grid) the node is searched for, where the search ended
    stays in ``Plan.misses``, and the message names the closest pair there (the sphere)."""
    import eqplan
    from eqplan.enclosure import Enclosures

    if searched:
        monkeypatch.setattr(Enclosures, "why", lambda self, target, pos_tol=0.0: None)
    problem = _held_problem()
    traj = eqplan.solve(problem, planner)
    assert traj.status is eqplan.Status.UNREACHABLE
    assert traj.plan.unreachable_nodes == [1]
    np.testing.assert_array_equal(traj.active[1], traj.active[0])
    assert "scene.obstacles[0]" in traj.plan.message
    assert ("closest pair there" in traj.plan.message) == searched
    if planner == "qp":
        assert (1 in traj.plan.misses) == searched
        if searched:
            assert not np.array_equal(traj.plan.misses[1], traj.active[1])
    assert traj.measured.pos_err_m[[0, 2]].max() <= 1e-12
    assert traj.motion.clearance_m.min() >= MARGIN


@pytest.mark.parametrize("timing", ["task", "fastest"])
def test_a_crossing_left_in_a_plan_that_misses_nodes_holds_the_nodes_after_it(timing):
    """A plan that misses a node (here node 5, a copy of node 4) and whose crossing from node 3 gets no
    connection (none tried; nodes 0-3 are the first node, 4 and 5 the second): node 4 is held at node 3,
    then node 5 too (the line from node 3 to it crosses as well); the executed curve through the held
    nodes is certified everywhere, the held nodes are exactly the configuration before them and no other
    node changes.  With a connection tried, the crossing is joined instead and nothing is held.  Both
    timings: the task curve's pieces are judged around each hold, the fastest timing's splines whole."""
    problem, nodes = _crossing_problem()
    problem = dataclasses.replace(problem, motion=dataclasses.replace(problem.motion, timing=timing))
    clear = BodyClearance(problem)
    clear.prepare()
    limits = Limits(problem, QPOptions())
    six = np.repeat(nodes, [4, 2], axis=0)
    checked = check_path(problem, clear, six, [5], limits)
    assert checked.held_nodes == [4, 5] and checked.crossing == [] and not checked.connections
    np.testing.assert_array_equal(checked.held, np.repeat(six[:1], 6, axis=0))
    curve = ExecutedCurve(checked.held, problem.motion, problem.node_time, problem.arm.joint_limit)
    assert failing_pieces(clear, curve) == []
    joined = check_path(problem, clear, six, [5], limits, connect=True)
    assert joined.held is None and joined.held_nodes == [] and list(joined.connections) == [3]


def test_a_crossing_from_a_configuration_below_the_margin_holds_nothing_after_it():
    """Node 0 (missed, held at a start inside the sphere: the straight arm) below the margin, then the two
    nodes of :func:`_crossing_problem`: the crossing from node 0 is left as it is (holding node 1 there
    would keep the whole motion inside the sphere), and the one from node 1 holds node 2 at node 1."""
    problem, nodes = _crossing_problem()
    clear = BodyClearance(problem)
    clear.prepare()
    inside = np.zeros((1, 6))
    assert not clear.free(inside[0])
    three = np.vstack([inside, nodes])
    checked = check_path(problem, clear, three, [0], Limits(problem, QPOptions()))
    assert checked.held_nodes == [2] and checked.crossing == [0]
    np.testing.assert_array_equal(checked.held, np.vstack([inside, nodes[:1], nodes[:1]]))


@pytest.mark.parametrize("planner", ["qp", "nlp"])
def test_a_node_after_a_crossing_that_gets_no_connection_is_held(monkeypatch, planner):
    """:func:`_held_problem` with no connection found (OMPL forced to find none): the node after the
    unreachable one is held too (at the last configuration reached, exactly), so that every row of the
    dense motion keeps the margin (measured on the chain); before, the motion ran from the held node
    through the sphere (rows at -0.015 m).  The node reached stays in ``Plan.misses``, on its target
    (1e-12 m: the planner's tolerance), and the message names it as held."""
    import eqplan
    import eqplan.planners.connection as connection

    monkeypatch.setattr(connection, "sampled_path", lambda *args, **kwargs: (None, []))
    problem = _held_problem()
    traj = eqplan.solve(problem, planner)
    assert traj.status is eqplan.Status.UNREACHABLE
    assert traj.plan.unreachable_nodes == [1, 2] and traj.plan.info["held_nodes"] == [2]
    assert "node(s) [2] held at the node before them" in traj.plan.message
    np.testing.assert_array_equal(traj.active[2], traj.active[0])
    np.testing.assert_array_equal(traj.active[1], traj.active[0])
    assert traj.motion.clearance_m.min() >= MARGIN
    tip = problem.arm.fk_chain(traj.plan.misses[2][None])[0, :3, 3]
    assert np.linalg.norm(tip - problem.targets.positions[2]) <= 1e-12
