"""Seeing and sharing a plan (ARM.md section 11): ``eqplan export-ros`` and ``eqplan view``.

The MCAP file is decoded twice, by the writer's own package (``mcap_ros2``)
and by an independent CDR decoder with its own copy of the ROS 2 message
definitions (``rosbags``' typestore of ROS 2 Humble), so that a schema that
differs from the real ``trajectory_msgs/msg/JointTrajectory`` fails.
Tolerances: positions and rates are float64 in both the CSV (``repr``) and
the CDR, so they must agree to 1e-12 (round trip is exact); times are
rounded to the nanosecond (``builtin_interfaces/Duration``), so to 0.5e-9 s.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from eqplan.cli import main
from eqplan.result_folder import read_result_folder
from eqplan.results import read_trajectory_csv
from eqplan.urdf import arm_urdf

from .conftest import ROOT

CABLES = str(ROOT / "problems" / "paper_arc_cables.toml")


@pytest.fixture(scope="module")
def cable_result(tmp_path_factory):
    """The paper's arc with cables, planned by qp and written by ``eqplan solve``."""
    out = tmp_path_factory.mktemp("cables") / "qp"
    assert main(["solve", CABLES, "--out", str(out)]) == 0
    return out


def _urdf_active_joints(arm) -> list[str]:
    """The URDF's revolute joints without a <mimic> element, in file order (parsed, not from eqplan)."""
    root = ET.fromstring(arm_urdf(arm))
    return [j.get("name") for j in root.iter("joint") if j.get("type") == "revolute" and j.find("mimic") is None]


def _raw_messages(path):
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        reader = make_reader(fh)
        return [(ch.topic, sc.name, msg.data) for sc, ch, msg in reader.iter_messages()]


def test_export_ros_holds_the_motion(cable_result, tmp_path, capsys):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.typesys import Stores, get_typestore

    out = tmp_path / "plan.mcap"
    assert main(["export-ros", str(cable_result), "-o", str(out), "--cables"]) == 0
    assert "wrote" in capsys.readouterr().out
    result = read_result_folder(cable_result)
    m = read_trajectory_csv(cable_result / "motion.csv")
    n = result.problem.arm.segments
    names = _urdf_active_joints(result.problem.arm)
    assert len(names) == 2 * n
    order = [f"{axis}_{i}" for i in range(1, n + 1) for axis in ("pitch", "yaw")]  # s{i}_j1_pitch, s{i}_j1_yaw
    q = np.column_stack([m[c] for c in order])
    dq = np.column_stack([m[c.replace("_", "_rate_")] for c in order])

    raw = _raw_messages(out)
    topics = [topic for topic, _, _ in raw]
    assert topics.count("/eqplan/joint_trajectory") == 1 and topics.count("/eqplan/cable_trajectory") == 1
    assert all(schema == "trajectory_msgs/msg/JointTrajectory" for _, schema, _ in raw)

    store = get_typestore(Stores.ROS2_HUMBLE)
    decoded = {topic: store.deserialize_cdr(data, "trajectory_msgs/msg/JointTrajectory") for topic, _, data in raw}
    with open(out, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        own = {ch.topic: ros_msg for _, ch, _, ros_msg in reader.iter_decoded_messages()}
    for decoder, msgs in (("rosbags", decoded), ("mcap_ros2", own)):
        traj = msgs["/eqplan/joint_trajectory"]
        assert list(traj.joint_names) == names, decoder
        assert len(traj.points) == len(m["t"]), decoder
        pos = np.array([p.positions for p in traj.points])
        vel = np.array([p.velocities for p in traj.points])
        t = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in traj.points])
        np.testing.assert_allclose(pos, q, rtol=0, atol=1e-12)
        np.testing.assert_allclose(vel, dq, rtol=0, atol=1e-9)
        np.testing.assert_allclose(t, m["t"], rtol=0, atol=0.5e-9 + 1e-12)
        cables = msgs["/eqplan/cable_trajectory"]
        cable_names = [k for k in m if k.startswith("cable_") and not k.startswith("cable_rate_")]
        assert list(cables.joint_names) == cable_names
        disp = np.array([p.positions for p in cables.points])
        np.testing.assert_allclose(disp, np.column_stack([m[c] for c in cable_names]), rtol=0, atol=1e-12)


