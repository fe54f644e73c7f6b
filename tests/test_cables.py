"""Cable displacements (ARM.md section 9) against an independent loop over the joints each cable crosses.

Tolerances: the closed form sums the same lengths in another order, so the
two agree to round-off (1e-12 m for displacements of millimetres); the
Jacobian is checked against central differences with step 1e-6 rad, whose
error is ~ h^2 |L'''| ~ 1e-14 m/rad (bound 1e-9 m/rad).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import eqplan
from eqplan.kinematics.cables import Cables, cable_model

from .conftest import ROOT, random_active


def rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def reference(arm, cables: Cables, active) -> np.ndarray:
    """A plain loop: every joint each cable crosses, its length across that joint, minus 2h."""
    r, h, m = cables.radius, cables.disk_offset, cables.per_segment
    out = []
    for i in range(1, arm.segments + 1):
        for k in range(1, m + 1):
            sigma = math.radians(0) + cables.first_angle + (i - 1) * cables.stagger + (k - 1) * 2 * math.pi / m
            w = r * np.array([math.cos(sigma), math.sin(sigma), 0.0])
            ez = np.array([0.0, 0.0, h])
            total = 0.0
            for seg in range(1, i + 1):
                p, y = active[seg - 1]
                last = arm.joints_per_segment if seg < i or cables.routing == "segment" else 1
                for j in range(1, last + 1):
                    rot = rx(p) @ ry(y) if j % 2 == 1 else ry(y) @ rx(p)
                    total += np.linalg.norm(rot @ (w + ez) - (w - ez)) - 2 * h
            out.append(total)
    return np.array(out)


LAYOUTS = [
    Cables(3, 0.012, 0.008, 0.0, math.radians(24.0), "active"),
    Cables(3, 0.012, 0.008, 0.0, math.radians(24.0), "segment"),
    Cables(4, 0.02, 0.0, math.radians(10.0), math.radians(7.0), "segment"),
    Cables(1, 0.01, 0.005, math.radians(45.0), 0.0, "active"),
]


@pytest.mark.parametrize("layout", range(len(LAYOUTS)))
@pytest.mark.parametrize(("segments", "joints"), [(1, 1), (2, 3), (3, 4), (5, 6), (4, 7)])
def test_displacements_equal_the_loop_over_joints(layout, segments, joints):
    cables = LAYOUTS[layout]
    rng = np.random.default_rng(100 * segments + 10 * joints + layout)
    arm = eqplan.Arm(segments, joints, tuple(rng.uniform(0.05, 0.2, segments)), math.radians(15))
    model = cable_model(arm, cables)
    for active in random_active(rng, arm, 20):  # the model's formula, in CasADi's VM (no compilation)
        disp = np.asarray(model.function(active.reshape(-1))[0]).ravel()
        np.testing.assert_allclose(disp, reference(arm, cables, active), rtol=0, atol=1e-12)


@pytest.mark.parametrize("layout", range(len(LAYOUTS)))
def test_zero_at_the_straight_arm_and_jacobian_by_differences(layout):
    cables = LAYOUTS[layout]
    arm = eqplan.Arm(3, 4, (0.1, 0.08, 0.12), math.radians(15))
    model = cable_model(arm, cables)
    disp, _ = model(np.zeros((3, 2)))
    np.testing.assert_array_equal(disp, np.zeros_like(disp))
    rng = np.random.default_rng(layout)
    h = 1e-6
    for active in random_active(rng, arm, 5):
        _, jac = model(active)
        q = active.reshape(-1)
        fd = np.column_stack(
            [(model((q + h * e).reshape(3, 2))[0] - model((q - h * e).reshape(3, 2))[0]) / (2 * h) for e in np.eye(6)]
        )
        np.testing.assert_allclose(jac, fd, rtol=0, atol=1e-9)


def test_path_derivatives_are_the_chain_rule():
    """``along``: L' = J_L q' and L'' against differences of L along a curve q(s)."""
    cables = LAYOUTS[1]
    arm = eqplan.Arm(3, 3, (0.1,) * 3, math.radians(15))
    model = cable_model(arm, cables)
    rng = np.random.default_rng(4)
    a, b, c = (rng.uniform(-0.2, 0.2, 6) for _ in range(3))
    s = np.linspace(0.2, 0.8, 7)

    def q(s):
        return a + b * s[:, None] + c * s[:, None] ** 2

    dq, ddq = np.broadcast_to(b, (7, 6)) + 2 * c * s[:, None], np.broadcast_to(2 * c, (7, 6))
    disp, d1, d2 = model.along(q(s), dq, ddq)
    h = 1e-4
    lp, lm = model.along(q(s + h), dq, ddq)[0], model.along(q(s - h), dq, ddq)[0]
    np.testing.assert_allclose(d1, (lp - lm) / (2 * h), atol=1e-9)  # error ~ h^2 |L'''| ~ 1e-10
    np.testing.assert_allclose(d2, (lp - 2 * disp + lm) / h**2, atol=1e-6)  # ~ h^2 |L''''| + 1e-16 / h^2
    for k in range(7):
        np.testing.assert_allclose(d1[k], model(q(s)[k].reshape(3, 2))[1] @ dq[k], atol=1e-15)


def test_cable_columns_in_the_result_files(tmp_path):
    arm = eqplan.Arm(2, 3, (0.1, 0.1), math.radians(15))
    tip = arm.fk_chain(np.radians([[[8.0, -5.0], [6.0, 9.0]]]))[0]
    p, a = (", ".join(f"{v:.17g}" for v in x) for x in (tip[:3, 3], tip[:3, 2]))
    text = (
        "[arm]\nsegments = 2\njoints_per_segment = 3\nlink_length = 0.1\njoint_limit_deg = 15.0\n"
        f'[task]\nkind = "waypoints"\npoints = [[{p}]]\ndirection = [{a}]\nnode_time = 0.1\n'
        "[cables]\nper_segment = 3\nradius = 0.012\ndisk_offset = 0.008\nmax_speed = 0.01\n"
        '[motion]\ntiming = "fastest"\n'  # the approach as fast as the limits allow, not rounded to the grid
    )
    (tmp_path / "p.toml").write_text(text)
    # 2 segments (4 angles) for a 5-equation target: least squares, to the tolerance since the pose is reachable
    assert eqplan.cli.main(["solve", str(tmp_path / "p.toml"), "--out", str(tmp_path / "out"), "--planner", "nlp"]) == 0
    from eqplan.results import read_trajectory_csv

    traj = read_trajectory_csv(tmp_path / "out" / "trajectory.csv")
    motion = read_trajectory_csv(tmp_path / "out" / "motion.csv")
    names = [f"cable_{i}_{k}" for i in (1, 2) for k in (1, 2, 3)]
    problem = eqplan.load_problem(tmp_path / "p.toml")
    assert problem.cables.stagger == pytest.approx(math.radians(60.0))  # default 360 / (m N)
    active = np.array([[traj["pitch_1"][0], traj["yaw_1"][0]], [traj["pitch_2"][0], traj["yaw_2"][0]]])
    np.testing.assert_allclose([traj[n][0] for n in names], reference(problem.arm, problem.cables, active), atol=1e-12)
    for n in names:
        assert motion[n][0] == 0.0  # the straight start
        rate = motion[n.replace("cable_", "cable_rate_")]
        assert np.abs(rate).max() <= 0.01 * (1 + 1e-6)
        assert np.abs(np.diff(motion[n]) / np.diff(motion["t"])).max() <= 0.01 * (1 + 1e-6)
    # and the speed limit binds: it is what makes the approach as long as it is
    assert max(np.abs(motion[n.replace("cable_", "cable_rate_")]).max() for n in names) >= 0.01 * 0.99


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ("per_segment = 0\nradius = 0.01\ndisk_offset = 0.0", r"\[cables\] per_segment: expected an integer >= 1"),
        ("per_segment = 3\nradius = -0.01\ndisk_offset = 0.0", r"\[cables\] radius: expected a number > 0"),
        ('per_segment = 3\nradius = 0.01\ndisk_offset = 0.0\nrouting = "all"', r"\[cables\] routing: expected one of"),
        ("per_segment = 3\nradius = 0.01\ndisk_offset = 0.0\nmax_speed = 0", r"\[cables\] max_speed: expected a numb"),
        ("per_segment = 3\nradius = 0.01", r"\[cables\] disk_offset: missing"),
        ("per_segment = 3\nradius = 0.01\ndisk_offset = 0.0\nspeed = 1", r"cables.speed: unknown key"),
    ],
)
def test_bad_cables_table(tmp_path, table, message):
    (tmp_path / "p.toml").write_text(
        "[arm]\nsegments = 2\njoints_per_segment = 3\nlink_length = 0.1\njoint_limit_deg = 15.0\n"
        '[task]\nkind = "waypoints"\npoints = [[0.05, 0.02, 0.56]]\ndirection = [0.3, 0.1, 1.0]\nnode_time = 0.1\n'
        f"[cables]\n{table}\n"
    )
    with pytest.raises(eqplan.ProblemError, match=message):
        eqplan.load_problem(tmp_path / "p.toml")


@pytest.mark.parametrize("timing", ["task", "fastest"])
def test_cable_speed_holds_at_every_row_with_wide_cable_radii(tmp_path, timing):
    """Cables 0.2 m from the axis and a 1 cm/s limit: every row's cable rate, and the finite-difference
    speed between rows, within the limit (ARM.md's 1e-6 relative).  The checks of the timing used to
    sample the approach more coarsely than the motion does: 0.7 % over between its samples."""
    from eqplan.results import read_trajectory_csv, write_results

    text = (ROOT / "problems" / "paper_arc.toml").read_text()
    text += f'\n[motion]\ntiming = "{timing}"\n[cables]\nper_segment = 3\nradius = 0.2\ndisk_offset = 0.008\n'
    text += "max_speed = 0.01\n"
    path = tmp_path / "wide.toml"
    path.write_text(text)
    traj = eqplan.solve(eqplan.load_problem(path), "qp")
    files = write_results(traj, tmp_path / "out")
    m = read_trajectory_csv(files["motion.csv"])
    lengths = np.column_stack([m[k] for k in m if k.startswith("cable_") and not k.startswith("cable_rate")])
    rates = np.column_stack([m[k] for k in m if k.startswith("cable_rate")])
    assert np.abs(rates).max() <= 0.01 * (1 + 1e-6)
    assert np.abs(np.diff(lengths, axis=0) / np.diff(m["t"])[:, None]).max() <= 0.01 * (1 + 1e-6)
    assert np.abs(rates).max() >= 0.0099  # the limit binds: the check is not vacuous
