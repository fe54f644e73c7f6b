"""Robustness: threads, quick refusals, full reach, independent nodes, input errors, interruptions.

Tolerances are the planners' own (qp, nlp: 1e-12 m and 1e-10 deg on the
chain); thread results must equal single-thread results exactly, since each
plan is deterministic and threads share no buffers.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

import eqplan
from eqplan.cli import PLANNER_NAMES, main
from eqplan.kinematics.reach import ReachBounds
from eqplan.problem import problem_from_dict

from .conftest import PAPER, ROOT, random_active

ARM = {"segments": 5, "joints_per_segment": 6, "link_length": 0.1, "joint_limit_deg": 15.0}


def waypoints(points, directions, arm=ARM, start="straight"):
    task = {"kind": "waypoints", "points": np.asarray(points).tolist(), "node_time": 0.1}
    task["directions"] = np.asarray(directions).tolist()
    return problem_from_dict({"arm": arm, "start": {"active_deg": start}, "task": task})


def test_planner_names_of_the_cli_are_the_registry():
    assert sorted(PLANNER_NAMES) == sorted(eqplan.PLANNERS)


# ---------------------------------------------------------------- threads
def test_solve_from_eight_threads_equals_one_thread():
    """8 threads x 64 reachable single targets: all reached, each exactly as in one thread."""
    rng = np.random.default_rng(2026)
    arm = eqplan.load_problem(PAPER).arm
    frames = arm.fk_chain(random_active(rng, arm, 64))
    problems = [waypoints(f[None, :3, 3], f[None, :3, 2]) for f in frames]
    alone = [eqplan.solve(p, "qp").active for p in problems]
    with ThreadPoolExecutor(8) as pool:
        together = list(pool.map(lambda p: eqplan.solve(p, "qp"), problems))
    for k, (a, t) in enumerate(zip(alone, together, strict=True)):
        assert t.status is eqplan.Status.OK, (k, t.plan.message)
        np.testing.assert_array_equal(t.active, a, err_msg=f"target {k}")


def test_nlp_from_four_threads():
    rng = np.random.default_rng(11)
    arm = eqplan.load_problem(PAPER).arm
    frames = arm.fk_chain(random_active(rng, arm, 8))
    problems = [waypoints(f[None, :3, 3], f[None, :3, 2]) for f in frames]
    with ThreadPoolExecutor(4) as pool:
        trajs = list(pool.map(lambda p: eqplan.solve(p, "nlp"), problems))
    assert [t.status for t in trajs] == [eqplan.Status.OK] * len(trajs), [t.plan.message for t in trajs]


# ------------------------------------------------------------- reach bounds
@pytest.mark.parametrize(("segments", "joints", "limit"), [(5, 6, 15.0), (2, 3, 15.0), (1, 2, 40.0), (3, 1, 80.0)])
def test_reach_bounds_never_refuse_a_pose_the_arm_takes(segments, joints, limit):
    """Necessary conditions: the tip pose of any configuration in the box keeps them (to 1e-12)."""
    rng = np.random.default_rng(segments * 100 + joints)
    lengths = rng.uniform(0.05, 0.2, segments).tolist()
    arm = eqplan.Arm(segments, joints, lengths, math.radians(limit))
    active = random_active(rng, arm, 20000)
    corners = rng.choice([-1.0, 1.0], size=(2000, segments, 2)) * arm.joint_limit  # the extremes
    frames = arm.fk_chain(np.concatenate([active, corners, np.zeros((1, segments, 2))]))
    reach, tilt = ReachBounds.of(arm).excess(frames[:, :3, 3], frames[:, :3, 2])
    assert reach.max() <= 1e-12 and tilt.max() <= 1e-12
    # and the straight arm is on the reach bound exactly: the bound is tight
    assert ReachBounds.of(arm).excess(frames[-1:, :3, 3] * (1 + 1e-9), frames[-1:, :3, 2])[0][0] > 0


@pytest.mark.parametrize(("segments", "joints", "limit"), [(5, 6, 15.0), (3, 1, 20.0)])
def test_refusals_are_the_targets_whose_excess_passes_the_tolerance(segments, joints, limit):
    """``refusals`` (with its quick test of the common case, squared and without the arctangent) refuses
    exactly the targets whose :meth:`excess` is above the tolerance, at the reach bound too: targets at
    radii within +-3 tolerances of ``R + pos_tol`` around the bound, one at a time and in batches.  The
    3 x 1 arm at 20 deg has a direction bound below 180 deg (84 deg), so its tilt is tested too."""
    rng = np.random.default_rng(7 + segments)
    arm = eqplan.Arm(segments, joints, rng.uniform(0.05, 0.2, segments).tolist(), math.radians(limit))
    bounds = ReachBounds.of(arm)
    pos_tol, dir_tol = 1e-6, 1e-6
    a = rng.normal(size=(400, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    u = rng.normal(size=(400, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    radius = bounds.length - bounds.last_link + pos_tol + rng.uniform(-3, 3, 400) * pos_tol
    p = radius[:, None] * u + bounds.last_link * a  # the last joint centre at ``radius``
    reach, tilt = bounds.excess(p, a)
    expected = set(np.flatnonzero((reach > pos_tol) | (tilt > dir_tol)).tolist())
    assert 0 < len(expected) < 400  # both kinds among the targets
    assert set(bounds.refusals(p, a, pos_tol, dir_tol)) == expected
    for k in range(0, 400, 7):
        assert bool(bounds.refusals(p[k : k + 1], a[k : k + 1], pos_tol, dir_tol)) == (k in expected)


@pytest.mark.parametrize("planner", ["qp", "nlp", "rr"])
def test_arc_far_out_of_reach_is_refused_at_once(planner):
    """The paper's arc moved 5 m away: every node unreachable, named, and no search run."""
    data = {
        "arm": ARM,
        "task": {
            "kind": "arc",
            "center": [5.35, -0.05, 1.45],
            "radius_vector": [0, 0.3, 0],
            "normal": [0, 0, 1],
            "angle_deg": [0, 100],
            "nodes": 101,
            "node_time": 0.1,
            "direction": [1, 0, 0],
        },
    }
    traj = eqplan.solve(problem_from_dict(data), planner)
    assert traj.status is eqplan.Status.UNREACHABLE
    assert traj.plan.unreachable_nodes == list(range(101))
    assert "node 0" in traj.plan.message and "beyond the arm's reach" in traj.plan.message
    assert len(traj.summary["refused_nodes"]) == 101
    assert traj.plan.iterations == 0  # refused by the bounds, not by a search


