"""The URDF export, checked by two third-party readers (Pinocchio and yourdfpy).

Tolerance 1e-12 (frames, positions in units of the arm's length): both
libraries compose the same 2Nn rotations as eqplan's chain, so they agree to
round-off, ~1e-15.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import yourdfpy

import eqplan
from eqplan.cli import main
from eqplan.results import read_trajectory_csv, write_results
from eqplan.urdf import active_joint_names, arm_urdf

from .conftest import random_active, write_waypoints

TOL = 1e-12

ARMS = [
    eqplan.Arm(5, 6, (0.1,) * 5, np.radians(15)),
    eqplan.Arm(3, 5, (0.08, 0.12, 0.05), np.radians(20)),
    eqplan.Arm(1, 1, (0.2,), np.radians(10)),
]


def pinocchio_model(arm, tmp_path):
    path = tmp_path / "arm.urdf"
    path.write_text(arm_urdf(arm))
    model = pin.buildModelFromUrdf(str(path), mimic=True)
    return model, model.createData(), path


def pinocchio_q(model, arm, active):
    q = np.zeros(model.nq)
    for name, value in zip(active_joint_names(arm), np.asarray(active).reshape(-1), strict=True):
        q[model.joints[model.getJointId(name)].idx_q] = value
    return q


@pytest.mark.parametrize("arm", ARMS, ids=lambda a: f"{a.segments}x{a.joints_per_segment}")
def test_pinocchio_tip_frame_equals_eqplan(arm, tmp_path):
    model, data, _ = pinocchio_model(arm, tmp_path)
    assert model.nq == arm.dof  # the passive joints are mimic joints, not coordinates
    assert model.njoints - 1 == arm.axes  # every revolute axis is a joint
    tip = model.getFrameId("tip")
    rng = np.random.default_rng(arm.segments * 17 + arm.joints_per_segment)
    for active in random_active(rng, arm, 30):
        pin.framesForwardKinematics(model, data, pinocchio_q(model, arm, active))
        t = data.oMf[tip].homogeneous
        np.testing.assert_allclose(t, arm.fk_chain(active), rtol=0, atol=TOL * arm.length)
        np.testing.assert_allclose(t, arm.fk(active), rtol=0, atol=TOL * arm.length)
    # the limits are the box
    np.testing.assert_allclose(model.upperPositionLimit, arm.joint_limit, rtol=0, atol=0)
    np.testing.assert_allclose(model.lowerPositionLimit, -arm.joint_limit, rtol=0, atol=0)


@pytest.mark.parametrize("arm", ARMS, ids=lambda a: f"{a.segments}x{a.joints_per_segment}")
def test_yourdfpy_tip_frame_equals_eqplan(arm, tmp_path):
    path = tmp_path / "arm.urdf"
    path.write_text(arm_urdf(arm))
    robot = yourdfpy.URDF.load(str(path))
    assert robot.actuated_joint_names == active_joint_names(arm)
    rng = np.random.default_rng(arm.segments * 19 + arm.joints_per_segment)
    for active in random_active(rng, arm, 10):
        robot.update_cfg(dict(zip(active_joint_names(arm), active.reshape(-1), strict=True)))
        t = robot.get_transform("tip", "base_link")
        np.testing.assert_allclose(t, arm.fk_chain(active), rtol=0, atol=TOL * arm.length)
    # every link of the chain has a cylinder to draw
    cylinders = [v for link in robot.robot.links for v in link.visuals if v.geometry.cylinder is not None]
    assert len(cylinders) == arm.segments * arm.joints_per_segment


def test_replayed_trajectory_reproduces_its_errors(paper, tmp_path):
    traj = eqplan.solve(paper, "qp")
    files = write_results(traj, tmp_path / "qp")
    cols = read_trajectory_csv(files["trajectory.csv"])
    model, data, _ = pinocchio_model(paper.arm, tmp_path)
    tip = model.getFrameId("tip")
    n = paper.arm.segments
    for k in range(len(cols["node"])):
        active = [[cols[f"pitch_{i}"][k], cols[f"yaw_{i}"][k]] for i in range(1, n + 1)]
        pin.framesForwardKinematics(model, data, pinocchio_q(model, paper.arm, active))
        t = data.oMf[tip]
        p_t = np.array([cols["px"][k], cols["py"][k], cols["pz"][k]])
        a_t = np.array([cols["ax"][k], cols["ay"][k], cols["az"][k]])
        a = t.rotation[:, 2]
        pos = np.linalg.norm(t.translation - p_t)
        ang = np.degrees(np.arctan2(np.linalg.norm(np.cross(a, a_t)), a @ a_t))
        assert abs(pos - cols["pos_err_m"][k]) <= 1e-13  # round-off of two 60-axis products
        assert abs(ang - cols["dir_err_deg"][k]) <= 1e-11
        assert pos <= 1e-12 and ang <= 1e-10


def test_cli_export_urdf(tmp_path):
    out = tmp_path / "arm.urdf"
    assert main(["export-urdf", "-o", str(out)]) == 0
    model = pin.buildModelFromUrdf(str(out), mimic=True)
    assert model.nq == 10


def test_cli_animate(tmp_path):
    arm = eqplan.Arm(2, 2, (0.1, 0.1), np.radians(15))
    frames = arm.fk_chain(np.radians([[[3.0, 1.0], [2.0, -2.0]], [[4.0, 1.0], [2.0, -1.0]], [[5.0, 2.0], [1.0, 0.0]]]))
    problem = write_waypoints(tmp_path / "small.toml", 2, 2, frames[:, :3, 3], frames[:, :3, 2], node_time=1.0)
    out = tmp_path / "res"
    assert main(["solve", str(problem), "--out", str(out)]) == 0
    assert main(["animate", str(out)]) == 0
    from PIL import Image

    from eqplan.results import read_trajectory_csv

    duration = read_trajectory_csv(out / "motion.csv")["t"][-1]  # the approach and the task, at 10 frames/s
    with Image.open(out / "animation.gif") as gif:
        assert gif.n_frames == int(np.floor(duration * 10 + 1e-9)) + 1
    assert main(["animate", str(tmp_path / "nothing")]) == 2
