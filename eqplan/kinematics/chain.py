"""The original arm: the 2*N*n-axis chain of ARM.md section 1, joint by joint.

``T = prod_i prod_j J(i, j) Trans(z, L_i)`` with ``J(i, j) = Rx(pitch_i) Ry(yaw_i)``
for odd ``j`` and ``Ry(yaw_i) Rx(pitch_i)`` for even ``j`` (Pitch-Yaw-Yaw-Pitch).
This is the reference every other model and every planner is checked against.
"""

from __future__ import annotations

from .rotations import rot_x, rot_y


def mat3mul(a, b):
    """Product of two 3x3 matrices given as nested rows (any back-end)."""
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def chain_frames(pitch, yaw, joints_per_segment: int, lengths, xp):
    """Frames along the chain, base to tip, as ``(kind, segment, joint, R, p)``.

    ``kind`` is ``"joint"`` for the frame just after universal joint ``(i, j)``
    (at the joint centre) and ``"link"`` for the frame at that link's tip.
    ``R`` is a 3x3 nested-row matrix, ``p`` a 3-tuple; indices are 1-based.
    """
    eye = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    r, p = eye, (0.0, 0.0, 0.0)
    frames = []
    for i, length in enumerate(lengths):
        rx, ry = rot_x(pitch[i], xp), rot_y(yaw[i], xp)
        odd, even = mat3mul(rx, ry), mat3mul(ry, rx)
        for j in range(1, joints_per_segment + 1):
            r = mat3mul(r, odd if j % 2 == 1 else even)
            frames.append(("joint", i + 1, j, r, p))
            p = (p[0] + length * r[0][2], p[1] + length * r[1][2], p[2] + length * r[2][2])
            frames.append(("link", i + 1, j, r, p))
    return frames
