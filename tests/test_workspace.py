"""Workspace maps and batches: the same answer on one worker and on many, workers that die, checks.

Maps here are of small arms on coarse grids (seconds); the paper arm's map is
a benchmark (scripts/bench_workspace.py).  Every reached entry is re-checked
on the 2Nn-axis chain to the planner's tolerance (1e-12 m, 1e-10 deg).
"""

from __future__ import annotations

import json
import math
import os
import signal
import time

import numpy as np
import pytest

import eqplan
from eqplan.cli import main
from eqplan.parallel import run_chunks
from eqplan.problem import problem_from_dict
from eqplan.workspace import (
    MapSpec,
    WorkspaceMap,
    chunks,
    fibonacci_directions,
    forward_check,
    grid_count,
    grid_points,
    solve_chunk,
)

from .conftest import PAPER, write_waypoints


def small_spec(step=0.75, k=1, seeds=50_000):
    """The paper's arm on a coarse grid (a few hundred problems)."""
    return MapSpec.of(eqplan.load_problem(PAPER), step, fibonacci_directions(k), seeds=seeds)


def test_fibonacci_directions_are_unit_and_spread():
    d = fibonacci_directions(50)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-15)
    np.testing.assert_allclose(d.mean(axis=0), 0.0, atol=0.02)  # balanced over the sphere
    cos = d @ d.T - 2 * np.eye(50)
    assert np.degrees(np.arccos(cos.max())) > 20  # no two closer than 20 deg (about 29 deg apart on average)


def test_grid_is_the_lattice_inside_the_ball():
    pts = grid_points(1.0, 0.25)
    assert np.linalg.norm(pts, axis=1).max() <= 1.0 + 1e-12
    assert len(pts) == sum(
        1 for i in range(-4, 5) for j in range(-4, 5) for k in range(-4, 5) if i * i + j * j + k * k <= 16
    )


def _map(spec, workers, size=64):
    return WorkspaceMap.assemble(spec, run_chunks(solve_chunk, chunks(spec, size), workers=workers))


def test_reached_entries_hold_on_the_chain_and_refusals_hold():
    spec = small_spec()
    w = _map(spec, 1)
    arm = spec.build_arm()
    frames = arm.fk_chain(w.active[w.reached])
    assert np.linalg.norm(frames[:, :3, 3] - w.points[w.reached], axis=1).max() <= 1e-12
    ang = np.degrees(
        np.arctan2(
            np.linalg.norm(np.cross(frames[:, :3, 2], w.directions[w.reached]), axis=1),
            np.sum(frames[:, :3, 2] * w.directions[w.reached], axis=1),
        )
    )
    assert ang.max() <= 1e-10
    assert np.abs(w.active[w.reached]).max() <= arm.joint_limit + 1e-12
    assert 0 < w.reached.mean() < 1
    s = w.summary()
    assert s["dexterous_volume_m3"] <= s["reachable_volume_m3"] <= s["ball_volume_m3"]
    # cut in other chunks, in one process: the same map
    other = _map(spec, 1, size=37)
    for key in ("reached", "pos_err_m", "dir_err_deg", "iterations", "active"):
        np.testing.assert_array_equal(getattr(other, key), getattr(w, key))


def test_poses_the_arm_takes_fall_in_reached_cells():
    """Random configurations' tip poses, reachable for sure, fall in reached cells (the paper's arm,
    0.5 m grid, one direction).  The oracle is this test's own: tip poses through the 2Nn-axis chain,
    and the grid point and map direction nearest each, within a quarter step and 5 deg; and it agrees
    with :func:`forward_check`.

    (On arms whose reachable set is thin against the grid, e.g. 3 x 2 joints
    at 8 cm, the check was measured at 83 %: there the cell centres next to
    a reachable pose are themselves out of reach, which 100 restarts confirm.)
    """
    spec = small_spec(step=0.5, k=1, seeds=200_000)
    w = _map(spec, 1, size=256)
    arm = eqplan.load_problem(PAPER).arm
    q = np.random.default_rng(5).uniform(-arm.joint_limit, arm.joint_limit, (1_000_000, arm.segments, 2))
    frames = arm.fk_chain(q)
    tips, axes = frames[:, :3, 3], frames[:, :3, 2]
    dirs = np.asarray(spec.directions)
    grid = np.asarray(w.points[:: len(dirs)])
    nearest_dir = np.argmax(axes @ dirs.T, axis=1)
    angle = np.degrees(np.arccos(np.clip(np.sum(axes * dirs[nearest_dir], axis=1), -1, 1)))
    snapped = np.round(tips / 0.5) * 0.5
    close = (angle <= 5.0) & (np.linalg.norm(tips - snapped, axis=1) <= 0.125)
    cell = {tuple(np.round(g / 0.5).astype(int)): i for i, g in enumerate(grid)}
    hit = set()
    for tip, j in zip(snapped[close], nearest_dir[close], strict=True):
        i = cell.get(tuple(np.round(tip / 0.5).astype(int)))
        if i is not None:
            hit.add((i, int(j)))
    assert len(hit) > 50, "too few cells hit for the check to mean anything"
    missed = [(i, j) for i, j in hit if not w.per_point[i, j]]
    assert not missed, missed[:10]
    fc = forward_check(w, 1_000_000, seed=9)
    assert fc["cells_hit"] > 50 and fc["fraction_reached"] == 1.0, fc