def test_nlp_refuses_an_arc_with_nodes_out_of_reach_without_ipopt(paper, monkeypatch):
    """The paper's arc with its last 10 nodes moved 5 m away: those are refused, so the plan is unreachable
    whatever IPOPT makes of the 91 others; nlp returns its qp seed's nodes there without running IPOPT
    (which fails the test if called), reached to the planner's tolerance (1e-12 m, 1e-10 deg)."""
    import dataclasses

    from eqplan.planners import nlp

    def no_ipopt(*args, **kwargs):
        raise AssertionError("IPOPT run on a plan that cannot be ok")

    monkeypatch.setattr(nlp, "_plan_nodes", no_ipopt)
    tg = paper.targets
    far = tg.positions.copy()
    far[-10:] += [5.0, 0.0, 0.0]
    problem = dataclasses.replace(paper, targets=dataclasses.replace(tg, positions=far))
    traj = eqplan.solve(problem, "nlp")
    assert traj.status is eqplan.Status.UNREACHABLE
    assert traj.plan.unreachable_nodes == list(range(91, 101))
    assert "IPOPT not run (the other 91 node(s)" in traj.plan.message
    assert traj.measured.pos_err_m[:91].max() <= 1e-12 and traj.measured.dir_err_deg[:91].max() <= 1e-10


def test_a_direction_the_box_excludes_is_refused():
    """A 2 x 3 arm turns its tip at most 6 x 21.09 deg from +z: straight down is refused."""
    arm = {"segments": 2, "joints_per_segment": 3, "link_length": 0.1, "joint_limit_deg": 15.0}
    for planner in ("qp", "nlp", "rr"):
        traj = eqplan.solve(waypoints([[0.1, 0.0, 0.3]], [[0, 0, -1]], arm=arm), planner)
        assert traj.status is eqplan.Status.UNREACHABLE, planner
        assert "direction 180 deg from the base's +z" in traj.plan.message, traj.plan.message


