"""The timed motion (ARM.md section 8), measured from motion.csv and trajectory.csv as a user would.

Tolerances: node rows equal their nodes to 1e-9 rad (the contract; they are
set exactly); finite differences of consecutive rows within the limits to
1e-6 relative (the contract); "active" means within 1 % of a limit.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import eqplan
from eqplan.cli import main
from eqplan.motion import MotionSettings, build_motion
from eqplan.results import read_trajectory_csv

from .conftest import PAPER, make_problem

REL = 1e-6


def _angles(cols, n, prefix=""):
    """Written here again on purpose: the test reads the files as a user would, not through eqplan."""
    return np.stack([np.stack([cols[f"pitch_{prefix}{i}"], cols[f"yaw_{prefix}{i}"]], -1) for i in range(1, n + 1)], 1)


def check_motion_files(folder, problem, timing="task"):
    """Every promise of ARM.md section 8, from the files alone; returns the motion's columns."""
    m = read_trajectory_csv(folder / "motion.csv")
    tr = read_trajectory_csv(folder / "trajectory.csv")
    n, s = problem.arm.segments, problem.motion
    q, rate = _angles(m, n), _angles(m, n, "rate_")
    nodes = _angles(tr, n)
    t = m["t"]
    # from the start at rest, to the last node at rest
    np.testing.assert_array_equal(q[0], problem.start)
    assert t[0] == 0.0 and np.abs(rate[0]).max() == 0.0 and np.abs(rate[-1]).max() == 0.0
    np.testing.assert_allclose(q[-1], nodes[-1], atol=1e-9, rtol=0)
    # a row at every node's time, equal to the node
    rows = [int(np.argmin(np.abs(q - node).reshape(len(q), -1).max(axis=1))) for node in nodes]
    for k, r in enumerate(rows):
        assert np.abs(q[r] - nodes[k]).max() <= 1e-9, k
    assert rows == sorted(rows)
    phase = m["phase"]
    assert set(phase[: rows[0]]) <= {"approach"} and set(phase[rows[0] :]) == {"task"}
    if timing == "task":
        np.testing.assert_allclose(t[rows] - t[rows[0]], problem.targets.times, atol=1e-9)
    # every row inside the box; finite differences within the limits
    assert np.abs(q).max() <= problem.arm.joint_limit + 1e-12
    h = np.diff(t)
    assert h.min() > 0
    v = np.diff(q.reshape(len(t), -1), axis=0) / h[:, None]
    a = 2 * np.diff(v, axis=0) / (h[:-1] + h[1:])[:, None]
    assert np.abs(v).max() <= s.max_velocity * (1 + REL)
    assert np.abs(a).max() <= s.max_acceleration * (1 + REL)
    assert np.abs(rate).max() <= s.max_velocity * (1 + REL)
    return m


def test_paper_arc_default_motion(tmp_path):
    out = tmp_path / "qp"
    assert main(["solve", PAPER, "--out", str(out)]) == 0
    problem = eqplan.load_problem(PAPER)
    m = check_motion_files(out, problem)
    # sampled every control period, from the start to the end
    np.testing.assert_allclose(np.diff(m["t"]), 0.01, atol=1e-9)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["motion"]["slowdown_factor"] == 1.0


def _waypoint_problem(tmp_path, timing, extra=""):
    """A 3 x 3 arm through four reachable waypoints (their tip poses), 0.5 s apart."""
    arm = eqplan.Arm(3, 3, (0.1,) * 3, math.radians(15))
    configs = np.radians(
        [
            [[5, -3], [4, 6], [-6, 2]],
            [[8, -1], [2, 9], [-4, 4]],
            [[11, 3], [-2, 10], [-1, 7]],
            [[9, 7], [-6, 8], [3, 9]],
        ]
    )
    frames = arm.fk_chain(configs)

    def vectors(rows):
        return ", ".join("[" + ", ".join(f"{v:.17g}" for v in row) + "]" for row in rows)

    path = tmp_path / "wp.toml"
    path.write_text(
        "[arm]\nsegments = 3\njoints_per_segment = 3\nlink_length = 0.1\njoint_limit_deg = 15.0\n"
        f'[task]\nkind = "waypoints"\npoints = [{vectors(frames[:, :3, 3])}]\n'
        f"directions = [{vectors(frames[:, :3, 2])}]\nnode_time = 0.5\n"
        f'[motion]\ntiming = "{timing}"\nmax_velocity_deg_s = 20.0\nmax_acceleration_deg_s2 = 40.0\n{extra}'
    )
    return path