def test_one_worker_and_two_give_the_same_map_even_when_a_worker_dies():
    """Bit for bit on 1 and on 2 workers, one of them killed (SIGKILL) once the first chunk is back."""
    from distributed import Client, LocalCluster

    from eqplan.parallel import WORKER_ENV

    spec = small_spec()
    one = _map(spec, 1)
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0", env=WORKER_ENV)
    client = Client(cluster)
    try:
        pids = list(client.run(os.getpid).values())
        assert len(pids) == 2
        killed = []

        def kill_a_worker(i):
            if not killed:
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])

        parts = run_chunks(solve_chunk, chunks(spec, 16), on_done=kill_a_worker, client=client)
        assert killed and pids[0] not in client.run(os.getpid).values()  # it died (and was replaced)
    finally:
        client.close()
        cluster.close()
    two = WorkspaceMap.assemble(spec, parts)
    for key in ("reached", "pos_err_m", "dir_err_deg", "iterations", "active"):
        np.testing.assert_array_equal(getattr(two, key), getattr(one, key))


def test_cli_workspace_writes_every_file(tmp_path):
    path = tmp_path / "small.toml"
    path.write_text(
        "[arm]\nsegments = 3\njoints_per_segment = 2\nlink_length = 0.1\njoint_limit_deg = 30.0\n"
        '[task]\nkind = "waypoints"\npoints = [[0.0, 0.0, 0.6]]\ndirection = [0.0, 0.0, 1.0]\nnode_time = 1.0\n'
    )
    out = tmp_path / "ws"
    args = ["workspace", str(path), "--step", "0.2", "--directions", "2", "--workers", "1", "--seeds", "20000"]
    assert main([*args, "--check", "100000", "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir()} == {"workspace.npz", "workspace.csv", "summary.json", "workspace.png"}
    data = np.load(out / "workspace.npz")
    m = len(data["reached"])
    assert data["points"].shape == (m, 3) and data["active"].shape == (m, 3, 2)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["problems"] == m and "lower bound" in summary["lower_bound"]
    rows = (out / "workspace.csv").read_text().strip().splitlines()
    assert len(rows) == m + 1 and rows[0].startswith("px,py,pz,ax,ay,az,reached")
    assert main([*args[:-2], "--step", "-1", "--out", str(tmp_path / "bad")]) == 2
    assert main(["workspace", str(path), "--direction", "0,0,0", "--out", str(tmp_path / "bad")]) == 2
    assert not (tmp_path / "bad").exists()


def test_batch_reports_each_problem_and_exits_1_when_one_misses(tmp_path, capsys):
    arm = eqplan.Arm(3, 3, (0.1,) * 3, math.radians(15))
    frames = arm.fk_chain(np.radians([[[4.0, -2.0], [3.0, 5.0], [-6.0, 2.0]], [[5.0, -1.0], [2.0, 6.0], [-5.0, 3.0]]]))
    good = write_waypoints(tmp_path / "good.toml", 3, 3, frames[:, :3, 3], frames[:, :3, 2], node_time=1.0)
    far = write_waypoints(tmp_path / "far.toml", 3, 3, [[2.0, 0.0, 0.5]], [[0.0, 0.0, 1.0]], node_time=1.0)
    out = tmp_path / "batch"
    code = main(["batch", str(good), str(far), PAPER, "--workers", "2", "--out", str(out)])
    assert code == 1
    report = json.loads((out / "batch.json").read_text())["results"]
    assert [r["status"] for r in report] == ["ok", "unreachable", "ok"]
    for name in ("good", "far", "paper_arc"):
        assert {p.name for p in (out / name / "qp").iterdir()} == {
            "trajectory.csv",
            "summary.json",
            "motion.csv",
            "manifest.json",
        }
    text = capsys.readouterr().out
    assert "far: unreachable" in text
    # a bad file: exit 2 before any work
    (tmp_path / "bad.toml").write_text("[arm]\nsegments = 0\n")
    assert main(["batch", str(good), str(tmp_path / "bad.toml"), "--out", str(tmp_path / "b2")]) == 2
    assert not (tmp_path / "b2").exists()


def test_paper_arm_spec_sizes():
    """The paper's arm at 0.2 m: about 14,000 points in its 3 m ball."""
    spec = MapSpec.of(eqplan.load_problem(PAPER), 0.2, fibonacci_directions(6), seeds=0)
    n = len(grid_points(spec.build_arm().length, 0.2))
    assert abs(n - 4 / 3 * math.pi * 15**3) / n < 0.01
    assert len(spec.targets()[0]) == 6 * n


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--seeds", "1000000000000"], "--seeds 1000000000000: expected a whole number >= 0 and <= 25,000,000"),
        (["--check", "1000000000000"], "--check 1000000000000: expected a whole number >= 0 and <= 25,000,000"),
        (["--directions", "100000000"], "--directions 100000000: expected a whole number >= 1 and <= 10,000"),
        (["--restarts", "100000000"], "--restarts 100000000: expected a whole number >= 0 and <= 1,000"),
        (["--step", "0.05", "--directions", "2000"], "targets; expected at most 50,000,000"),
        (["--scheduler", "notanaddress"], "--scheduler 'notanaddress': expected scheme://host:port"),
        (["--scheduler", "tcp://host:99999"], "--scheduler 'tcp://host:99999': expected scheme://host:port"),
    ],
)
def test_workspace_sizes_and_addresses_are_checked_before_any_work(args, message, tmp_path, capsys):
    """Each of these would allocate terabytes, run for days, or wait on a scheduler that cannot exist:
    refused in one line, exit 2, nothing written (the paper arm's 10 angles: 2e9 bytes / 80 per seed)."""
    out = tmp_path / "ws"
    t0 = time.monotonic()
    code = main(["workspace", PAPER, "--out", str(out), *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and message in err[0], err
    assert not out.exists() and time.monotonic() - t0 < 10


def test_an_unreachable_scheduler_is_refused_quickly(monkeypatch):
    """A port with nothing behind it: a SchedulerError after the connect timeout, not Dask's 30 s."""
    from eqplan import parallel

    monkeypatch.setattr(parallel, "CONNECT_TIMEOUT", 0.5)
    t0 = time.monotonic()
    with pytest.raises(parallel.SchedulerError, match="cannot connect to a Dask scheduler there within 0.5 s"):
        parallel.run_chunks(len, [[1]], scheduler="tcp://127.0.0.1:1")
    assert time.monotonic() - t0 < 8


@pytest.mark.parametrize(("length", "step"), [(3.0, 0.2), (1.0, 0.25), (2.4, 0.07), (0.5, 0.5), (0.3, 1.0)])
def test_grid_count_is_the_number_of_grid_points(length, step):
    assert grid_count(length, step) == len(grid_points(length, step))


def test_a_map_with_a_scene_measures_each_reached_pose(tmp_path):
    """The workspace of a problem with obstacles: every reached configuration's clearance, on the chain,
    equal to the verifier's one at a time; the clear poses are the reached ones at the margin or above,
    and a sphere on the straight arm's body leaves some reached poses in collision."""
    from eqplan.verify import body_clearances

    data = {
        "arm": {"segments": 5, "joints_per_segment": 6, "link_length": 0.1, "joint_limit_deg": 15.0},
        "task": {"kind": "waypoints", "points": [[0.0, 0.0, 3.0]], "direction": [0, 0, 1.0], "node_time": 1.0},
        "scene": {"margin": 0.01, "obstacles": [{"kind": "sphere", "center": [0.25, 0.0, 2.2], "radius": 0.1}]},
    }
    problem = problem_from_dict(data, name="sphere_map")
    spec = MapSpec.of(problem, 0.75, fibonacci_directions(1), seeds=50_000)
    w = _map(spec, 1).with_scene(problem)
    rows = np.flatnonzero(w.reached)
    assert len(rows) > 20 and np.isnan(w.clearance_m[~w.reached]).all()
    for k in rows[:: max(1, len(rows) // 10)]:  # the batch's joint centres come from a map compiled with
        # -march=native, where the compiler may fuse multiply-adds: round-off of 1e-16 m against one alone
        (one,) = body_clearances(problem.arm, problem.scene, w.active[k][None])
        assert w.clearance_m[k] == pytest.approx(one.clearance, abs=1e-15)
    np.testing.assert_array_equal(w.clear, w.reached & (np.nan_to_num(w.clearance_m, nan=-1) >= 0.01))
    assert 0 < w.clear.sum() < w.reached.sum(), "no reached pose collides: the scene is not tested"
    s = w.summary()
    assert s["clear_reached"] == int(w.clear.sum()) and s["margin_m"] == 0.01
    bare = _map(small_spec(), 1)
    assert bare.with_scene(eqplan.load_problem(PAPER)) is bare  # no scene: nothing measured