# ---------------------------------------------------------------- full reach
@pytest.mark.parametrize("short", [0.0, 1e-9, 1e-7, 1e-6])
@pytest.mark.parametrize("planner", ["qp", "nlp"])
def test_full_reach_from_bent_starts(planner, short):
    """The straight arm's tip (and poses within 1e-6 m of it) from random bent starts."""
    rng = np.random.default_rng(5)
    for _ in range(3):
        start = rng.uniform(-15, 15, (5, 2)).tolist()
        traj = eqplan.solve(waypoints([[0, 0, 3.0 - short]], [[0, 0, 1]], start=start), planner)
        assert traj.status is eqplan.Status.OK, traj.plan.message
        assert traj.summary["max_pos_err_m"] <= 1e-12 and traj.summary["max_dir_err_deg"] <= 1e-10


# ------------------------------------------------------------ independent nodes
@pytest.mark.parametrize("planner", ["qp", "nlp", "rr"])
def test_an_unreachable_waypoint_does_not_spoil_the_next(planner):
    """[A, far away, B] plans A and B as [A, B] does; only the middle node is unreachable."""
    arm = eqplan.load_problem(PAPER).arm
    rng = np.random.default_rng(3)
    q = random_active(rng, arm, 1, limit=0.15)[0]
    fa, fb = arm.fk_chain(np.stack([q, 0.9 * q]))
    far = [4.0, 0.0, 1.0]
    three = waypoints([fa[:3, 3], far, fb[:3, 3]], [fa[:3, 2], [1, 0, 0], fb[:3, 2]])
    two = waypoints([fa[:3, 3], fb[:3, 3]], [fa[:3, 2], fb[:3, 2]])
    three, two = (eqplan.solve(p, planner, motion=False) for p in (three, two))  # the plans alone
    assert three.status is eqplan.Status.UNREACHABLE and three.plan.unreachable_nodes == [1]
    if planner == "rr":
        # the paper's method: the far node gets no control, so B is tracked exactly as in [A, B]
        # (whether rr's fixed gain gets there is rr's own matter)
        np.testing.assert_array_equal(three.active[[0, 2]], two.active)
        return
    assert two.status is eqplan.Status.OK, two.plan.message
    for k in (0, 2):
        assert three.measured.pos_err_m[k] <= 1e-12 and three.measured.dir_err_deg[k] <= 1e-10


# ------------------------------------------------------------- input errors
def _cli(args, tmp_path, capsys):
    code = main(args)
    err = capsys.readouterr().err.strip().splitlines()
    return code, err


BAD_OPTIONS = {
    "tolerance inf": (["-o", "pos_tol=inf"], "option pos_tol=inf: expected a finite number"),
    "tolerance nan": (["-o", "dir_tol_deg=nan"], "option dir_tol_deg=nan: expected a finite number"),
    "negative seed": (["-o", "seed=-1"], "option seed=-1: expected a number >= 0"),
    "negative count": (["-o", "restarts=-3"], "option restarts=-3: expected a number >= 0"),
    "zero iterations": (["-o", "max_iter=0"], "option max_iter=0: expected a number >= 1"),
    "fractional count": (["-o", "restarts=2.5"], "option restarts='2.5': expected a whole number"),
    "boolean": (["--planner", "nlp", "-o", "retry=maybe"], "option retry='maybe': expected true or false"),
    "unknown solver": (["-o", "solver=magic"], "option solver='magic': expected one of"),
    "unknown option": (["-o", "speed=3"], "unknown option 'speed' for planner 'qp'"),
}


@pytest.mark.parametrize("case", sorted(BAD_OPTIONS))
def test_bad_option_is_one_line_exit_2_nothing_written(case, tmp_path, capsys):
    extra, message = BAD_OPTIONS[case]
    out = tmp_path / "out"
    code, err = _cli(["solve", PAPER, "--out", str(out), *extra], tmp_path, capsys)
    assert code == 2
    assert len(err) == 1 and err[0].startswith("eqplan: error: ") and message in err[0], err
    assert not out.exists()


