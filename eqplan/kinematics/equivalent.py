"""The equivalent arm (paper section III), exact and in closed form.

One segment of the real arm is ``n`` universal joints that all take the same
``(pitch, yaw)``; joint ``j`` odd is ``Rx(pitch) Ry(yaw)``, ``j`` even is
``Ry(yaw) Rx(pitch)``, each followed by ``Trans(z, L)``.

Swing-twist decomposition of the first joint about the local z axis,
``Rx(pitch) Ry(yaw) = S * Rz(tau)``, gives a swing ``S`` about the unit axis
``u = (cos beta, sin beta, 0)`` by the angle ``alpha``; the even joints carry the
opposite twist.  Then the whole segment is, frame for frame,

    T_seg = Rz(beta) * prod_{j=1..n} (Rx(alpha) Trans(z, L)) * Rz(-beta) * Rz(tau)^[n odd]

(paper eq. 5 with the ``Rz(-beta)`` that carries the frame to the next
segment, and the residual twist of an odd joint count).  With the half angle
``h = alpha / 2``, ``v = sin(h) u`` and ``G_m = sin(m h) / sin(h)`` the sums
over the ``n`` bends are closed forms:

    rotation   quaternion (cos(n h), G_n v_x, G_n v_y, 0)
    position   L * (G_n G_{n+1} v_y,  -G_n G_{n+1} v_x,  G_n cos((n+1) h))

``G_m`` is an even, smooth function of ``h``; it is evaluated as a function of
``x = sin^2 h`` with a Taylor series near ``x = 0`` so that values and
automatic derivatives stay exact at the straight segment, where the paper's
``(beta, alpha)`` are singular.  Nothing here loops over ``n``.
"""

from __future__ import annotations

from .rotations import qmul, qrotate

#: ``(n+1)^2 x`` below this uses the series of ``G_n`` and ``G_{n+1}``.  The first
#: omitted term, ``c_4 x^4`` with ``|c_4| <= m^9 / 9!`` and ``<= 0.08 m`` for small m, is
#: below 1e-17 relative there (checked against 40-digit arithmetic: the series and
#: the closed form agree with exact values to 1e-15 for n = 1..9); above it the
#: closed form's derivative loses at most ``1e-16 / (m^2 x) = 1e-12`` relative to cancellation.
_SERIES_BELOW = 1e-4


def _series(m: int, x):
    """``G_m = sin(m h) / sin(h)`` near the straight segment, from ``x = sin^2 h``.

    ``m [1 - (m^2-1) x / 6 + (m^2-1)(m^2-9) x^2 / 120 - (m^2-1)(m^2-9)(m^2-25) x^3 / 5040]``,
    the series of ``sin(m asin s) / s`` (exact for odd ``m <= 7``).
    """
    k1 = (m * m - 1) / 6.0
    k2 = k1 * (m * m - 9) / 20.0
    k3 = k2 * (m * m - 25) / 42.0
    return m * (1.0 - x * (k1 - x * (k2 - x * k3)))


def bend_ratios(n: int, x, c, xp):
    """``(G_n, G_{n+1}, cos(n h), cos((n+1) h))`` for ``x = sin^2 h``, ``c = cos h >= 0``.

    ``G_m = sin(m h) / sin(h)``.  Closed form from one ``sin``/``cos`` pair of
    ``n h`` where ``n^2 x`` is not small, the series of :func:`_series` where it is,
    so that values and derivatives are accurate down to and at ``h = 0``.
    """
    small = (n + 1) * (n + 1) * x < _SERIES_BELOW
    # The closed form sees a harmless x where the series is used, so that no
    # inf/NaN of sqrt'(0) leaks into reverse-mode derivatives (0 * inf = NaN).
    xs = xp.where(small, 1.0, x)
    s = xp.sqrt(xs)
    h = xp.atan2(s, c)
    sn, cn = xp.sin(n * h), xp.cos(n * h)
    sn1 = sn * c + cn * s  # sin((n+1) h)
    g0 = xp.where(small, _series(n, x), sn / s)
    g1 = xp.where(small, _series(n + 1, x), sn1 / s)
    cos_nh = xp.where(small, g1 - c * g0, cn)  # cos(n h) = G_{n+1} - cos(h) G_n
    cos_n1h = c * cos_nh - x * g0  # cos((n+1) h) = cos(h) cos(n h) - sin(h) sin(n h)
    return g0, g1, cos_nh, cos_n1h


