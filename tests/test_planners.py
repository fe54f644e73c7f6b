"""Every planner on the paper's arc and on small arms, verified on the chain.

Tolerances are the contract's: qp and nlp must put every node within 1e-12 m
and 1e-10 deg of its target (measured on the 2Nn-axis chain, whose own
round-off is ~1e-14 m for a 3 m arm), with no active angle beyond the box by
even 1e-12 rad; rr must meet the paper's figures (1e-5 m, 1e-3 deg).
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import eqplan
from eqplan.cli import main
from eqplan.results import csv_header, read_trajectory_csv, write_results

from .conftest import make_problem
from .test_kinematics import reference_chain

POS, DIR = 1e-12, 1e-10
BOX = 1e-12  # rad


def assert_within(traj, pos=POS, direction=DIR, box=True):
    s = traj.summary
    assert s["max_pos_err_m"] <= pos, s
    assert s["max_dir_err_deg"] <= direction, s
    assert np.all(np.isfinite(traj.active))
    if box:
        assert np.abs(traj.active).max() <= traj.problem.arm.joint_limit + BOX
        assert s["max_limit_violation_deg"] == 0.0


@pytest.mark.parametrize("planner", ["qp", "nlp"])
def test_paper_arc_exact_planners(paper, planner):
    traj = eqplan.solve(paper, planner)
    assert traj.status is eqplan.Status.OK, traj.plan.message
    assert_within(traj)


def test_paper_arc_qp_with_osqp(paper):
    traj = eqplan.solve(paper, "qp", solver="osqp")
    assert traj.status is eqplan.Status.OK, traj.plan.message
    assert_within(traj)


def test_paper_arc_rr_reproduces_the_paper_and_reports_its_box_excess(paper):
    traj = eqplan.solve(paper, "rr")
    s = traj.summary
    assert traj.status is eqplan.Status.OK
    assert s["max_pos_err_m"] < 1e-5 and s["max_dir_err_deg"] < 1e-3  # the paper's figures
    # the relaxed limit (eq. 29) is held, the robot's box is not
    assert s["max_relaxed_violation_deg"] <= 1e-9
    assert s["max_limit_violation_deg"] > 1.0
    assert s["max_limit_violation_deg"] == pytest.approx(np.degrees(np.abs(traj.active).max()) - 15.0)


def test_qp_relaxed_mode_holds_the_papers_limit_exactly(paper):
    traj = eqplan.solve(paper, "qp", limits="relaxed")
    assert traj.status is eqplan.Status.OK
    assert_within(traj, box=False)
    _, alpha = traj.equivalent
    assert alpha.max() <= paper.arm.relaxed.alpha_max + 1e-12


def smooth_targets(arm, rng, nodes=12):
    """Waypoints that the arm can reach: tip poses along a smooth path inside the box."""
    a0, a1 = (rng.uniform(-0.8, 0.8, (arm.segments, 2)) * arm.joint_limit for _ in range(2))
    s = np.linspace(0, 1, nodes)[:, None, None]
    path = a0 + (a1 - a0) * (3 * s**2 - 2 * s**3)
    frames = arm.fk_chain(path)
    return frames[:, :3, 3], frames[:, :3, 2]


@pytest.mark.parametrize(("segments", "joints"), [(1, 3), (2, 1), (2, 5), (3, 3), (3, 7)])
@pytest.mark.parametrize("planner", ["qp", "nlp"])
def test_small_arms_reach_reachable_waypoints(segments, joints, planner):
    rng = np.random.default_rng(100 * segments + joints)
    base = make_problem(segments, joints, lengths=0.1)
    pos, dirs = smooth_targets(base.arm, rng)
    problem = make_problem(
        segments,
        joints,
        lengths=0.1,
        task={"kind": "waypoints", "points": pos.tolist(), "directions": dirs.tolist(), "node_time": 0.1},
    )
    traj = eqplan.solve(problem, planner, motion=False)  # the planner alone: these nodes are 0.1 s apart
    assert traj.status is eqplan.Status.OK, traj.plan.message
    assert_within(traj)


@pytest.mark.parametrize(
    ("segments", "joints", "expected"),
    [
        (1, 3, eqplan.Status.OK),  # 2 angles: the pseudo-inverse's least squares lands within 1e-5 m
        (3, 3, eqplan.Status.INACCURATE),  # the fixed gain and the relaxed-limit clip stall 0.6 m short
    ],
)
def test_small_arms_rr_runs_and_reports(segments, joints, expected):
    rng = np.random.default_rng(7 * segments + joints)
    base = make_problem(segments, joints)
    pos, dirs = smooth_targets(base.arm, rng)
    problem = make_problem(
        segments,
        joints,
        task={"kind": "waypoints", "points": pos.tolist(), "directions": dirs.tolist(), "node_time": 0.1},
    )
    traj = eqplan.solve(problem, "rr")
    assert traj.status is expected, traj.plan.message
    assert np.all(np.isfinite(traj.active))
    assert len(traj.measured.pos_err_m) == len(pos)
    # the status is the chain's verdict against rr's tolerance (1e-5 m, 1e-3 deg)
    within = (traj.measured.pos_err_m <= 1e-5) & (traj.measured.dir_err_deg <= 1e-3)
    assert within.all() == (expected is eqplan.Status.OK)


def test_start_on_a_corner_of_the_box(paper):
    lim = 15.0
    corner = [[lim, -lim], [lim, lim], [-lim, lim], [-lim, -lim], [lim, lim]]
    problem = make_problem(5, 6, task=paper.task, start=corner)
    for planner in ["qp", "nlp"]:
        traj = eqplan.solve(problem, planner)
        assert traj.status is eqplan.Status.OK, (planner, traj.plan.message)
        assert_within(traj)


def test_unreachable_target_is_an_answer(tmp_path):
    arm = make_problem(2, 3).arm
    reachable = arm.fk_chain(np.radians([[5.0, -3.0], [2.0, 4.0]]))
    p, a = reachable[:3, 3].tolist(), reachable[:3, 2].tolist()
    problem = make_problem(
        2,
        3,
        task={
            "kind": "waypoints",
            "points": [p, [0.0, 0.0, 3.0], p],
            "directions": [a, a, a],
            "node_time": 0.1,
        },
    )
    for planner in ["qp", "nlp", "rr"]:
        traj = eqplan.solve(problem, planner)
        assert traj.status is not eqplan.Status.OK, planner
        assert np.all(np.isfinite(traj.active)) and np.all(np.isfinite(traj.measured.pos_err_m))
        # the files are still written, whole, with the residual of each node
        files = write_results(traj, tmp_path / planner)
        cols = read_trajectory_csv(files["trajectory.csv"])
        assert len(cols["node"]) == 3 and cols["pos_err_m"][1] > 2.0
    qp = eqplan.solve(problem, "qp")
    assert qp.status is eqplan.Status.UNREACHABLE and qp.plan.unreachable_nodes == [1]
    assert np.abs(qp.active).max() <= problem.arm.joint_limit + BOX


def test_cli_unreachable_exit_code(tmp_path):
    path = tmp_path / "far.toml"
    path.write_text(
        "[arm]\nsegments = 2\njoints_per_segment = 3\nlink_length = 0.1\njoint_limit_deg = 15.0\n"
        '[task]\nkind = "waypoints"\npoints = [[0.0, 0.0, 2.0]]\n'
        "direction = [0.0, 0.0, 1.0]\nnode_time = 0.1\n"
    )
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "eqplan", "solve", str(path), "--out", str(out)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 1, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "unreachable"
    assert summary["max_pos_err_m"] > 1.0
    assert not list(out.glob(".*.tmp"))


@pytest.mark.parametrize("planner", ["rr", "qp", "nlp"])
def test_reported_errors_equal_an_independent_recomputation(paper, planner, tmp_path):
    traj = eqplan.solve(paper, planner)
    files = write_results(traj, tmp_path)
    cols = read_trajectory_csv(files["trajectory.csv"])
    header = (tmp_path / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert header == csv_header(5)
    summary = json.loads(files["summary.json"].read_text())
    n = paper.arm.segments
    pos_err, dir_err = [], []
    for k in range(len(cols["node"])):
        active = np.array([[cols[f"pitch_{i}"][k], cols[f"yaw_{i}"][k]] for i in range(1, n + 1)])
        t = reference_chain(paper.arm, active)  # an independent numpy product of 60 axes
        target_p = np.array([cols["px"][k], cols["py"][k], cols["pz"][k]])
        target_a = np.array([cols["ax"][k], cols["ay"][k], cols["az"][k]])
        pos_err.append(np.linalg.norm(t[:3, 3] - target_p))
        dir_err.append(np.degrees(np.arctan2(np.linalg.norm(np.cross(t[:3, 2], target_a)), t[:3, 2] @ target_a)))
    # agreement to round-off of two different 60-axis products (~1e-14 m on a 3 m arm)
    np.testing.assert_allclose(cols["pos_err_m"], pos_err, rtol=0, atol=1e-13)
    np.testing.assert_allclose(cols["dir_err_deg"], dir_err, rtol=0, atol=1e-11)
    assert summary["max_pos_err_m"] == pytest.approx(max(cols["pos_err_m"]), rel=0, abs=0)
    assert summary["planner"] == planner
    lim = np.degrees(paper.arm.joint_limit)
    angles = np.degrees(np.array([cols[f"{k}_{i}"] for k in ("pitch", "yaw") for i in range(1, n + 1)]))
    assert summary["max_limit_violation_deg"] == pytest.approx(max(0.0, np.abs(angles).max() - lim), abs=1e-9)
    # the equivalent angles in the file convert back to the active angles
    beta = np.array([cols[f"beta_{i}"] for i in range(1, n + 1)]).T
    alpha = np.array([cols[f"alpha_{i}"] for i in range(1, n + 1)]).T
    back = eqplan.equivalent_to_active(beta, alpha)
    act = np.stack(
        [
            np.array([cols[f"pitch_{i}"] for i in range(1, n + 1)]).T,
            np.array([cols[f"yaw_{i}"] for i in range(1, n + 1)]).T,
        ],
        axis=-1,
    )
    np.testing.assert_allclose(back, act, atol=1e-12)


def test_cli_solve_writes_the_contracts_files(tmp_path):
    out = tmp_path / "res"
    assert main(["solve", "--planner", "qp", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    for key in [
        "planner",
        "status",
        "max_pos_err_m",
        "max_dir_err_deg",
        "max_limit_violation_deg",
        "solve_time_s",
        "problem",
    ]:
        assert key in summary
    assert summary["status"] == "ok"


def test_planner_option_errors(paper):
    with pytest.raises(ValueError, match="unknown option 'kq'"):
        eqplan.solve(paper, "rr", kq=3)
    with pytest.raises(ValueError, match="unknown planner"):
        eqplan.solve(paper, "magic")
    with pytest.raises(eqplan.OptionsError, match="option limits=.soft.: expected one of box, relaxed"):
        eqplan.solve(paper, "qp", limits="soft")


@pytest.mark.parametrize("planner", ["qp", "nlp"])
def test_rate_limit_holds_between_nodes(paper, planner):
    """With max_rate, no angle moves more than max_rate * node_time between consecutive nodes
    (one definition of the limit, :mod:`eqplan.constraints.rate`, in both planners; nlp holds its
    constraints to IPOPT's tolerance, 1e-13 here)."""
    rate = 0.005  # rad/s: 5e-4 rad per node, below what the unconstrained plan moves at most
    free = eqplan.solve(paper, planner)
    assert np.abs(np.diff(free.active, axis=0)).max() > rate * paper.node_time  # the limit binds
    limited = eqplan.solve(paper, planner, max_rate=rate)
    assert limited.status is eqplan.Status.OK, limited.plan.message
    assert_within(limited)
    steps = np.abs(np.diff(limited.active, axis=0))
    assert steps.max() <= rate * paper.node_time + (1e-15 if planner == "qp" else 1e-12)
    if planner == "nlp":
        return
    # a rate limit below what the arc needs makes nodes unreachable, reported as such
    slow = eqplan.solve(paper, "qp", max_rate=1e-4)
    assert slow.status is eqplan.Status.UNREACHABLE
    assert np.abs(np.diff(slow.active, axis=0)).max() <= 1e-4 * paper.node_time + 1e-15


def test_rr_box_mode_clips_to_the_box(paper):
    traj = eqplan.solve(paper, "rr", limits="box")
    assert np.abs(traj.active).max() <= paper.arm.joint_limit + BOX
    assert traj.summary["max_limit_violation_deg"] == 0.0
    assert np.all(np.isfinite(traj.measured.pos_err_m))


#: How far the compiled and the Python node loops may leave a node's angles apart [rad] where every node
#: is reached directly.  Both run the same iteration with the same model, but two builds of DAQP and two
#: LU factorisations: the step near a singular answer (the straight start: J'J of rank 5 with a damping
#: of 1e-15) amplifies their round-off in the null space, measured 9e-7 rad on the paper arc, every node
#: of both within 1e-12 m.  (After a search the two may settle on configurations 1e-2 rad apart: the
#: homotopy from starts 1e-6 rad apart; both are then checked against the tolerances instead.)
LOOPS_APART = 1e-5


def _both_loops(problem, **options):
    compiled = eqplan.solve(problem, "qp", motion=False, **options)
    python = eqplan.solve(problem, "qp", motion=False, compiled_loop=False, **options)
    assert compiled.plan.info["compiled_loop"] and not python.plan.info["compiled_loop"]
    return compiled, python


def test_compiled_node_loop_equals_the_python_loop_on_the_paper_arc(paper):
    compiled, python = _both_loops(paper)
    for traj in (compiled, python):
        assert traj.status is eqplan.Status.OK, traj.plan.message
        assert_within(traj)
    np.testing.assert_allclose(compiled.active, python.active, atol=LOOPS_APART, rtol=0)
    assert compiled.plan.info["node_strategies"] == python.plan.info["node_strategies"]


@pytest.mark.parametrize("cross", [1e-9, 1e-7, 5e-7])
def test_the_box_step_stops_at_a_bound_it_crosses_by_less_than_daqps_default_tolerance(cross):
    """The Python loop's box QP, ``min 1/2 x'Hx + g'x`` on a box whose upper bound on x_0 the unconstrained
    answer crosses by ``cross`` (below DAQP's default bound tolerance, 1e-6): the answer is the bound
    itself to 1e-12 (the known answer: x_0 at the bound, the other variables minimising with x_0 fixed).
    With DAQP's default it came back beyond the bound, and the clip after it made the step inexact."""
    from eqplan.planners.node_solver import QPBackend

    rng = np.random.default_rng(3)
    a = rng.normal(size=(6, 4))
    h = a.T @ a + 1e-9 * np.eye(4)  # as a Gauss-Newton step's J'J + damping
    free = rng.normal(size=4)  # the unconstrained answer
    g = -h @ free
    lb, ub = np.full(4, -10.0), np.full(4, 10.0)
    ub[0] = free[0] - cross
    x = QPBackend("daqp", 4)(h, g, lb, ub)
    rest = free[1:] - np.linalg.solve(h[1:, 1:], h[1:, 0] * (ub[0] - free[0]))  # x_0 held at its bound
    assert x[0] <= ub[0] and abs(x[0] - ub[0]) <= 1e-12
    np.testing.assert_allclose(x[1:], rest, atol=1e-9, rtol=0)  # h's conditioning (1e9) on a 1e-12 bound


@pytest.mark.parametrize("seed", [5, 6, 7, 8])
def test_the_search_in_c_is_the_search_driven_from_python(paper, seed):
    """One C call for the whole search of a node (direct try, homotopy, restarts) against the same search
    driven from Python one compiled converge at a time: bit for bit the same answer, steps and box QPs,
    and the generator left in the same state (one configuration drawn per restart begun).  3 steps per
    converge and 300 in all: the homotopy stalls and the restarts run (the generator moved)."""
    from eqplan.planners.compiled_loop import loop_of
    from eqplan.planners.node_solver import NodeSolver
    from eqplan.planners.qp import QPOptions

    from .conftest import random_active

    arm = paper.arm
    frame = arm.fk_chain(random_active(np.random.default_rng(seed), arm, 1))[0]
    opts = QPOptions(max_iter=3, search_budget=300, restarts=8)
    results = []
    for in_c in (True, False):
        solver = NodeSolver(paper, opts)
        solver.compiled, solver.compiled_search = loop_of(arm), in_c
        rng = np.random.default_rng(11)
        bounds = (solver.limits.lb, solver.limits.ub)
        q, ok, steps, ep, ed = solver.search(np.zeros(arm.dof), frame[:3, 3], frame[:3, 2], bounds, rng)
        results.append((q, ok, steps, ep, ed, solver.qp_solves, rng.bit_generator.state))
    (qc, *restc, state_c), (qp_, *restp, state_p) = results
    np.testing.assert_array_equal(qc, qp_)
    assert restc == restp and state_c == state_p
    assert state_c != np.random.default_rng(11).bit_generator.state  # restarts were drawn
    assert restc[1] >= 3  # at least the direct try and some of the homotopy


def test_compiled_node_loop_hands_over_searched_and_refused_nodes(paper):
    """With 2 Gauss-Newton steps per node, the first node (from the straight arm) and one more need the
    search (one C call of its own): the compiled loop stops at each and takes up again after it.  A node 5 m
    away is refused the same way.  Both loops plan the same nodes the same way."""
    compiled, python = _both_loops(paper, max_iter=2)
    for traj in (compiled, python):
        assert traj.status is eqplan.Status.OK, traj.plan.message
        assert_within(traj)
    strategies = compiled.plan.info["node_strategies"]
    assert strategies == python.plan.info["node_strategies"] and strategies["search"] >= 2
    assert compiled.plan.info["compiled_nodes"] == strategies["direct"] and python.plan.info["compiled_nodes"] == 0
    np.testing.assert_array_equal(compiled.plan.node_iterations, python.plan.node_iterations)

    rng = np.random.default_rng(1)
    frames = paper.arm.fk_chain(rng.uniform(-0.1, 0.1, (3, paper.arm.segments, 2)))
    points, dirs = frames[:, :3, 3].tolist(), frames[:, :3, 2].tolist()
    points[1] = [5.0, 0.0, 0.0]
    problem = make_problem(5, 6, task={"kind": "waypoints", "points": points, "directions": dirs, "node_time": 0.1})
    compiled, python = _both_loops(problem)
    for traj in (compiled, python):
        assert traj.status is eqplan.Status.UNREACHABLE and traj.plan.unreachable_nodes == [1]
        assert traj.measured.pos_err_m[[0, 2]].max() <= POS and traj.measured.dir_err_deg[[0, 2]].max() <= DIR
    assert compiled.plan.info["compiled_nodes"] == 2  # the nodes on either side of the refused one
    # (no comparison of the angles here: node 2 is a jump from node 0, which amplifies the 1e-6 rad by
    # which the first node from the straight arm differs to 2e-5 rad, both within the tolerances above)


def test_the_predictor_keeps_only_the_task_space_part_of_its_step():
    """``in_task_space`` on a seeded Jacobian whose direction rows have rank 2 (as the tip direction's do:
    ``a . da = 0``): the kept step is in the row space of J (its null-space part below 1e-12 of the step),
    J times it is J times the predicted step to 1e-7 relative (the damping of 1e-9 against squared singular
    values of order 1), and it is never longer than the predicted step."""
    from eqplan.planners.qp import in_task_space

    rng = np.random.default_rng(5)
    a = np.array([0.0, 0.0, 1.0])
    for _ in range(20):
        jac = rng.normal(size=(6, 10))
        jac[3:] -= np.outer(a, a @ jac[3:])  # the direction rows perpendicular to a: rank 5 in all
        q, guess = rng.normal(size=10), rng.normal(size=10)
        step = in_task_space(jac, q, guess) - q
        null = np.eye(10) - np.linalg.pinv(jac, rcond=1e-10) @ jac
        assert np.linalg.norm(null @ step) <= 1e-12 * np.linalg.norm(guess - q)
        np.testing.assert_allclose(
            jac @ step, jac @ (guess - q), rtol=1e-7, atol=1e-7 * np.linalg.norm(jac @ (guess - q))
        )
        assert np.linalg.norm(step) <= np.linalg.norm(guess - q) * (1 + 1e-12)


def test_qp_tracks_a_gentle_waypoint_path_gently():
    """Targets from a joint path that moves at most 1.1 deg a node (a straight line in the box on the paper
    arm, eased in and out; seeded): the plan, in both loops, moves at most 1.5x that between nodes and its
    task timing needs no slowing.  (The cubic predictor extrapolating the null space too moved up to
    23 deg a node here, measured: its null-space motion grew from node to node.)"""
    rng = np.random.default_rng(7)
    arm = eqplan.load_problem().arm
    lim = arm.joint_limit
    qa, qb = rng.uniform(-lim, lim, (2, arm.dof))
    u = np.linspace(0, 1, 41)
    ref = qa + (3 * u**2 - 2 * u**3)[:, None] * (qb - qa)
    frames = arm.fk_chain(ref.reshape(41, -1, 2))
    task = {
        "kind": "waypoints",
        "points": frames[:, :3, 3].tolist(),
        "directions": frames[:, :3, 2].tolist(),
        "node_time": 0.1,
    }
    problem = make_problem(5, 6, task=task)
    reference = np.abs(np.diff(ref, axis=0)).max()
    for traj in _both_loops(problem):
        assert traj.status is eqplan.Status.OK, traj.plan.message
        assert_within(traj)
        moves = np.abs(np.diff(traj.active.reshape(41, -1), axis=0)).max()
        assert moves <= 1.5 * reference, (np.degrees(moves), np.degrees(reference))
        assert eqplan.retime(traj).motion.slowdown == 1.0
