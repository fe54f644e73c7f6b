"""Active angles <-> the paper's (beta, alpha), and the facts ARM.md section 2 states."""

from __future__ import annotations

import numpy as np
import pytest

from eqplan import Arm, active_to_equivalent, equivalent_to_active
from eqplan.kinematics.coordinates import relaxed_alpha_max
from eqplan.kinematics.rotations import rot_x, rot_z

from .conftest import random_active

RAD = 1e-12  # round trips: a few atan2/sin/cos evaluations, each ~1e-16 rad, so 1e-12 is generous


def test_round_trip_active():
    rng = np.random.default_rng(11)
    arm = Arm(6, 3, (0.1,) * 6, np.radians(15))
    active = random_active(rng, arm, 2000)
    active[:50] *= 1e-9  # tiny bends
    active[50:60] = 0.0  # exactly straight
    beta, alpha = active_to_equivalent(active)
    assert np.all(np.isfinite(beta)) and np.all(np.isfinite(alpha))
    back = equivalent_to_active(beta, alpha)
    assert np.abs(back - active).max() <= RAD


def test_round_trip_equivalent():
    rng = np.random.default_rng(12)
    beta = rng.uniform(-np.pi, np.pi, (500, 4))
    alpha = rng.uniform(1e-6, np.radians(21), (500, 4))
    b2, a2 = active_to_equivalent(equivalent_to_active(beta, alpha))
    assert np.abs(a2 - alpha).max() <= RAD
    # beta is an angle: compare on the circle
    assert np.abs(np.angle(np.exp(1j * (b2 - beta)))).max() <= 1e-9  # 1e-9: beta's precision is RAD / alpha


def test_straight_convention():
    beta, alpha = active_to_equivalent(np.zeros((3, 2)))
    np.testing.assert_array_equal(beta, 0.0)
    np.testing.assert_array_equal(alpha, 0.0)


def test_cos_alpha_is_cos_pitch_cos_yaw():
    """Paper eqs. 21-23."""
    rng = np.random.default_rng(13)
    active = rng.uniform(-0.5, 0.5, (1000, 1, 2))
    _, alpha = active_to_equivalent(active)
    np.testing.assert_allclose(np.cos(alpha[:, 0]), np.cos(active[:, 0, 0]) * np.cos(active[:, 0, 1]), atol=1e-15)


def test_relaxed_limit_is_looser_than_the_box():
    """A configuration inside the paper's eq. 29 that needs more than 15 deg on one axis."""
    lim = np.radians(15)
    amax = relaxed_alpha_max(lim)
    assert np.degrees(amax) == pytest.approx(21.0906, abs=1e-4)  # ARM.md: 21.09 deg
    # the bend alpha_max about the x axis (beta = 0) is pitch = alpha_max, yaw = 0
    active = equivalent_to_active(np.array([0.0]), np.array([amax * 0.999]))
    arm = Arm(1, 6, (0.1,), lim)
    assert arm.relaxed.violation(active[None])[0, 0] == 0.0
    assert np.degrees(np.abs(active).max()) > 21.0
    assert np.degrees(arm.box.violation(active).max()) > 6.0
    # and the box lies inside the circle: every corner has alpha == alpha_max
    corners = np.array([[[lim, lim]], [[-lim, lim]]])
    _, alpha = active_to_equivalent(corners)
    np.testing.assert_allclose(alpha, amax, atol=1e-15)


def _paper_segment(beta, alpha, n, length):
    """Paper eq. 5 as printed: Rz(beta) * prod (Rx(alpha) Trans(z, L)), no Rz(-beta)."""
    t = np.eye(4)
    t[:3, :3] = rot_z(beta, np)
    for _ in range(n):
        step = np.eye(4)
        step[:3, :3] = rot_x(alpha, np)
        link = np.eye(4)
        link[2, 3] = length
        t = t @ step @ link
    return t


def test_paper_eq5_chained_per_segment_is_wrong_by_metres():
    """ARM.md section 2: eq. 24 per segment with eqs. 5-6 does not carry the frames through."""
    rng = np.random.default_rng(14)
    arm = Arm(5, 6, (0.1,) * 5, np.radians(15))
    worst = 0.0
    for active in random_active(rng, arm, 20):
        beta, alpha = active_to_equivalent(active)
        t = np.eye(4)
        for i in range(arm.segments):
            t = t @ _paper_segment(beta[i], alpha[i], arm.joints_per_segment, 0.1)
        worst = max(worst, np.linalg.norm(t[:3, 3] - arm.fk_chain(active)[:3, 3]))
    assert worst > 0.5  # metres off, while eqplan's model agrees to 1e-12 (test_kinematics)


@pytest.mark.parametrize("n", [2, 4, 6])
def test_even_segment_is_a_twist_free_planar_bend(n):
    """Even n: one segment equals Rz(beta) Bend(alpha) Rz(-beta), frame for frame."""
    rng = np.random.default_rng(15 + n)
    arm = Arm(1, n, (0.1,), np.radians(15))
    for active in random_active(rng, arm, 20):
        beta, alpha = active_to_equivalent(active)
        ref = _paper_segment(beta[0], alpha[0], n, 0.1)
        unrot = np.eye(4)
        unrot[:3, :3] = rot_z(-beta[0], np)
        np.testing.assert_allclose(arm.fk_chain(active), ref @ unrot, atol=1e-14)


@pytest.mark.parametrize("n", [1, 3, 5])
def test_odd_segment_matches_position_and_axis_but_not_the_roll(n):
    rng = np.random.default_rng(25 + n)
    arm = Arm(1, n, (0.1,), np.radians(15))
    rolls = []
    for active in random_active(rng, arm, 20):
        beta, alpha = active_to_equivalent(active)
        ref = _paper_segment(beta[0], alpha[0], n, 0.1)
        unrot = np.eye(4)
        unrot[:3, :3] = rot_z(-beta[0], np)
        ref = ref @ unrot
        t = arm.fk_chain(active)
        np.testing.assert_allclose(t[:3, 3], ref[:3, 3], atol=1e-14)
        np.testing.assert_allclose(t[:3, 2], ref[:3, 2], atol=1e-14)
        rolls.append(np.abs(t[:3, 0] - ref[:3, 0]).max())
    assert max(rolls) > 1e-3  # the residual twist of the odd joint
