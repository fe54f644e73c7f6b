"""Property tests (hypothesis) of the model's invariants."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from eqplan import Arm, active_to_equivalent

angles = st.floats(min_value=-np.radians(15), max_value=np.radians(15), allow_nan=False)


@st.composite
def arms(draw, max_segments=4, max_joints=7):
    n_seg = draw(st.integers(1, max_segments))
    n_joint = draw(st.integers(1, max_joints))
    lengths = tuple(draw(st.lists(st.floats(0.01, 0.3), min_size=n_seg, max_size=n_seg)))
    active = np.array(draw(st.lists(st.tuples(angles, angles), min_size=n_seg, max_size=n_seg)))
    return Arm(n_seg, n_joint, lengths, np.radians(15)), active


@settings(max_examples=60, deadline=None)
@given(arms())
def test_tip_frame_is_a_rigid_motion(case):
    arm, active = case
    t = arm.fk(active)
    r = t[:3, :3]
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-14)
    assert abs(np.linalg.det(r) - 1) < 1e-14
    # the tip is never farther from the base than the straight arm's length
    # ~2Nn roundings of 1.1e-16 each (N <= 4, n <= 7): 1e-14 relative covers them
    assert np.linalg.norm(t[:3, 3]) <= arm.length * (1 + 1e-14)


@settings(max_examples=40, deadline=None)
@given(arms())
def test_straight_arm_tip_is_at_the_sum_of_lengths(case):
    arm, _ = case
    t = arm.fk(np.zeros((arm.segments, 2)))
    np.testing.assert_allclose(t[:3, 3], [0, 0, arm.length], atol=1e-15 * arm.length + 1e-16)
    np.testing.assert_allclose(t[:3, :3], np.eye(3), atol=1e-16)


@settings(max_examples=60, deadline=None)
@given(arms(max_segments=3))
def test_each_segment_lies_in_one_plane(case):
    """The joint centres of a segment with equal angles are coplanar (paper section IV.C),
    the plane containing the segment's base axis, with normal the bend axis (cos beta, sin beta, 0)
    expressed in the segment's base frame."""
    arm, active = case
    frames = arm.chain_frames(active)
    beta, alpha = active_to_equivalent(active)
    for i in range(arm.segments):
        joints = [t for kind, s, _, t in frames if kind == "joint" and s == i + 1]
        base = joints[0]
        tip = [t for kind, s, _, t in frames if kind == "link" and s == i + 1][-1]
        points = np.array([t[:3, 3] for t in joints] + [tip[:3, 3]])
        normal_local = np.array([np.cos(beta[i]), np.sin(beta[i]), 0.0])
        # the segment's base frame is the frame before its first joint: undo that joint
        pre = [t for kind, s, _, t in frames if kind == "link" and s == i]
        rot0 = pre[-1][:3, :3] if pre else np.eye(3)
        normal = rot0 @ normal_local
        offsets = (points - base[:3, 3]) @ normal
        assert np.abs(offsets).max() <= 1e-14 * arm.length + 1e-16


@settings(max_examples=60, deadline=None)
@given(arms(max_segments=3))
def test_swapping_pitch_and_yaw_signs_mirrors_the_arm(case):
    """Negating every yaw mirrors the arm in the x = 0 plane (Rx commutes with the mirror,
    Ry is conjugated into Ry(-yaw))."""
    arm, active = case
    mirrored = active * np.array([1.0, -1.0])
    a, b = arm.fk(active), arm.fk(mirrored)
    m = np.diag([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(m @ a[:3, 3], b[:3, 3], atol=1e-15)
    np.testing.assert_allclose(m @ a[:3, :3] @ m, b[:3, :3], atol=1e-15)
