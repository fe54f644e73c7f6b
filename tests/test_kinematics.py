"""The equivalent arm against the 2Nn-axis chain, and known answers.

Tolerance: both models compose at most 2Nn rotations in double precision,
each adding ~1e-16 relative error, so they agree to ~2Nn * 1e-16 (about 1e-14
for N = 8, n = 9) times the arm's length in position and ~1e-14 in rotation
entries; the issue's bound, 1e-12 (times the length), leaves a 100x margin.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from eqplan import Arm

from .conftest import random_active

TOL = 1e-12


def assert_frames_equal(arm, a, b):
    assert a.shape == b.shape
    pos = np.abs(a[..., :3, 3] - b[..., :3, 3]).max()
    rot = np.abs(a[..., :3, :3] - b[..., :3, :3]).max()
    assert pos <= TOL * arm.length, f"position differs by {pos:.3g} m on {arm.describe()}"
    assert rot <= TOL, f"rotation differs by {rot:.3g} on {arm.describe()}"
    np.testing.assert_array_equal(a[..., 3, :], np.broadcast_to([0, 0, 0, 1], a[..., 3, :].shape))


def reference_chain(arm, active):
    """A direct numpy product of 4x4 matrices, written independently of eqplan's chain."""
    t = np.eye(4)
    for i in range(arm.segments):
        p, y = active[i]
        rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
        ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
        for j in range(1, arm.joints_per_segment + 1):
            joint = np.eye(4)
            joint[:3, :3] = rx @ ry if j % 2 == 1 else ry @ rx
            link = np.eye(4)
            link[2, 3] = arm.link_lengths[i]
            t = t @ joint @ link
    return t


@pytest.mark.parametrize("segments", range(1, 9))
@pytest.mark.parametrize("joints", range(1, 10))
def test_equivalent_equals_chain_random(segments, joints):
    rng = np.random.default_rng(1000 * segments + joints)
    lengths = tuple(rng.uniform(0.02, 0.2, segments))  # mixed link lengths
    arm = Arm(segments, joints, lengths, np.radians(15))
    active = random_active(rng, arm, 40)
    assert_frames_equal(arm, arm.fk(active), arm.fk_chain(active))


@pytest.mark.parametrize("joints", [1, 2, 5, 6])
def test_box_corners_and_special_angles(joints):
    arm = Arm(3, joints, (0.1, 0.07, 0.12), np.radians(15))
    lim = arm.joint_limit
    corners = np.array(list(itertools.product([-lim, lim], repeat=6))).reshape(-1, 3, 2)
    special = []
    for v in [0.0, 1e-9, -1e-9, 1e-12, 1e-5]:  # exactly straight and tiny bends
        for pattern in itertools.product([0.0, v], repeat=2):
            special.append(np.tile(pattern, (3, 1)))
    mixed = np.array([[[0, 0], [1e-9, -1e-9], [lim, 0]], [[0, lim], [0, 0], [-1e-9, 0]]])
    active = np.concatenate([corners, np.array(special), mixed])
    assert_frames_equal(arm, arm.fk(active), arm.fk_chain(active))


def test_batch_equals_single_and_reference():
    """Large batches (compiled map) agree with single calls and with a plain numpy chain."""
    rng = np.random.default_rng(7)
    arm = Arm(5, 6, (0.1,) * 5, np.radians(15))
    active = random_active(rng, arm, 5000)
    batch = arm.fk(active)
    for k in rng.choice(len(active), 20, replace=False):
        assert_frames_equal(arm, batch[k], arm.fk(active[k]))
        assert_frames_equal(arm, batch[k], reference_chain(arm, active[k]))
    assert_frames_equal(arm, arm.fk_chain(active), batch)


def test_straight_arm_tip():
    arm = Arm(4, 3, (0.1, 0.2, 0.05, 0.3), np.radians(15))
    t = arm.fk(np.zeros((4, 2)))
    np.testing.assert_allclose(t, np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1.95], [0, 0, 0, 1]]), atol=1e-15)


def test_single_pitch_bends_in_yz_plane():
    """Known answer: a 1 x n arm with pitch p only is a planar arc of n bends by p about x."""
    n, length, p = 6, 0.1, np.radians(10)
    arm = Arm(1, n, (length,), np.radians(15))
    t = arm.fk(np.array([[p, 0.0]]))
    y = -length * sum(np.sin(j * p) for j in range(1, n + 1))
    z = length * sum(np.cos(j * p) for j in range(1, n + 1))
    np.testing.assert_allclose(t[:3, 3], [0, y, z], atol=1e-15)
    c, s = np.cos(n * p), np.sin(n * p)
    np.testing.assert_allclose(t[:3, :3], [[1, 0, 0], [0, c, -s], [0, s, c]], atol=1e-15)


def test_chain_frames_end_at_tip():
    rng = np.random.default_rng(3)
    arm = Arm(2, 3, (0.1, 0.2), np.radians(15))
    active = random_active(rng, arm, 1)[0]
    frames = arm.chain_frames(active)
    assert len(frames) == 2 * arm.segments * arm.joints_per_segment  # a joint and a link frame per joint
    assert frames[-1][0] == "link"
    np.testing.assert_allclose(frames[-1][3], arm.fk_chain(active), atol=1e-15)
    # consecutive joint and link frames of one link are one link length apart
    joint, link = frames[0][3], frames[1][3]
    assert np.isclose(np.linalg.norm(link[:3, 3] - joint[:3, 3]), 0.1, atol=1e-15)


def test_shape_errors():
    arm = Arm(2, 2, (0.1, 0.1), np.radians(15))
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 2, 2\)"):
        arm.fk(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="segments"):
        Arm(0, 2, (), 0.2)
    with pytest.raises(ValueError, match="link_lengths"):
        Arm(2, 2, (0.1, -0.1), 0.2)


def test_direction_angle_is_the_rotation_angle_down_to_round_off():
    """The verifier's direction error: unit vectors rotated by known angles about a perpendicular axis,
    from 1e-12 rad to pi - 1e-9 rad, give those angles back to 4e-16 rad (2 ulp of 1: the rotated vectors
    are themselves built to about that; measured 1.1e-16), since atan2 of |a x b| and a . b has no
    cancellation at either end (arccos of the dot product is 2e-8 rad off near 0 here); and the same bits
    as numpy's cross product and sums."""
    from eqplan.verify import direction_angle

    rng = np.random.default_rng(16)
    a = rng.normal(size=(400, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    axis = np.cross(a, rng.normal(size=(400, 3)))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.concatenate([np.geomspace(1e-12, 1.0, 200), np.pi - np.geomspace(1e-9, 1.0, 200)])
    # Rodrigues with the axis perpendicular to a: b = a cos t + (k x a) sin t
    b = a * np.cos(angle)[:, None] + np.cross(axis, a) * np.sin(angle)[:, None]
    got = direction_angle(a, b)
    assert np.abs(got - angle).max() <= 4e-16
    reference = np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))
    np.testing.assert_array_equal(got, reference)