def test_options_in_python_raise_options_error(paper):
    with pytest.raises(eqplan.OptionsError, match="option pos_tol=inf"):
        eqplan.solve(paper, "qp", pos_tol=math.inf)
    with pytest.raises(eqplan.OptionsError, match="expected true or false"):
        eqplan.solve(paper, "nlp", retry="no")
    with pytest.raises(eqplan.OptionsError, match="expected a whole number"):
        eqplan.solve(paper, "qp", restarts=2.5)
    assert issubclass(eqplan.OptionsError, eqplan.EqplanError)
    assert issubclass(eqplan.ProblemError, eqplan.EqplanError)


def test_bad_values_in_the_python_api_raise_input_error():
    """Values that the Python API cannot use raise eqplan.InputError: an EqplanError (caught with the rest
    of eqplan's errors) and a ValueError (as before)."""
    from eqplan.motion import MotionSettings

    assert issubclass(eqplan.InputError, eqplan.EqplanError) and issubclass(eqplan.InputError, ValueError)
    with pytest.raises(eqplan.InputError, match="segments must be an integer >= 1, got 0"):
        eqplan.Arm(0, 6, (), 0.2)
    with pytest.raises(eqplan.InputError, match=r"active angles must have shape \(\.\.\., 5, 2\)"):
        eqplan.load_problem(PAPER).arm.fk(np.zeros((3, 2)))
    with pytest.raises(eqplan.InputError, match="must be a finite number > 0"):
        MotionSettings(max_velocity=-1.0)


def _arc_file(tmp_path, **task):
    base = {
        "center": "[0.35, -0.05, 1.45]",
        "radius_vector": "[0.0, 0.3, 0.0]",
        "normal": "[0.0, 0.0, 1.0]",
        "angle_deg": "[0.0, 100.0]",
        "nodes": "11",
        "node_time": "0.1",
        "direction": "[1.0, 0.0, 0.0]",
    }
    base.update(task)
    lines = "\n".join(f"{k} = {v}" for k, v in base.items())
    path = tmp_path / "p.toml"
    path.write_text(
        "[arm]\nsegments = 5\njoints_per_segment = 6\nlink_length = 0.1\njoint_limit_deg = 15.0\n"
        f'[task]\nkind = "arc"\n{lines}\n'
    )
    return path


BAD_VALUES = {
    "overflowing direction": ({"direction": "[1e308, 1e308, 0.0]"}, "[task] direction: expected a number of magnitude"),
    "huge centre": ({"center": "[1e300, 0.0, 0.0]"}, "[task] center: expected a number of magnitude at most 1e+09"),
    "infinite time": ({"node_time": "inf"}, "[task] node_time: expected a finite number"),
    "nan radius": ({"radius_vector": "[nan, 0.3, 0.0]"}, "[task] radius_vector: expected a finite number"),
    "too many nodes": ({"nodes": "10000000000"}, "[task] nodes: expected an integer >= 2 and <= 1000000"),
}


@pytest.mark.parametrize("case", sorted(BAD_VALUES))
def test_bad_values_in_problem_files(case, tmp_path, capsys):
    task, message = BAD_VALUES[case]
    path = _arc_file(tmp_path, **task)
    code, err = _cli(["solve", str(path), "--out", str(tmp_path / "out")], tmp_path, capsys)
    assert code == 2 and len(err) == 1 and message in err[0], err
    assert str(path) in err[0]


BAD_MOTIONS = {
    "node time of years": (
        {"node_time": "1e8"},
        "",
        "the motion lasts 1e+09 s, 1e+11 samples of [motion] control_period = 0.01 s; expected at most 1,000,000",
    ),
    "control period of a microsecond": (
        {},
        "[motion]\ncontrol_period = 1e-6\n",
        "samples of [motion] control_period = 1e-06 s; expected at most 1,000,000",
    ),
    "crawling rate limit": ({}, "[motion]\nmax_velocity_deg_s = 1e-8\n", "expected at most 1,000,000 samples"),
    "cable limits toppra cannot meet": (
        {},
        "[cables]\nper_segment = 3\nradius = 1e8\ndisk_offset = 0.0\nmax_speed = 1e-9\n",
        "the motion cannot be timed under these [motion] and [cables] limits: toppra found no parametrisation",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_MOTIONS))
