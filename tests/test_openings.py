"""Threading openings: the approach through windows, boxes, pipes and shelves, and the certified motion.

The problems are the four example files (``problems/{window,box_opening,pipes,shelf}.toml``) and
instances of ``scripts/openings.py``'s generator, each feasible by construction (a node
configuration with 2 cm of clearance and a straight-line-then-slide approach exist).
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import eqplan
from eqplan.constraints.clearance import BodyClearance
from eqplan.motion.timing import ExecutedCurve
from eqplan.planners.approach import failing_lines, failing_pieces
from eqplan.planners.insertion import retraction, standoff
from eqplan.planners.node_solver import NodeSolver
from eqplan.planners.qp import QPOptions
from eqplan.scene import clearance, joint_centres
from eqplan.verify import body_clearances, measure

from .conftest import ROOT

sys.path.insert(0, str(ROOT / "scripts"))
import openings  # noqa: E402

KINDS = ("window", "box_opening", "pipes", "shelf")


def _margin_everywhere(traj) -> None:
    """Every node and every row of the motion (approach included) at least the margin, on the chain."""
    margin = traj.problem.scene.margin
    assert traj.measured.clearance_m.min() >= margin
    assert traj.motion.clearance_m.min() >= margin
    assert traj.summary["min_clearance_m"] >= margin


@pytest.mark.parametrize("kind", KINDS)
def test_qp_threads_the_example_openings(kind):
    """qp reaches the target through the opening: within 1e-12 m and 1e-10 deg on the chain, in the box,
    the margin kept at the node and at every motion row, with an approach that is not the straight line
    (the generator makes the straight line to its known node collide; the node qp finds may differ, so
    a straight approach is allowed only when it keeps the margin, which the rows then show)."""
    problem = eqplan.load_problem(ROOT / "problems" / f"{kind}.toml")
    traj = eqplan.solve(problem, "qp")
    assert traj.status is eqplan.Status.OK, traj.plan.message
    s = traj.summary
    assert s["max_pos_err_m"] <= 1e-12 and s["max_dir_err_deg"] <= 1e-10
    assert s["max_limit_violation_deg"] == 0
    _margin_everywhere(traj)
    rows = traj.motion.active[traj.motion.phase == "approach"]
    assert len(rows) > 1


@pytest.mark.parametrize("kind", ["window", "box_opening"])
def test_nlp_threads_the_example_openings(kind):
    """nlp on the same files: ok, exact, the margin kept everywhere (IPOPT's 1 mm standoff included)."""
    problem = eqplan.load_problem(ROOT / "problems" / f"{kind}.toml")
    traj = eqplan.solve(problem, "nlp")
    assert traj.status is eqplan.Status.OK, traj.plan.message
    assert traj.summary["max_pos_err_m"] <= 1e-12 and traj.summary["max_dir_err_deg"] <= 1e-10
    _margin_everywhere(traj)


def test_qp_inserts_the_tip_into_a_box_its_search_cannot_enter():
    """A box of the generator's variant (opening tilted 23 deg from the target's axis, a random start) whose
    node neither the direct iteration, the homotopy nor the 20 restarts reach (``unreachable`` before): the
    tip brought onto the target's axis 0.3 m out and slid in (:func:`eqplan.planners.insertion.insert`)
    gives the node, and the plan is ``ok``: within 1e-12 m and 1e-10 deg on the chain, in the box, the
    margin at the node and at every motion row, approach included."""
    problem = openings.problem(openings.generate("box_opening", 4, variant=True))
    traj = eqplan.solve(problem, "qp")
    assert traj.status is eqplan.Status.OK, traj.plan.message
    assert traj.plan.info["node_strategies"]["insertion"] == 1
    s = traj.summary
    assert s["max_pos_err_m"] <= 1e-12 and s["max_dir_err_deg"] <= 1e-10 and s["max_limit_violation_deg"] == 0
    _margin_everywhere(traj)


def test_a_sealed_box_is_unreachable_and_named(tmp_path, capsys):
    """The box's opening closed: qp and nlp report ``unreachable`` with exit code 1, the target refused as
    closed in (:mod:`eqplan.enclosure`), naming the box's walls, with no search after the direct
    iteration (nlp takes the refusal from its qp seed and tries no other).  The CLI's own entry point, in
    this process (a subprocess would only add its imports)."""
    from eqplan.cli import main

    table = openings.generate("box_opening", 3, sealed=True)
    path = tmp_path / "sealed.toml"
    path.write_text(openings.toml_text(table, "sealed box"))
    for planner in ("qp", "nlp"):
        code = main(["solve", str(path), "--planner", planner, "--out", str(tmp_path / planner)])
        err = capsys.readouterr().err
        assert code == 1, err
        assert "Traceback" not in err
        summary = (tmp_path / planner / "summary.json").read_text()
        assert '"status": "unreachable"' in summary
    walls = [f"scene.obstacles[{i}]" for i in range(len(table["scene"]["obstacles"]))]
    reasons = {}
    for planner in ("qp", "nlp"):
        info = json.loads((tmp_path / planner / "summary.json").read_text())
        reasons[planner] = info["refused_nodes"]["0"]
        assert reasons[planner].startswith("closed in") and all(w in reasons[planner] for w in walls)
        assert "seed_retries" not in info
    assert reasons["qp"] == reasons["nlp"]
    assert json.loads((tmp_path / "qp" / "summary.json").read_text())["node_strategies"]["search"] == 0


@pytest.mark.parametrize("planner", ["qp", "nlp"])
def test_without_an_approach_every_node_waits_at_the_start(tmp_path, monkeypatch, planner):
    """Three targets behind the window, with no approach found to the first node (the retraction and
    OMPL forced to find none, as when OMPL's time runs out): no node is known to be reachable from the
    start, so every node is held there and the motion waits, clear (before, it ran the straight line
    through the wall: rows at -0.015 m, inside a plate).  The nodes reached stay in ``Plan.misses``,
    each on its target (1e-12 m, 1e-10 deg: the planner's tolerance)."""
    import eqplan.planners.approach as approach

    monkeypatch.setattr(approach, "RETRACTIONS", ())
    monkeypatch.setattr(approach, "sampled_path", lambda *args, **kwargs: (None, []))
    text = (ROOT / "problems" / "window.toml").read_text()
    p0 = "[1.5264263, -0.9110489, 1.158402051]"
    three = f"{p0}, [1.5264263, -0.9010489, 1.158402051], [1.5264263, -0.8910489, 1.158402051]"
    assert p0 in text
    path = tmp_path / "window3.toml"
    path.write_text(text.replace(f"points = [{p0}]", f"points = [{three}]"))
    problem = eqplan.load_problem(path)
    traj = eqplan.solve(problem, planner)
    assert traj.status is eqplan.Status.UNREACHABLE
    assert "no collision-free approach from the start found" in traj.plan.message
    assert traj.plan.unreachable_nodes == [0, 1, 2] and traj.plan.approach is None
    start = problem.start.reshape(1, -1, 2)
    np.testing.assert_array_equal(traj.motion.active, np.broadcast_to(start, traj.motion.active.shape))
    assert traj.motion.clearance_m.min() >= problem.scene.margin
    reached = measure(problem.arm, np.stack([traj.plan.misses[k] for k in range(3)]), problem.targets, problem.scene)
    assert reached.pos_err_m.max() <= 1e-12 and reached.dir_err_deg.max() <= 1e-10
    assert reached.clearance_m.min() >= problem.scene.margin


def _solver(kind: str, seed: int):
    table = openings.generate(kind, seed)
    problem = openings.problem(table)
    q_known = np.radians(np.array(table["known"]["node_deg"])).reshape(-1)
    return problem, NodeSolver(problem, QPOptions()), q_known


def test_the_retraction_slides_the_tip_back_along_its_axis():
    """From the generator's known node: every station's tip is on the target's axis (within the station
    tolerance, 1e-7 m and rad), its direction the target's, every station keeps the cushion over the margin
    (3 mm), and every line between stations is certified."""
    problem, solver, q = _solver("window", 1)
    p, a = problem.targets.positions[0], problem.targets.directions[0]
    clear = solver.clear.body
    stations = retraction(solver, clear, q, p, a)
    assert len(stations) > 10
    frames = problem.arm.fk_chain(stations.reshape(len(stations), -1, 2))
    back = (p - frames[:, :3, 3]) @ a
    off_axis = np.linalg.norm((p - frames[:, :3, 3]) - back[:, None] * a, axis=1)
    assert off_axis.max() <= 2e-7 and np.all(np.diff(back) > 0)
    assert np.degrees(np.arccos(np.clip(frames[:, :3, 2] @ a, -1, 1))).max() <= 1e-5
    cl = [clearance(problem.scene, joint_centres(problem.arm, s.reshape(-1, 2))).clearance for s in stations[1:]]
    assert min(cl) >= problem.scene.margin + 0.003 - 1e-9
    assert not failing_lines(clear, stations)


def test_the_standoff_holds_the_task_and_gains_clearance():
    """A node pressed to the margin (nlp's answer on a window) moved within the null space: the tip stays
    within 1e-7 m and rad of the target, the clearance rises to the goal (4 mm over the margin here), and
    the line from the node to it is certified."""
    problem = eqplan.load_problem(ROOT / "problems" / "window.toml")
    traj = eqplan.solve(problem, "nlp", motion=False)
    q = traj.active[0].reshape(-1)
    solver = NodeSolver(problem, QPOptions())
    p, a = problem.targets.positions[0], problem.targets.directions[0]
    before = solver.clear.nearest(q).clearance
    goal = problem.scene.margin + 0.004
    off = standoff(solver, q, p, a, goal)
    if before >= goal:  # nothing to do: the answer is already clear by more than the goal
        assert off is None
        return
    assert off is not None
    after = solver.clear.nearest(off).clearance
    assert after >= min(goal, before + 0.002) - 1e-9
    f = problem.arm.fk_chain(off.reshape(-1, 2))
    assert np.linalg.norm(f[:3, 3] - p) <= 1e-7 and np.linalg.norm(f[:3, 2] - a) <= 1e-7
    assert not failing_lines(solver.clear.body, np.stack([q, off]))


def test_the_certificate_fails_a_line_through_an_obstacle_and_passes_one_beside_it():
    """Known answers: a sphere on the body halfway along a swing of the tip towards +x (radius 5 cm,
    centred on joint centre 27 of the halfway configuration) fails that line; the mirror swing, towards
    -x, keeps at least 5 cm from it all along (measured) and passes."""
    base = openings.problem(openings._table([], None, None))
    bend = np.zeros(base.arm.dof)
    bend[[5, 7, 9]] = 0.25  # yaw of segments 3-5
    centre = joint_centres(base.arm, (0.5 * bend).reshape(-1, 2))[27]
    problem = openings.problem(
        {
            **openings._table([], None, None),
            "scene": {"margin": 0.01, "obstacles": [{"kind": "sphere", "center": centre.tolist(), "radius": 0.05}]},
        }
    )
    clear = BodyClearance(problem)
    q0 = np.zeros(problem.arm.dof)
    assert failing_lines(clear, np.stack([q0, bend])) == [0]
    mirror = np.linspace(0, 1, 400)[:, None] * -bend
    worst = min(clearance(problem.scene, joint_centres(problem.arm, q.reshape(-1, 2))).clearance for q in mirror)
    assert worst >= 0.05
    assert failing_lines(clear, np.stack([q0, -bend])) == []


def test_the_quick_look_rejects_a_line_as_the_dense_certificate_does(monkeypatch):
    """The sphere above on a path of four lines (through it, back through it, the mirror swing, half of it
    back): the pieces that fail are the same with the quick look of 33 samples a piece and without it
    (PROBE = 0: a look at each piece's start only), since a sample below the margin fails any certificate;
    a line through the sphere is rejected after the 33 samples of its quick look, with no clearance of a
    dense sample; and a short clear line, whose dense samples are fewer than the look's, gets no look: its
    certificate alone, one batch of clearances (the old order computed 33 more first)."""
    from eqplan.planners import approach

    base = openings.problem(openings._table([], None, None))
    bend = np.zeros(base.arm.dof)
    bend[[5, 7, 9]] = 0.25
    centre = joint_centres(base.arm, (0.5 * bend).reshape(-1, 2))[27]
    scene = {"margin": 0.01, "obstacles": [{"kind": "sphere", "center": centre.tolist(), "radius": 0.05}]}
    clear = BodyClearance(openings.problem({**openings._table([], None, None), "scene": scene}))
    q0 = np.zeros(base.arm.dof)
    path = np.stack([q0, bend, q0, -bend, -0.5 * bend])
    assert approach.PROBE == 32
    with_look = failing_lines(clear, path)
    counted = []
    along = clear.along
    monkeypatch.setattr(clear, "along", lambda c, within: counted.append(len(c)) or along(c, within))
    assert failing_lines(clear, path[:2]) == [0] and counted == [approach.PROBE + 1]
    counted.clear()
    assert failing_lines(clear, np.stack([q0, -0.02 * bend])) == []
    assert len(counted) == 1 and counted[0] <= approach.PROBE
    monkeypatch.setattr(approach, "PROBE", 0)
    counted.clear()
    assert failing_lines(clear, path) == with_look == [0, 1]
    assert sum(counted) > 10 * 33 * 4  # without it: the dense samples of every piece, far more than 33 each


def test_a_line_that_runs_along_the_margin_is_refused_without_endless_halving():
    """The straight arm touches a halfspace at exactly the margin at its base (which never moves); a yaw
    of segment 1 swings the arm away from it, so the clearance is exactly the margin all along (measured:
    within 1e-15 m).  No interval of it can be certified by the Lipschitz bound (both ends at the
    margin), so halving would never end: the line is refused once :data:`MAX_PENDING` intervals wait."""
    problem = openings.problem(
        {
            **openings._table([], None, None),
            "scene": {
                "margin": 0.01,
                "self_collision": False,
                "obstacles": [{"kind": "halfspace", "point": [-0.025, 0.0, 0.0], "normal": [1.0, 0.0, 0.0]}],
            },
        }
    )
    clear = BodyClearance(problem)
    q1 = np.zeros(problem.arm.dof)
    q1[1] = 0.1  # yaw of segment 1: towards +x, away from the plane
    line = np.linspace(0, 1, 50)[:, None] * q1
    values = [clearance(problem.scene, joint_centres(problem.arm, q.reshape(-1, 2))).clearance for q in line]
    assert abs(min(values) - 0.01) <= 1e-15 and abs(max(values) - 0.01) <= 1e-15
    assert failing_lines(clear, np.stack([np.zeros(problem.arm.dof), q1])) == [0]


@pytest.mark.parametrize("timing", ["task", "fastest"])
def test_the_certified_curve_is_the_curve_the_motion_executes(timing):
    """Every task row of ``motion.csv`` lies on the executed curve that the planner certifies
    (:class:`ExecutedCurve`): for ``task`` timing at the row's own fraction of its node interval
    (1e-12 rad: the same Hermite curve); for ``fastest`` within half a sample step of a dense sampling
    of its piece (toppra's path parameter is not linear in time, so the row's own parameter is not
    known; 20,000 samples per piece)."""
    problem = eqplan.load_problem(ROOT / "problems" / "clutter_arc.toml")
    traj = eqplan.retime(eqplan.solve(problem, "qp", motion=False), timing=timing)
    m = traj.motion
    nodes = traj.active.reshape(len(traj.active), -1)
    curve = ExecutedCurve(nodes, m.settings, problem.node_time, problem.arm.joint_limit)
    rows = m.active.reshape(len(m.t), -1)
    node_t = m.t[m.node_rows]
    rng = np.random.default_rng(3)
    pick = rng.choice(np.flatnonzero((m.phase == "task") & (m.t > node_t[0]) & (m.t < node_t[-1])), 40, replace=False)
    for r in pick:
        k = int(np.searchsorted(node_t, m.t[r], side="right") - 1)
        if timing == "task":
            frac = (m.t[r] - node_t[k]) / (node_t[k + 1] - node_t[k])
            assert np.abs(curve.at(np.array([k]), np.array([frac]))[0] - rows[r]).max() <= 1e-12
        else:
            dense = curve.at(np.full(20001, k), np.linspace(0, 1, 20001))
            # a point of the curve is within half a sample step (max-norm, with 1 % for the arc) of a sample
            spacing = np.abs(np.diff(dense, axis=0)).max()
            assert np.abs(dense - rows[r]).max(axis=1).min() <= 0.505 * spacing + 1e-12
    assert (
        failing_pieces(BodyClearance(problem), curve) == traj.plan.info["node_lines_below_margin"] or timing != "task"
    )


def test_ompl_with_the_certificate_as_motion_validator_returns_a_certified_path():
    """The sampling planner in its certified mode (the dense certificate as OMPL's motion validator)
    around a sphere on the straight line: its path is certified (checked again here), and a process that
    ran it exits without nanobind's leak report (no reference cycle outlives the planning)."""
    code = """
import numpy as np, sys
sys.path.insert(0, {scripts!r})
import openings
from eqplan.constraints.clearance import BodyClearance
from eqplan.planners.approach import _rrt_connect, failing_lines
from eqplan.planners.node_solver import Limits
from eqplan.planners.qp import QPOptions
from eqplan.scene import joint_centres
t = openings._table([], None, None)
base = openings.problem(t)
goal = np.zeros(base.arm.dof); goal[[5, 7, 9]] = 0.25
centre = joint_centres(base.arm, (0.5 * goal).reshape(-1, 2))[27]
t["scene"] = {{"margin": 0.01, "obstacles": [{{"kind": "sphere", "center": centre.tolist(), "radius": 0.05}}]}}
p = openings.problem(t)
clear = BodyClearance(p)
assert failing_lines(clear, np.stack([np.zeros(p.arm.dof), goal])) == [0]
start = np.zeros(p.arm.dof)
path, stats = _rrt_connect(clear, clear.with_margin(0.013), start, goal[None], Limits(p, QPOptions()), 0.01, True)
assert path is not None, stats
assert stats["certified"] and stats["motion_checks"] > 0
assert failing_lines(clear, path) == []
print("certified", len(path))
""".format(scripts=str(ROOT / "scripts"))
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "certified" in run.stdout
    assert "leaked" not in run.stderr


def _sphere_on_the_line(offset: float = 0.0):
    """The paper arm's straight line from the straight start to ``goal`` (pitches 3 to 5 at 0.25 rad), and a
    5 cm sphere at joint centre 27 of the line's middle, moved ``offset`` [m] sideways (normal to that
    centre's chord and to its link, off the plane of its motion): ``(problem, goal)``, margin 1 cm."""
    t = openings._table([], None, None)
    arm = openings.problem(t).arm
    goal = np.zeros(arm.dof)
    goal[[5, 7, 9]] = 0.25
    ends = [joint_centres(arm, q.reshape(-1, 2)) for q in (np.zeros(arm.dof), 0.5 * goal, goal)]
    j = 27
    side = np.cross(ends[2][j] - ends[0][j], ends[1][j] - ends[1][j - 1])
    centre = ends[1][j] + offset * side / np.linalg.norm(side)
    t["scene"] = {"margin": 0.01, "obstacles": [{"kind": "sphere", "center": centre.tolist(), "radius": 0.05}]}
    return openings.problem(t), goal


def test_a_sampled_line_that_dips_below_the_margin_is_mended(monkeypatch):
    """OMPL checks its motions at a resolution, so a line of its path can dip below the margin between two
    checks.  A straight line whose middle takes a link 5 mm into a sphere (its ends 17 cm clear) is mended
    by waypoints pushed clear: the line's ends are kept, every line of the result is certified, and each
    waypoint keeps the margin plus half the push's aim; ``sampled_path`` returns that mended path when
    OMPL's answer is the line (monkeypatched: OMPL itself is not run)."""
    from eqplan.planners import approach
    from eqplan.planners.node_solver import Limits

    p, goal = _sphere_on_the_line(0.06)
    clear, limits = BodyClearance(p), Limits(p, QPOptions())
    line = np.stack([np.zeros(p.arm.dof), goal])
    assert clear.minimum(0.5 * goal).clearance < 0  # the middle of the line is inside the sphere
    assert failing_lines(clear, line) == [0]
    done: dict = {}
    mended = approach._repaired(clear, line, [0], limits, done)
    assert done == {"repaired_lines": 1, "repaired": True}
    assert len(mended) >= 3 and np.array_equal(mended[[0, -1]], line)
    assert failing_lines(clear, mended) == []
    # 1e-12 m: the push accepts a waypoint on its pairs' rows, whose values may differ from the minimum's
    # in the last bits
    assert min(clear.minimum(q).clearance for q in mended[1:-1]) >= 0.01 + 0.5 * approach.PUSH_AIM - 1e-12
    monkeypatch.setattr(approach, "_rrt_connect", lambda *args: (line.copy(), {"status": "Exact solution"}))
    path, stats = approach.sampled_path(clear, line[0], line[1:], limits)
    assert path is not None and failing_lines(clear, path) == [] and stats[0]["repaired"]
    assert len(stats) == 1  # the first attempt's path, mended: no other attempt


def test_an_approach_sampled_by_ompl_depends_on_its_problem_alone():
    """OMPL's random stream is process-wide; each attempt re-seeds it, so the same attempt gives the same
    path (to the bit) whatever the process sampled before it, here another attempt on another goal."""
    from eqplan.planners.approach import _rrt_connect
    from eqplan.planners.node_solver import Limits

    p, goal = _sphere_on_the_line()
    clear = BodyClearance(p)
    limits, start = Limits(p, QPOptions()), np.zeros(p.arm.dof)

    def attempt(g):
        return _rrt_connect(clear, clear.with_margin(0.013), start, g[None], limits, 0.01, False)[0]

    first = attempt(goal)
    assert first is not None and len(first) > 2  # sampled around the sphere, not the straight line
    other = goal.copy()
    other[[4, 6]] = -0.2
    attempt(other)
    np.testing.assert_array_equal(attempt(goal), first)


def test_an_ompl_attempt_ends_at_its_budget_of_checks(monkeypatch):
    """An attempt's work is a count of state checks, not a time (so that the machine's speed does not change
    its path): round the sphere it finds its path within the default budget; with a budget of one check it
    ends after that check (the start state's) with no path, far within the time bound."""
    import time

    from eqplan.planners import approach
    from eqplan.planners.node_solver import Limits

    p, goal = _sphere_on_the_line()
    clear = BodyClearance(p)
    args = (clear, clear.with_margin(0.013), np.zeros(p.arm.dof), goal[None], Limits(p, QPOptions()), 0.01, False)
    path, stats = approach._rrt_connect(*args)
    assert path is not None and 1 < stats["validity_checks"] < approach.CHECKS
    monkeypatch.setattr(approach, "CHECKS", 1)
    t0 = time.perf_counter()
    path, stats = approach._rrt_connect(*args)
    assert time.perf_counter() - t0 < 0.1 * approach.PLAN_TIME
    assert path is None and stats["status"] != "Exact solution" and stats["validity_checks"] == 1


def test_a_mode_whose_search_finds_no_path_is_not_tried_at_a_finer_resolution(monkeypatch):
    """A finer resolution checks motions more densely, so it is not tried where a coarser one's search found no
    path: with a budget of one check the first cushioned attempt finds none, the finer cushioned attempt
    is skipped (no OMPL run: no validity checks) and the certified attempt, another mode, still runs."""
    from eqplan.planners import approach
    from eqplan.planners.node_solver import Limits

    p, goal = _sphere_on_the_line()
    clear = BodyClearance(p)
    monkeypatch.setattr(approach, "CHECKS", 1)
    runs = []
    real = approach._rrt_connect
    monkeypatch.setattr(approach, "_rrt_connect", lambda *a: runs.append(a[-2:]) or real(*a))
    attempts = (("cushioned", 0.01), ("cushioned", 0.0025), ("certified", 0.01))
    path, stats = approach.sampled_path(clear, np.zeros(p.arm.dof), goal[None], Limits(p, QPOptions()), attempts)
    assert path is None and runs == [(0.01, False), (0.01, True)]
    assert [s["status"].startswith("skipped") for s in stats] == [False, True, False]
    assert stats[1]["resolution"] == 0.0025 and "validity_checks" not in stats[1]


@pytest.mark.parametrize("variant", [False, True])
def test_the_generator_builds_what_it_promises(variant):
    """Each kind's instance (and its variant's: tilted openings, other plates, slides and starts): the known
    node keeps 2 cm from every obstacle and from itself, its tip is the target, and the straight line from
    the start to it is blocked (otherwise it is not a threading problem)."""
    for kind in KINDS:
        table = openings.generate(kind, 7, variant=variant)
        problem = openings.problem(table)
        q = np.radians(np.array(table["known"]["node_deg"]))
        near = clearance(problem.scene, joint_centres(problem.arm, q))
        assert near.clearance >= 0.02 - 1e-9, kind
        f = problem.arm.fk_chain(q)
        assert np.linalg.norm(f[:3, 3] - problem.targets.positions[0]) <= 1e-8
        line = problem.start[None] + np.linspace(0, 1, 200)[:, None, None] * (q - problem.start)[None]
        worst = min(n.clearance for n in body_clearances(problem.arm, problem.scene, line))  # the verifier's
        assert worst < problem.scene.margin, kind


def test_nlp_gives_every_nearby_pair_a_constraint_when_a_link_lands_in_a_plate():
    """A window whose first NLP rounds carry a link into the wall (where its clearance has no gradient):
    the last round, with every pair within 0.3 m of the guess constrained, ends clear; the branch is
    reached (4 rounds), and the node is exact and keeps the margin on the chain."""
    problem = openings.problem(openings.generate("window", 206))
    traj = eqplan.solve(problem, "nlp", motion=False)
    assert traj.status is eqplan.Status.OK, traj.plan.message
    first = traj.plan.info["attempts"][0]
    assert first["rounds"] == 4
    assert traj.measured.clearance_m.min() >= problem.scene.margin
    assert traj.measured.pos_err_m.max() <= 1e-12


def test_a_jump_between_nodes_is_planned_away_backwards():
    """Nodes 0-19 of the clutter arc's plan moved to other postures (each converged to its own target from
    a random offset): a jump at node 20.  Planned again backwards from node 20, every node is back on its
    target (to the planner's tolerance), no step is a jump, every line between the nodes is certified,
    and the nodes from 20 on are unchanged."""
    from eqplan.planners.qp import BACKWARD_FLOOR, BACKWARD_JUMP, _one_homotopy, plan_qp

    problem = eqplan.load_problem(ROOT / "problems" / "clutter_arc.toml")
    opts = QPOptions()
    solver = NodeSolver(problem, opts)
    nodes = plan_qp(problem, opts).active.reshape(problem.targets.nodes, -1)
    tg, rng = problem.targets, np.random.default_rng(4)
    tol = dict(pos_tol=opts.pos_tol * 0.5, dir_tol=solver.dir_tol * 0.5)
    bounds = (solver.limits.lb, solver.limits.ub)
    jumpy = nodes.copy()
    for j in range(20):
        for _ in range(10):  # an offset from which Gauss-Newton converges
            seed = np.clip(nodes[j] + rng.uniform(-0.15, 0.15, nodes.shape[1]), *bounds)
            target = (tg.positions[j], tg.directions[j])
            q, ok = solver.converge(seed, *target, bounds, posture=False, max_iter=50, **tol)[:2]
            if ok:
                break
        assert ok
        jumpy[j] = q
    steps = np.abs(np.diff(jumpy, axis=0)).max(axis=1)
    assert steps[19] > BACKWARD_JUMP * np.median(steps) + BACKWARD_FLOOR  # a jump, as the pass defines it
    out, approach, info = _one_homotopy(problem, solver, jumpy, None, opts, tol)
    assert info["from_node"] == 20 and approach is not None and approach.ok
    np.testing.assert_array_equal(out[20:], jumpy[20:])
    after = np.abs(np.diff(out, axis=0)).max(axis=1)
    assert after.max() <= BACKWARD_JUMP * np.median(steps) + BACKWARD_FLOOR
    assert after[:20].max() < 0.2 * steps[19]
    assert failing_lines(solver.clear.body, out) == []
    for j in range(20):
        e = solver.model(out[j], tg.positions[j], tg.directions[j])
        assert e.pos_err <= opts.pos_tol and e.dir_err <= solver.dir_tol


def test_a_crossing_below_the_jump_size_is_planned_away_backwards():
    """tests/data/crossing_path.toml (a path feasible by construction): the node loop's line from node 37 to
    node 38 crosses a sphere with a step of 11.8 deg, under the size of a jump (10 median steps + 0.05 rad
    = 12 deg), and neither continuation nor smoothing repairs it (status ``collision`` before).  Counted as
    a jump because its line stays uncertified, it is planned away backwards from node 38: ``ok``, no
    slowing, every node on target (1e-12 m, 1e-10 deg on the chain) and every motion row over the margin."""
    problem = eqplan.load_problem(ROOT / "tests" / "data" / "crossing_path.toml")
    traj = eqplan.solve(problem, "qp")
    assert traj.plan.info["backward"]["from_node"] == 38
    assert traj.status is eqplan.Status.OK, traj.plan.message
    assert traj.motion.slowdown == 1.0
    assert traj.measured.pos_err_m.max() <= 1e-12 and traj.measured.dir_err_deg.max() <= 1e-10
    assert traj.summary["min_clearance_motion_m"] >= problem.scene.margin


@pytest.mark.parametrize("standoffs_only", [False, True])
def test_a_sweep_that_dips_between_the_watched_points_is_smoothed_off_it(monkeypatch, standoffs_only):
    """tests/data/sweep_path.toml (a path feasible by construction, with no slowing): the smoothed path keeps
    the margin at every watched point, but its executed curve from node 17 to node 18 dips below the margin
    between them.  The repair smooths the path again with that piece's worst point watched: ``ok``, no
    slowing, every node on target (1e-12 m, 1e-10 deg on the chain) and every motion row over the margin.
    Moving the piece's ends to standoffs alone (the repair before) keeps the margin too, but the one node
    it moves makes the timing need slowing by more than 1.2x."""
    import eqplan.planners.qp as qp

    if standoffs_only:
        monkeypatch.setattr(qp, "_resmoothed", lambda problem, solver, nodes, executed, bad, curve: (nodes, 1, bad))
    problem = eqplan.load_problem(ROOT / "tests" / "data" / "sweep_path.toml")
    traj = eqplan.solve(problem, "qp")
    repair = traj.plan.info["repair"]
    assert repair["pieces"] == [17] and repair["left"] == []
    assert traj.measured.pos_err_m.max() <= 1e-12 and traj.measured.dir_err_deg.max() <= 1e-10
    assert traj.summary["min_clearance_motion_m"] >= problem.scene.margin
    if standoffs_only:
        assert repair["by"] == "standoffs" and repair["nodes"] == [18]
        assert traj.motion.slowdown > 1.2
    else:
        assert repair["by"] == "smoothing"
        assert traj.status is eqplan.Status.OK, traj.plan.message
        assert traj.motion.slowdown == 1.0


def test_a_sealed_box_never_holds_the_arms_base(monkeypatch):
    """A sealed box is built around the node's sweep, so an arm with a wide joint box (25 deg, margin 2.5 cm)
    can get a box of metres that holds its base, and with it the whole start body and a way to the target
    (seed 27000 did: qp planned it ``ok``). Such a draw is made again: the base (the world's origin) lies
    outside the box's hull (its walls' extents in their common frame), and both planners refuse the target
    as closed in."""
    monkeypatch.setitem(openings.ARM, "joint_limit_deg", 25.0)
    monkeypatch.setattr(openings, "MARGIN", 0.025)
    monkeypatch.setattr(openings, "NODE_CLEARANCE", 0.035)
    problem = openings.problem(openings.generate("box_opening", 27000, sealed=True), name="sealed_wide")
    rotation = np.asarray(problem.scene.obstacles[0].rotation)
    corners = []
    for ob in problem.scene.obstacles:
        assert ob.kind == "box" and np.allclose(ob.rotation, rotation, atol=1e-12)  # one frame for all walls
        centre = rotation.T @ np.asarray(ob.center)
        corners += [centre - 0.5 * np.asarray(ob.size), centre + 0.5 * np.asarray(ob.size)]
    lo, hi = np.min(corners, axis=0), np.max(corners, axis=0)
    assert not np.all((lo <= 0.0) & (0.0 <= hi)), (lo, hi)
    for planner in ("qp", "nlp"):
        traj = eqplan.solve(problem, planner, motion=False)
        assert traj.status is eqplan.Status.UNREACHABLE
        assert traj.plan.info["refused_nodes"]["0"].startswith("closed in")


#: The two ways IPOPT's answer (every node on target and clear) can fail its path: ``(status, message,
#: unreachable nodes)`` that the forced certificate reports.
PATH_FAILURES = {
    "crossing": ("collision", "the line from node 7 to the next breaks the margin", []),
    "no approach": ("unreachable", "node 0: no collision-free approach from the start found (forced)", [0]),
}


@pytest.mark.parametrize("failure", list(PATH_FAILURES))
@pytest.mark.parametrize("seed_certified", [True, False])
def test_nlp_falls_back_to_the_seeds_path_where_its_own_fails(monkeypatch, seed_certified, failure):
    """The clutter arc with the certificate of IPOPT's answer forced to fail, by a crossing (the motion
    between two nodes below the margin, as IPOPT's clearance rows at the nodes allow) or by no approach to
    its first node (IPOPT's least motion can end pressed against an obstacle, where none is found; seen on
    an unseen window of bench_threading): nlp returns the qp seed's nodes, ``ok``, certified and measured
    on the chain (1e-12 m, 1e-10 deg, the margin at every motion row); when the seed's path fails too, the
    plan keeps the failure's status."""
    import eqplan.planners.nlp as nlp

    status, message, unreachable = PATH_FAILURES[failure]
    real, calls = nlp._check_path, []

    def check(problem, opts, body, plan, seed_approach=None, connect=False):
        real(problem, opts, body, plan, seed_approach, connect)
        calls.append(plan.active.copy())
        if len(calls) == 1 or not seed_certified:
            plan.status, plan.message = eqplan.Status(status), message
            plan.unreachable_nodes = sorted({*unreachable, *plan.unreachable_nodes})

    monkeypatch.setattr(nlp, "_check_path", check)
    problem = eqplan.load_problem(ROOT / "problems" / "clutter_arc.toml")
    traj = eqplan.solve(problem, "nlp")
    assert len(calls) == 2
    if not seed_certified:
        assert traj.status is eqplan.Status(status)
        return
    assert traj.status is eqplan.Status.OK, traj.plan.message
    assert traj.plan.info["seed_path"] == message
    assert traj.plan.unreachable_nodes == []
    np.testing.assert_array_equal(traj.active, calls[1])
    assert not np.array_equal(calls[0], calls[1])  # IPOPT's nodes are not the seed's
    assert traj.measured.pos_err_m.max() <= 1e-12 and traj.measured.dir_err_deg.max() <= 1e-10
    assert traj.summary["min_clearance_motion_m"] >= problem.scene.margin


@pytest.mark.parametrize("case", ["window", "window, seed uncertified", "free arc"])
def test_nlp_takes_the_qp_seeds_plan_where_ipopt_finds_none(monkeypatch, case):
    """IPOPT can call the program infeasible from the qp seed, a feasible point of it (its first iterate is
    pushed off the seed into the interior of the bounds; seen on an unseen pipe grid, where qp's plan is
    whole).  Forced here: every IPOPT run ends ``Infeasible_Problem_Detected``.  Where the seed is ``ok``,
    nlp returns the seed's nodes: in a scene through the seed's certified motion (``ok``, every node within
    the planners' tolerances on the chain, 1e-12 m and 1e-10 deg, and every motion row over the margin),
    else unchanged; where the seed's motion fails its certificate, the plan stays ``unreachable``."""
    import eqplan.planners.nlp as nlp

    def no_answer(problem, opts, seeds, guesses, limit=None, unheld_seed=False):
        x = guesses[seeds[0]].reshape(problem.targets.nodes, -1, 2).copy()
        msg = "IPOPT: Infeasible_Problem_Detected from every guess; 1 node(s) off target"
        return eqplan.planners.Plan(x, eqplan.Status.UNREACHABLE, msg, unreachable_nodes=[0], info={})

    monkeypatch.setattr(nlp, "_plan_nodes", no_answer)
    if case == "window, seed uncertified":
        real = nlp._check_path

        def fail(problem, opts, body, plan, seed_approach=None, connect=False):  # the seed's plan (ok) fails
            was_ok = plan.status is eqplan.Status.OK
            real(problem, opts, body, plan, seed_approach, connect)
            if was_ok:
                plan.status, plan.message = eqplan.Status.COLLISION, "forced"

        monkeypatch.setattr(nlp, "_check_path", fail)
    name = "paper_arc.toml" if case == "free arc" else "window.toml"
    problem = eqplan.load_problem(ROOT / "problems" / name)
    traj = eqplan.solve(problem, "nlp")
    if case == "window, seed uncertified":
        assert traj.status is eqplan.Status.UNREACHABLE
        return
    assert traj.status is eqplan.Status.OK, traj.plan.message
    assert traj.plan.message.startswith("IPOPT's answer: IPOPT: Infeasible_Problem_Detected from every guess;")
    assert traj.measured.pos_err_m.max() <= 1e-12 and traj.measured.dir_err_deg.max() <= 1e-10
    if case == "free arc":
        seed = eqplan.solve(problem, "qp", motion=False)
        np.testing.assert_array_equal(traj.active, seed.active)
        assert traj.plan.info["seed_plan"].startswith("IPOPT: Infeasible_Problem_Detected")
    else:
        assert traj.plan.info["seed_path"].startswith("IPOPT: Infeasible_Problem_Detected")
        assert traj.summary["min_clearance_motion_m"] >= problem.scene.margin


def test_nlp_solves_from_one_start_once():
    """A one-node shelf (the generator's seed 12004) whose program IPOPT finds infeasible from the qp seed:
    the qp-posture seed is the qp seed to the bit (qp's posture pull acts on the nodes after the first), so
    the solve from it, which would repeat the first, is not run; the start guess then solves the node, on
    target and clear (measured on the chain)."""
    from eqplan.planners.nlp import NLPOptions, _qp_seed

    problem = openings.problem(openings.generate("shelf", 12004))
    opts = NLPOptions()
    assert np.array_equal(_qp_seed(problem, opts, "qp").active, _qp_seed(problem, opts, "qp-posture").active)
    traj = eqplan.solve(problem, "nlp", motion=False)
    attempts = traj.plan.info["attempts"]
    assert [a["init"] for a in attempts] == ["qp", "qp-posture", "start"]
    assert attempts[0]["ipopt_status"] == "Infeasible_Problem_Detected"  # the case this test is about
    assert attempts[1] == {**attempts[0], "init": "qp-posture", "same_start_as": "qp", "iterations": 0}
    assert traj.status is eqplan.Status.OK, traj.plan.message
    assert traj.measured.pos_err_m.max() <= 1e-12
    assert traj.measured.clearance_m.min() >= problem.scene.margin


def test_nlp_keeps_the_seeds_node_where_ipopts_answer_stays_below_the_margin(monkeypatch):
    """IPOPT's answer on target but with a link inside an obstacle (here forced: every solve answers
    ``q_bad``, a configuration on the target whose joint centre 17 is the centre of a 3 cm sphere), on
    every guess and every round of more pairs: the plan takes the qp seed's node there, which keeps the
    margin, and is ``ok``, verified on the chain (before, it was ``unreachable``)."""
    import casadi as ca

    import eqplan.planners.nlp as nlp

    arm = eqplan.load_problem().arm
    q_bad = np.random.default_rng(4).uniform(-arm.joint_limit, arm.joint_limit, arm.dof)
    frame = arm.fk_chain(q_bad.reshape(1, -1, 2))[0]
    centre = joint_centres(arm, q_bad.reshape(-1, 2))[17]
    task = {"kind": "waypoints", "points": [frame[:3, 3].tolist()], "directions": [frame[:3, 2].tolist()]}
    sphere = {"kind": "sphere", "center": centre.tolist(), "radius": 0.03}
    data = {
        "arm": {"segments": 5, "joints_per_segment": 6, "link_length": 0.1, "joint_limit_deg": 15.0}
        | {"link_radius": 0.015},
        "task": {**task, "node_time": 0.1},
        "scene": {"margin": 0.01, "self_collision": False, "obstacles": [sphere]},
    }
    problem = eqplan.problem.problem_from_dict(data)
    assert clearance(problem.scene, joint_centres(arm, q_bad.reshape(-1, 2))).clearance < 0  # q_bad collides

    class Answers:  # the solver of the real program, its answer replaced by q_bad
        def __init__(self, solver):
            self.solver = solver

        def __call__(self, **kw):
            sol = self.solver(**kw)
            x = np.array(sol["x"]).ravel()
            x[: arm.dof] = q_bad
            return {**sol, "x": ca.DM(x)}

        def stats(self):
            return self.solver.stats()

        def get_function(self, name):  # the program's own functions (a scene's program is built on them)
            return self.solver.get_function(name)

    def answering(build):
        def built(*a, **k):
            solver, bounds, form = build(*a, **k)
            return Answers(solver), bounds, form

        return built

    monkeypatch.setattr(nlp, "_make", answering(nlp._make))
    monkeypatch.setattr(nlp, "_build", answering(nlp._build))
    # the process's built programs: this test's answering ones must not outlive it (a later nlp plan of a
    # one-node problem on this arm would take its cached solver and answer q_bad)
    monkeypatch.setattr(nlp, "_solvers", {})
    traj = eqplan.solve(problem, "nlp")
    assert traj.status is eqplan.Status.OK, traj.plan.message
    assert traj.plan.info["seed_nodes"] == [0]
    # each tried first (the one node's qp-posture seed is its qp seed: that start is not solved twice)
    assert [a["init"] for a in traj.plan.info["attempts"]] == ["qp", "qp-posture", "start"]
    assert traj.plan.info["attempts"][1]["same_start_as"] == "qp"
    assert np.abs(traj.active[0].reshape(-1) - q_bad).max() > 1e-3
    assert traj.summary["min_clearance_nodes_m"] >= problem.scene.margin