def test_duration_rounds_to_the_nanosecond():
    from eqplan.ros import duration

    assert duration(0.0) == {"sec": 0, "nanosec": 0}
    assert duration(11.32) == {"sec": 11, "nanosec": 320_000_000}
    assert duration(1.9999999999) == {"sec": 2, "nanosec": 0}  # rounds up across the second


def _cli(args, capsys):
    code = main(args)
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    return code, err


def _damaged(folder, tmp_path, name, edit):
    """A copy of a result folder whose ``motion.csv`` went through ``edit(lines) -> lines``."""
    import shutil

    copy = tmp_path / name
    shutil.copytree(folder, copy)
    lines = (copy / "motion.csv").read_text().splitlines()
    (copy / "motion.csv").write_text("\n".join(edit(lines)) + "\n")
    return copy


def _set(lines, row, col, value):
    cells = lines[row].split(",")
    cells[col] = value
    return lines[:row] + [",".join(cells)] + lines[row + 1 :]


@pytest.mark.parametrize("command", ["export-ros", "view"])
def test_bad_result_folders_exit_2_with_one_line(command, cable_result, tmp_path, capsys):
    header = (cable_result / "motion.csv").read_text().splitlines()[0].split(",")
    pitch = header.index("pitch_1")
    cases = {
        "missing": (tmp_path / "none", "not found, or not a folder"),
        "nan angle": (_damaged(cable_result, tmp_path, "nan", lambda ls: _set(ls, 5, pitch, "nan")), "finite"),
        "huge angle": (_damaged(cable_result, tmp_path, "huge", lambda ls: _set(ls, 5, pitch, "1e300")), "at most"),
        "time back": (_damaged(cable_result, tmp_path, "back", lambda ls: _set(ls, 5, 0, "0.001")), "must increase"),
        "nan time": (_damaged(cable_result, tmp_path, "nant", lambda ls: _set(ls, 3, 0, "nan")), "finite"),
        "bad phase": (_damaged(cable_result, tmp_path, "ph", lambda ls: _set(ls, 3, 1, "dance")), "phase 'dance'"),
        "text": (_damaged(cable_result, tmp_path, "txt", lambda ls: _set(ls, 3, pitch, "abc")), "is not a number"),
        "ragged": (_damaged(cable_result, tmp_path, "rag", lambda ls: ls[:4] + ["0.5,task"] + ls[5:]), "values"),
        "no column": (
            _damaged(cable_result, tmp_path, "col", lambda ls: [",".join(r.split(",")[:4]) for r in ls]),
            "missing",
        ),
    }
    for case, (folder, message) in cases.items():
        code, err = _cli([command, str(folder), "-o", str(tmp_path / "out.x")], capsys)
        assert code == 2 and len(err) == 1 and message in err[0], (case, err)
        assert not (tmp_path / "out.x").exists(), case
    code, err = _cli([command, str(cable_result), "-o", str(tmp_path)], capsys)
    assert code == 2 and len(err) == 1 and "is a folder, expected a file name" in err[0], err


def test_export_ros_needs_a_motion_and_cables(tmp_path, capsys):
    paper = tmp_path / "paper"
    assert main(["solve", str(ROOT / "problems" / "paper_arc.toml"), "--out", str(paper)]) == 0
    capsys.readouterr()
    code, err = _cli(["export-ros", str(paper), "-o", str(tmp_path / "a.mcap"), "--cables"], capsys)
    assert code == 2 and len(err) == 1 and "has no [cables] table" in err[0], err
    (paper / "motion.csv").unlink()
    code, err = _cli(["export-ros", str(paper), "-o", str(tmp_path / "a.mcap")], capsys)
    assert code == 2 and len(err) == 1 and "motion.csv: not found" in err[0], err
    assert not any(p.name.endswith(".mcap") or ".mcap." in p.name for p in tmp_path.iterdir())