def test_a_motion_that_cannot_be_timed_or_sampled_is_one_line_exit_2(case, tmp_path, capsys):
    """Limits whose motion toppra cannot time, or whose samples would not fit in memory: refused in one
    line naming the file, before any array of that size, and nothing written."""
    task, tables, message = BAD_MOTIONS[case]
    path = _arc_file(tmp_path, **task)
    path.write_text(path.read_text() + tables)
    out = tmp_path / "out"
    code, err = _cli(["solve", str(path), "--out", str(out)], tmp_path, capsys)
    assert code == 2 and len(err) == 1 and message in err[0] and str(path) in err[0], err
    assert not out.exists()


def test_tiny_direction_is_normalised_not_dropped(tmp_path):
    """A direction of 1e-300 m scale is still a direction (no underflow to zero)."""
    problem = eqplan.load_problem(_arc_file(tmp_path, direction="[1e-300, 0.0, 0.0]"))
    np.testing.assert_array_equal(problem.targets.directions[0], [1.0, 0.0, 0.0])


def test_unusable_paths_exit_2(tmp_path, capsys):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    cases = [
        (["solve", PAPER, "--out", str(a_file)], "is a file, expected a folder"),
        (["solve", PAPER, "--out", str(a_file / "sub")], "is a file"),
        (["compare", PAPER, "--out", str(a_file / "sub"), "--planners", "qp"], "is a file"),
        (["export-urdf", PAPER, "-o", str(tmp_path)], "is a folder, expected a file name"),
        (["animate", str(tmp_path / "missing")], "not found"),
    ]
    for args, message in cases:
        code, err = _cli(args, tmp_path, capsys)
        assert code == 2 and len(err) == 1 and message in err[0], (args, err)


def test_animate_bad_inputs(tmp_path, capsys):
    folder = tmp_path / "res"
    assert main(["solve", PAPER, "--out", str(folder)]) == 0
    capsys.readouterr()
    code, err = _cli(["animate", str(folder), "--fps", "0"], tmp_path, capsys)
    assert code == 2 and "--fps 0.0: expected" in err[0]
    (folder / "trajectory.csv").write_text("node,t\n0,abc\n")
    code, err = _cli(["animate", str(folder)], tmp_path, capsys)
    assert code == 2 and len(err) == 1 and "trajectory.csv: column 't': 'abc' is not a number" in err[0], err
    (folder / "summary.json").write_text("{not json")
    code, err = _cli(["animate", str(folder)], tmp_path, capsys)
    assert code == 2 and len(err) == 1 and "unreadable" in err[0], err


def test_solve_checks_limits_it_promises(paper):
    """A planner's answer outside its limits is failed, whatever the planner said."""
    from eqplan.planners import PLANNERS, PlannerSpec, register
    from eqplan.planners.base import Plan, Status
    from eqplan.planners.qp import QPOptions

    def broken(problem, opts):
        a = np.full((problem.targets.nodes, problem.arm.segments, 2), problem.arm.joint_limit + 1e-9)
        return Plan(a, Status.OK, "claims ok")

    register(PlannerSpec("broken-test", broken, QPOptions, "outside the box on purpose"))
    try:
        traj = eqplan.solve(paper, "broken-test")
    finally:
        del PLANNERS["broken-test"]
    assert traj.status is Status.FAILED and "outside the box limit" in traj.plan.message