@pytest.mark.parametrize("cables", [False, True])
def test_fastest_is_time_optimal_and_within_the_limits(tmp_path, cables):
    extra = "[cables]\nper_segment = 3\nradius = 0.012\ndisk_offset = 0.008\nmax_speed = 0.004\n" if cables else ""
    path = _waypoint_problem(tmp_path, "fastest", extra)
    problem = eqplan.load_problem(path)
    traj = eqplan.solve(problem, "qp")
    assert traj.status is eqplan.Status.OK, traj.plan.message
    out = tmp_path / "out"
    eqplan.results.write_results(traj, out)
    cols = check_motion_files(out, problem, timing="fastest")
    m, s = traj.motion, problem.motion
    activity = np.maximum(
        np.abs(m.rates).reshape(len(m.t), -1).max(axis=1) / s.max_velocity,
        np.abs(m.accelerations).reshape(len(m.t), -1).max(axis=1) / s.max_acceleration,
    )
    if cables:
        speed = np.abs(m.cable_rates).max(axis=1) / problem.cables.max_speed
        activity = np.maximum(activity, speed)
        assert speed.max() <= 1 + REL and (speed >= 0.99).any()  # the cable limit holds and binds
        fd = np.abs(np.diff(m.cables, axis=0) / np.diff(m.t)[:, None]).max()
        assert fd <= problem.cables.max_speed * (1 + REL)
        for name in m.cable_names:
            assert name in cols and name.replace("cable_", "cable_rate_") in cols
    assert activity.min() >= 0.99, f"samples with no limit within 1 %: {np.flatnonzero(activity < 0.99)}"
    # faster than the task's own timing (0.5 s per node)
    task = eqplan.retime(traj, timing="task")
    assert task.motion.duration > m.duration


def test_the_fastest_grid_is_refined_only_where_the_promise_needs_it(monkeypatch):
    """On the paper's arc the first grid is 4 times coarser than the full one; TOPP-RA is then solved again
    only on short windows around the rows with no limit within 1 % (each window from the path velocity
    of the answer before it at its first point to that at its last), so that the stages solved in all
    are fewer than one full grid's.  The motion keeps the promise at every row, and it is as fast as the
    full grid's: at most 0.1 % longer (toppra's profile converges from above as the grid is refined, by
    about the grid spacing)."""
    from eqplan.motion import timing, topp

    plan = eqplan.solve(eqplan.load_problem(), "qp", motion=False)
    solved = []  # toppra's grids: (points, path velocities at both ends), in the order solved
    original = topp.parametrise

    def parametrise(constraints, path, grid, compiled=True, ends=(0.0, 0.0)):
        out = original(constraints, path, grid, compiled, ends)
        solved.append((len(grid), ends, out[[0, -1]]))
        return out

    monkeypatch.setattr(topp, "parametrise", parametrise)
    coarse = eqplan.retime(plan, timing="fastest").motion
    # the approach is a line (no toppra); the task part's first grid, from rest to rest
    assert solved[0][0] - 1 < timing._MIN_GRID / 2 and solved[0][1] == (0.0, 0.0), solved
    assert len(solved) > 1 and sum(points - 1 for points, _, _ in solved) < timing._MIN_GRID, solved
    for _, ends, got in solved[1:]:  # each window meets the answer around it (to rounding)
        np.testing.assert_allclose(got, ends, rtol=1e-9, atol=0)
    s = coarse.settings
    activity = np.maximum(
        np.abs(coarse.rates).reshape(len(coarse.t), -1).max(axis=1) / s.max_velocity,
        np.abs(coarse.accelerations).reshape(len(coarse.t), -1).max(axis=1) / s.max_acceleration,
    )
    assert activity.min() >= timing.ACTIVE
    monkeypatch.setattr(timing, "_REFINE", 0)  # the full grid from the start
    full = eqplan.retime(plan, timing="fastest").motion
    assert full.duration <= coarse.duration <= full.duration * 1.001