def swing_twist(pitch, yaw, xp):
    """Swing and twist of ``Rx(pitch) Ry(yaw)`` about the local z axis.

    Returns ``(c, vx, vy, tw, tz)``: the swing quaternion is ``(c, vx, vy, 0)``
    with ``c = cos(alpha/2) > 0`` and ``(vx, vy) = sin(alpha/2) u``; the twist
    quaternion is ``(tw, 0, 0, tz)``, i.e. ``tau = 2 atan2(tz, tw)``.
    Smooth everywhere for ``|pitch|, |yaw| < 90 deg``.
    """
    cp, sp = xp.cos(pitch / 2), xp.sin(pitch / 2)
    cy, sy = xp.cos(yaw / 2), xp.sin(yaw / 2)
    w, x, y, z = cp * cy, sp * cy, cp * sy, sp * sy  # quaternion of Rx(p) Ry(y)
    r = xp.sqrt(w * w + z * z)
    return r, (w * x - y * z) / r, (w * y + x * z) / r, w / r, z / r


def segment(pitch, yaw, n: int, length, xp):
    """One segment's end frame in its base frame: ``(quaternion, position)``.

    pitch, yaw: active angles in [rad]; n: joints in the segment;
    length: link length in [m]; xp: back-end (see :mod:`.rotations`).
    """
    c, vx, vy, tw, tz = swing_twist(pitch, yaw, xp)
    x = vx * vx + vy * vy  # sin^2(alpha/2)
    g0, g1, cos_nh, cos_n1h = bend_ratios(n, x, c, xp)
    q = (cos_nh, g0 * vx, g0 * vy, 0.0 * vx)
    if n % 2 == 1:
        q = qmul(q, (tw, 0.0, 0.0, tz))
    gg = g0 * g1
    p = (length * gg * vy, -length * gg * vx, length * g0 * cos_n1h)
    return q, p


def compose(segments):
    """Compose ``[(q_i, p_i), ...]`` base to tip; returns every segment end frame."""
    q = (1.0, 0.0, 0.0, 0.0)
    p = (0.0, 0.0, 0.0)
    frames = []
    for qi, pi in segments:
        d = qrotate(q, pi)
        p = (p[0] + d[0], p[1] + d[1], p[2] + d[2])
        q = qmul(q, qi)
        frames.append((q, p))
    return frames


def arm_frames(pitch, yaw, joints_per_segment: int, lengths, xp):
    """Frames ``(q, p)`` of every segment end for the active angles.

    pitch, yaw: sequences of N active angles [rad] (scalars, arrays or SX);
    lengths: N link lengths [m].
    """
    return compose(segment(pitch[i], yaw[i], joints_per_segment, lengths[i], xp) for i in range(len(lengths)))


def joint_centre_points(pitch, yaw, joints_per_segment: int, lengths, xp):
    """Every joint centre ``(x, y, z)``, base origin first (ARM.md section 7: the origin of the frame after
    ``k`` subsegments), for the active angles: the position after ``j`` bends of a segment is the segment
    end's closed form with ``j`` in place of ``n``, carried by the frames of the segments before it.

    pitch, yaw: sequences of N active angles [rad] (scalars, arrays or SX); lengths: N link lengths [m].
    The base origin is ``(0.0, 0.0, 0.0)`` (plain numbers, whatever the back-end).
    """
    out = [(0.0, 0.0, 0.0)]
    frame_q, frame_p = (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    for i, length in enumerate(lengths):
        for j in range(1, joints_per_segment + 1):
            _, local = segment(pitch[i], yaw[i], j, length, xp)
            d = qrotate(frame_q, local)
            out.append(tuple(frame_p[k] + d[k] for k in range(3)))
        whole = segment(pitch[i], yaw[i], joints_per_segment, length, xp)
        frame_q, frame_p = compose([(frame_q, frame_p), whole])[-1]
    return out