# ------------------------------------------------------------------ the page, without a browser
def test_view_page_of_the_paper_arc_is_one_small_offline_file(cable_result, tmp_path, capsys):
    out = tmp_path / "page.html"
    assert main(["view", str(cable_result), "-o", str(out)]) == 0
    assert capsys.readouterr().out.startswith("wrote")
    html = out.read_text(encoding="utf-8")
    assert len(html.encode()) <= 2_000_000
    assert html.count("window.__VISER_EMBED_DATA__") == 1
    assert not any(p.name.startswith(".page.html.") for p in tmp_path.iterdir())  # no temporary left


def test_z_to_turns_z_onto_each_direction():
    from eqplan.view import z_to

    rng = np.random.default_rng(7)
    d = rng.normal(size=(200, 3))
    d = np.vstack([d, [[0, 0, 1.0]], [[0, 0, -1.0]], [[1e-12, 0, -1.0]]])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    q = z_to(d)
    w, x, y, z = q.T
    # the third column of the quaternion's rotation matrix is R e_z
    rz = np.column_stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
    np.testing.assert_allclose(rz, d, atol=1e-12)  # 1e-12: a few round-offs of unit-sized numbers


def test_matrix_quaternion_round_trip():
    from eqplan.scene import rpy_matrix
    from eqplan.view import matrix_quaternion

    rng = np.random.default_rng(11)
    for rpy in [*rng.uniform(-math.pi, math.pi, size=(100, 3)), (math.pi, 0, 0), (0, math.pi, 0), (0, 0, math.pi)]:
        rot = rpy_matrix(*rpy)
        w, x, y, z = matrix_quaternion(rot)
        back = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
        )
        np.testing.assert_allclose(back, rot, atol=1e-12)


def test_link_clearances_are_the_clearance_per_link():
    """Each link's clearance is the least of its own pairs (brute force over every obstacle and pair);
    their minimum is the body's clearance."""
    from eqplan.scene import (
        SELF_GAP,
        Obstacle,
        Scene,
        clearance,
        link_clearances,
        link_obstacle_distances,
        segment_segment,
    )

    rng = np.random.default_rng(3)
    scene = Scene(
        (
            Obstacle("sphere", center=(0.2, 0.1, 0.5), radius=0.1, name="s"),
            Obstacle("halfspace", center=(0, 0, -0.05), normal=(0, 0, 1.0), name="h"),
        ),
        margin=0.01,
        self_collision=True,
        link_radius=0.02,
    )
    for _ in range(20):
        centres = np.cumsum(np.vstack([np.zeros(3), rng.normal(scale=0.1, size=(12, 3))]), axis=0)
        got = link_clearances(scene, centres)
        a, b = centres[:-1], centres[1:]
        for k in range(len(a)):
            want = min(link_obstacle_distances(a[k : k + 1], b[k : k + 1], ob)[0] - 0.02 for ob in scene.obstacles)
            for other in range(len(a)):
                if abs(other - k) >= SELF_GAP:
                    d = segment_segment(a[k : k + 1], b[k : k + 1], a[other : other + 1], b[other : other + 1])[0]
                    want = min(want, d - 0.04)
            assert got[k] == pytest.approx(want, abs=1e-15)
        assert got.min() == pytest.approx(clearance(scene, centres).clearance, abs=1e-15)


def test_clearance_colors():
    from eqplan.view import CLEARANCE_COLORS, FAR, clearance_colors

    c = clearance_colors(np.array([np.inf, 0.01 + FAR, 0.01, 0.0099, -0.5]), margin=0.01)
    assert tuple(c[0]) == tuple(c[1]) == CLEARANCE_COLORS["far"]
    assert tuple(c[2]) == CLEARANCE_COLORS["margin"]
    assert tuple(c[3]) == tuple(c[4]) == CLEARANCE_COLORS["below"]


def test_a_comparison_folder_names_its_planner_folders(tmp_path, capsys):
    out = tmp_path / "cmp"
    assert (
        main(
            ["compare", str(ROOT / "problems" / "paper_arc.toml"), "--planners", "qp", "--out", str(out), "--no-plots"]
        )
        == 0
    )
    capsys.readouterr()
    code, err = _cli(["view", str(out), "-o", str(tmp_path / "v.html")], capsys)
    assert code == 2 and len(err) == 1 and "a comparison's folder" in err[0] and str(out / "qp") in err[0], err