def test_the_refined_grid_is_never_slower_than_the_full_grid(monkeypatch):
    """On 12 seeded random waypoints problems (2-5 segments, 2-5 joints, 3-11 nodes 0.5 s apart) the fastest
    motion takes at most 0.1 % longer than the motion on the full grid (2,000 points and no refinement:
    toppra's profile converges from above as the grid is refined, by about the grid spacing), and neither
    exceeds the velocity limit at its rows (finite differences, to 1e-9 relative).  Without the full grid's
    fallback (a correction over 0.1 %) 2 of them took 1.3 % and 2.4 % longer (measured)."""
    from eqplan.motion import timing

    rng = np.random.default_rng(11)
    for _ in range(12):
        segments, joints, nodes = int(rng.integers(2, 6)), int(rng.integers(2, 6)), int(rng.integers(3, 12))
        arm = eqplan.Arm(segments, joints, [0.1] * segments, math.radians(15))
        frames = arm.fk_chain(rng.uniform(-0.8, 0.8, (nodes, segments, 2)) * arm.joint_limit)
        task = {"kind": "waypoints", "points": frames[:, :3, 3].tolist(), "directions": frames[:, :3, 2].tolist()}
        plan = eqplan.solve(make_problem(segments, joints, task=dict(task, node_time=0.5)), "qp", motion=False)
        assert plan.status is eqplan.Status.OK, plan.plan.message
        durations = []
        for refine, refinements in ((timing._REFINE, timing._REFINEMENTS), (0, 0)):
            monkeypatch.setattr(timing, "_REFINE", refine)
            monkeypatch.setattr(timing, "_REFINEMENTS", refinements)
            m = eqplan.retime(plan, timing="fastest").motion
            rates = np.abs(np.diff(m.active.reshape(len(m.t), -1), axis=0)) / np.diff(m.t)[:, None]
            assert rates.max() <= m.settings.max_velocity * (1 + 1e-9)
            durations.append(m.duration)
        assert durations[0] <= durations[1] * 1.001, durations


@pytest.mark.parametrize(("length", "duration"), [(1.0, 2.0), (2.5, 3.5), (0.25, 1.0), (1e-6, 2e-3)])
def test_a_straight_line_is_timed_by_its_exact_profile(length, duration):
    """Known answers with v = 1 rad/s and a = 1 rad/s^2: a line of L >= v^2 / a = 1 rad takes L / v + v / a
    (accelerate, coast, brake), a shorter one 2 sqrt(L / a) (a triangle).  The angle that moves most hits
    both limits exactly (to 1e-12), none exceeds them, and the line ends where it should at rest."""
    from eqplan.motion.timing import time_line

    rng = np.random.default_rng(3)
    a = rng.uniform(-0.2, 0.2, 10)
    step = rng.normal(size=10)
    b = a + length * step / np.abs(step).max()
    line = time_line(a, b, 1.0, 1.0)
    assert line.duration == pytest.approx(duration, rel=1e-12)
    t = np.linspace(0.0, line.duration, 4001)
    q, dq, ddq = line.evaluate(t)
    np.testing.assert_allclose(q[[0, -1]], [a, b], atol=1e-15, rtol=0)
    np.testing.assert_array_equal(dq[[0, -1]], 0.0)
    top = min(1.0, math.sqrt(length))
    assert np.abs(dq).max() == pytest.approx(top, rel=1e-12) and np.abs(ddq).max() == pytest.approx(1.0, rel=1e-12)
    # q' and q'' are the derivatives of q: central differences of the samples (h = T / 4000) to O(h^2)
    h = t[1] - t[0]
    np.testing.assert_allclose((q[2:] - q[:-2]) / (2 * h), dq[1:-1], atol=4 * h, rtol=0)
    # on the line: every sample is a + s (b - a), 0 <= s <= 1, s monotone
    s = (q - a) @ (b - a) / ((b - a) @ (b - a))
    np.testing.assert_allclose(q, a + s[:, None] * (b - a), atol=1e-15, rtol=0)
    assert np.all(np.diff(s) >= 0) and s[0] == 0.0 and s[-1] == pytest.approx(1.0, abs=1e-15)


def test_the_exact_line_profile_is_toppras_limit():
    """toppra on finer and finer grids converges to the exact profile from above (each grid solution is
    feasible for the grid's constraints, and so never faster than the continuous optimum); on 4,000
    intervals its duration is within 1e-3 of the exact one (its error is O(1/grid))."""
    import toppra.algorithm as algo

    from eqplan.motion import timing
    from eqplan.motion.path import HermitePath

    s = MotionSettings()
    rng = np.random.default_rng(4)
    for length in (0.02, 0.3, 2.0):
        a = rng.uniform(-0.2, 0.2, 10)
        step = rng.normal(size=10)
        b = a + length * step / np.abs(step).max()
        exact = timing.time_line(a, b, s.max_velocity, s.max_acceleration).duration
        path = HermitePath(np.vstack([a, b]))
        grid = np.linspace(0.0, path.curve.x[-1], 4001)
        solver = algo.TOPPRA(timing._constraints(10, s, None).toppra(), path, gridpoints=grid)
        solver.compute_parameterization(0.0, 0.0)
        sd = np.maximum(solver.problem_data.sd_vec, 0.0)
        grid_duration = float(np.sum(2 * np.diff(grid) / (sd[:-1] + sd[1:])))
        assert exact * (1 - 1e-12) <= grid_duration <= exact * (1 + 1e-3), (length, exact, grid_duration)