# ------------------------------------------------------------- interruptions
def _run_until(args, tmp_path, ready, sig=signal.SIGINT, timeout=120, again=None, **env_extra):
    """Start ``eqplan ARGS`` in a fresh process, send ``sig`` once ``ready(stderr_so_far)`` holds (and once
    more ``again`` seconds later: a second Ctrl-C)."""
    env = dict(os.environ, TMPDIR=str(tmp_path / "tmp"), PYTHONUNBUFFERED="1", **env_extra)
    (tmp_path / "tmp").mkdir()
    proc = subprocess.Popen(
        [sys.executable, "-m", "eqplan", *args],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    os.set_blocking(proc.stderr.fileno(), False)
    seen, t0 = "", time.monotonic()
    while time.monotonic() - t0 < timeout and proc.poll() is None:
        try:
            seen += os.read(proc.stderr.fileno(), 65536).decode(errors="replace")
        except BlockingIOError:
            pass
        if ready(seen, tmp_path / "tmp"):
            proc.send_signal(sig)
            if again is not None:
                time.sleep(again)
                if proc.poll() is None:
                    proc.send_signal(sig)
            break
        time.sleep(0.002)
    else:
        proc.kill()
        pytest.fail(f"the run ended or timed out before the moment to interrupt it: {seen[-500:]}")
    os.set_blocking(proc.stderr.fileno(), True)
    _, rest = proc.communicate(timeout=timeout)
    return proc.returncode, (seen + rest.decode(errors="replace")).strip().splitlines()


def _sources_generated(_, tmp):
    return any(tmp.glob("eqplan-jit-*/*/*.c"))


def test_ctrl_c_during_compilation(tmp_path):
    out, cache = tmp_path / "out", tmp_path / "cache"  # an empty disk cache: the models must be compiled
    code, err = _run_until(
        ["solve", PAPER, "--out", str(out)], tmp_path, _sources_generated, EQPLAN_CACHE_DIR=str(cache)
    )
    assert code == 130 and err[-1] == "eqplan: interrupted", err
    assert not out.exists()
    assert list((tmp_path / "tmp").iterdir()) == []  # compile folder removed
    assert not list(cache.glob(".tmp-*"))  # no half-compiled model left in the cache


#: Nodes of the paper arc whose IPOPT run (from the start, about 40 iterations) is long enough to
#: interrupt once its log line is seen: 0.3-0.5 s on this 2-core machine, against the ~10 ms it takes
#: the signal to arrive and IPOPT to reach its next iteration.
BIG = 101


def _big_arc(tmp_path) -> Path:
    path = tmp_path / "big.toml"
    text = (ROOT / "problems" / "paper_arc.toml").read_text().replace("nodes = 101", f"nodes = {BIG}")
    assert f"nodes = {BIG}" in text
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("sig", "code", "last"), [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")]
)
def test_signal_during_ipopt_keeps_earlier_results(tmp_path, sig, code, last):
    problem = _big_arc(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    earlier = {"trajectory.csv": "earlier\n", "summary.json": "{}\n"}
    for name, text in earlier.items():
        (out / name).write_text(text)
    args = ["-vv", "solve", str(problem), "--planner", "nlp", "--out", str(out), "-o", "init=start"]
    # Ctrl-C twice, 0.2 s apart (the second during the clean-up of the first); SIGTERM once
    again = 0.2 if sig == signal.SIGINT else None
    rc, err = _run_until(args, tmp_path, lambda seen, _: f"IPOPT: {BIG} nodes" in seen, sig=sig, again=again)
    assert rc == code and err[-1] == f"eqplan: {last}", err[-3:]
    assert {p.name: p.read_text() for p in out.iterdir()} == earlier  # whole, and nothing new
    assert list((tmp_path / "tmp").iterdir()) == []
    assert not any("Traceback" in line for line in err)


def test_library_reraises_an_interrupt_ipopt_swallowed():
    """In Python too: Ctrl-C during IPOPT is KeyboardInterrupt, not a failed plan and another guess."""
    import logging
    import threading

    problem = problem_from_dict(
        {"arm": ARM, "task": json.loads(json.dumps(eqplan.load_problem(PAPER).task)) | {"nodes": BIG}}
    )
    from eqplan.planners.nlp import NLPOptions, prepare_nlp

    prepare_nlp(problem, NLPOptions(init="start"))

    class CtrlC(logging.Handler):  # 0.1 s after IPOPT starts (its log line), Ctrl-C: during its iterations
        def emit(self, record):
            if record.getMessage().startswith(f"IPOPT: {BIG} nodes"):
                timers.append(threading.Timer(0.1, os.kill, (os.getpid(), signal.SIGINT)))
                timers[-1].start()

    timers: list = []

    log = logging.getLogger("eqplan.planners.nlp")
    handler, level = CtrlC(), log.level
    log.addHandler(handler)
    log.setLevel(logging.DEBUG)
    try:
        with pytest.raises(KeyboardInterrupt):
            eqplan.solve(problem, "nlp", init="start")
    finally:
        log.removeHandler(handler)
        log.setLevel(level)
        for t in timers:
            t.cancel()
    assert len(timers) == 1  # the interrupt came during IPOPT's run, not before it


def test_a_reader_that_closes_the_output_ends_the_command_silently():
    """``eqplan info ... | head -0``: the pipe closed before the first line is written ends the command
    with 141 (as a shell reports SIGPIPE) and nothing on stderr, not a "Broken pipe" error of bad input."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "eqplan", "info", str(PAPER)], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    proc.stdout.close()  # the reader is gone before eqplan writes
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 141 and err == ""


def test_the_command_line_installs_its_handlers_before_the_heavy_imports():
    """``eqplan.cli`` imports no model code (CasADi, numpy): a Ctrl-C during start-up meets its handlers."""
    code = "import sys, eqplan.cli; print(sorted({'casadi', 'numpy', 'eqplan.planners'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def _child_sigint(queue):
    queue.put(signal.getsignal(signal.SIGINT) == signal.SIG_IGN)


def test_local_workers_start_ignoring_ctrl_c():
    """A worker started as the local cluster starts its workers (a spawned process) ignores SIGINT, so a
    Ctrl-C at the terminal (sent to the whole process group) leaves this process to end the run; the
    handler here is back afterwards."""
    import multiprocessing

    from eqplan.parallel import _children_ignore_interrupts

    before = signal.getsignal(signal.SIGINT)
    ctx = multiprocessing.get_context("spawn")
    queue = ctx.Queue()
    with _children_ignore_interrupts():
        child = ctx.Process(target=_child_sigint, args=(queue,))
        child.start()
    assert queue.get(timeout=60) is True
    child.join(timeout=60)
    assert signal.getsignal(signal.SIGINT) is before


def test_a_result_folder_is_replaced_as_a_whole(tmp_path, paper):
    """A new result replaces every file of the old one (a motion.csv it does not have is removed) and its
    manifest lists exactly its files; a folder whose files are not all from one run is refused."""
    from eqplan.result_folder import ResultFolderError, read_result_folder
    from eqplan.results import write_results

    out, other = tmp_path / "out", tmp_path / "other"
    with_motion = eqplan.solve(paper, "qp")
    write_results(with_motion, out)
    assert {p.name for p in out.iterdir()} == {"trajectory.csv", "summary.json", "motion.csv", "manifest.json"}
    assert read_result_folder(out).motion is not None
    without = eqplan.solve(paper, "qp", motion=False)
    write_results(without, out)
    assert {p.name for p in out.iterdir()} == {"trajectory.csv", "summary.json", "manifest.json"}
    assert read_result_folder(out).motion is None
    listed = json.loads((out / "manifest.json").read_text())["files"]
    assert set(listed) == {"trajectory.csv", "summary.json"}
    # a mix: another run's trajectory (the same problem, another planner) or motion in this folder
    write_results(eqplan.solve(paper, "nlp"), other)
    (out / "trajectory.csv").write_bytes((other / "trajectory.csv").read_bytes())
    with pytest.raises(ResultFolderError, match="trajectory.csv: not the file of this folder's manifest"):
        read_result_folder(out)
    write_results(without, out)
    (out / "motion.csv").write_bytes((other / "motion.csv").read_bytes())
    with pytest.raises(ResultFolderError, match="motion.csv: not part of this folder's result"):
        read_result_folder(out)
    (out / "motion.csv").unlink()
    (out / "manifest.json").unlink()  # an interrupted write, or an eqplan without manifests
    with pytest.raises(ResultFolderError, match="manifest.json: not found"):
        read_result_folder(out)