def test_task_too_fast_exit_1_with_the_slowdown(tmp_path, capsys):
    path = _waypoint_problem(tmp_path, "task")
    path.write_text(path.read_text().replace("node_time = 0.5", "node_time = 0.02"))
    out = tmp_path / "out"
    assert main(["solve", str(path), "--out", str(out)]) == 1
    assert "too fast for the limits: slowed by" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    f = summary["motion"]["slowdown_factor"]
    assert summary["status"] == "too_fast" and f > 1
    problem = eqplan.load_problem(path)
    m = read_trajectory_csv(out / "motion.csv")
    # written at the slower timing: node k at k * node_time * f after the first node, limits held
    check_motion_files(out, problem, timing="fastest")
    nodes = _angles(read_trajectory_csv(out / "trajectory.csv"), 3)
    q = _angles(m, 3)
    rows = [int(np.argmin(np.abs(q - node).reshape(len(q), -1).max(axis=1))) for node in nodes]
    np.testing.assert_allclose(m["t"][rows] - m["t"][rows[0]], problem.targets.times * f, rtol=1e-9)
    # and the factor is the least that holds them: 1 % faster breaks a limit
    faster = MotionSettings(problem.motion.max_velocity * 1.02**2, problem.motion.max_acceleration * 1.02**2)
    quick = build_motion(problem, nodes, faster)
    assert quick.slowdown < f


def test_no_overshoot_between_nodes_near_a_limit():
    """Nodes at and just below the box: every sample stays inside (the shape-preserving curve)."""
    problem = make_problem(2, 3)
    lim = problem.arm.joint_limit
    k = np.arange(12)
    nodes = np.zeros((12, 2, 2))
    nodes[:, 0, 0] = lim - 0.02 * (k % 2)  # limit, limit - 0.02, limit, ...
    nodes[:, 1, 1] = -lim + 0.03 * (k % 3 == 1)
    for timing in ("task", "fastest"):
        m = build_motion(problem, nodes, MotionSettings(timing=timing))
        assert np.abs(m.active).max() <= lim, timing
        np.testing.assert_array_equal(m.active[m.node_rows], nodes)


def test_retime_keeps_the_plan_and_checks_its_keys(paper):
    traj = eqplan.solve(paper, "qp")
    fast = eqplan.retime(traj, timing="fastest", max_velocity_deg_s=10.0)
    np.testing.assert_array_equal(fast.active, traj.active)
    assert fast.motion.settings.max_velocity == pytest.approx(math.radians(10.0))
    assert traj.motion.settings.timing == "task"  # the original is unchanged
    with pytest.raises(eqplan.ProblemError, match=r"\[motion\] timing: expected one of"):
        eqplan.retime(traj, timing="soon")
    with pytest.raises(eqplan.ProblemError, match=r"\[motion\] max_velocity_deg_s: expected a number > 0"):
        eqplan.retime(traj, max_velocity_deg_s=-1.0)


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ("max_velocity_deg_s = 0.0", r"\[motion\] max_velocity_deg_s: expected a number > 0"),
        ("max_acceleration_deg_s2 = inf", r"\[motion\] max_acceleration_deg_s2: expected a finite number"),
        ("control_period = 1e-9", r"\[motion\] control_period: expected a period of at least 1e-06 s"),
        ('timing = "slow"', r"\[motion\] timing: expected one of 'task', 'fastest'"),
        ("rate = 1", r"motion.rate: unknown key"),
    ],
)
def test_bad_motion_table(tmp_path, table, message, capsys):
    text = (eqplan.problem.packaged_problem().read_text()) + f"\n[motion]\n{table}\n"
    (tmp_path / "p.toml").write_text(text)
    assert main(["solve", str(tmp_path / "p.toml"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and __import__("re").search(message, err[0]), err
    assert not (tmp_path / "out").exists()


def test_the_row_and_column_maxima_are_numpys():
    """timing's per-row and per-column maxima (one pass per column, for speed) equal numpy's reductions
    exactly, NaN included, on shapes of one to twelve columns (the rates' 2 or 3, the angles' 2N)."""
    from eqplan.motion.timing import _column_max, _row_max

    rng = np.random.default_rng(12)
    for cols in (1, 2, 3, 10, 12):
        a = rng.normal(size=(257, cols))
        a[rng.integers(0, 257, 3), rng.integers(0, cols, 3)] = np.nan
        np.testing.assert_array_equal(_row_max(a), a.max(axis=1))
        np.testing.assert_array_equal(_column_max(a), a.max(axis=0))
