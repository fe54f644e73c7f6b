"""Scenes (ARM.md section 7): the arm's body as capsules, the obstacles, and the clearance between them.

The body: joint centre 0 is the base origin, joint centre ``k`` (k = 1..N n)
the origin of the frame after ``k`` subsegments; link ``k`` joins centres
``k`` and ``k + 1`` and the body is a capsule of radius ``link_radius``
around each link.  The clearance of a configuration is the smallest of

* ``distance(link k, obstacle) - link_radius`` over every link and obstacle
  (for a halfspace the signed distance, negative inside the solid), and,
  with ``self_collision``,
* ``distance(link k, link l) - 2 link_radius`` over every pair ``l - k >= 3``,

where ``distance`` is the Euclidean distance between the sets (0 when they
meet).  Every distance here is exact, in closed form or over a finite set
of candidates (a segment against a box: the ends, the parameters where the
segment crosses a face plane, and the minimiser of each quadratic piece in
between), vectorised over all pairs with numpy; the tests compare them with
coal's to 1e-9 m.  This is the verifier's implementation (every plan and
motion is measured with it on the chain's joint centres); the planners use
the same distances written in CasADi (:mod:`eqplan.constraints.distance`),
an independent implementation checked against coal too.

Joint centres come from the equivalent arm in closed form
(:func:`joint_centres`: the position after ``j`` bends of a segment is the
segment end's closed form with ``j`` in place of ``n``), or, for
verification, from the 2Nn-axis chain (:func:`chain_joint_centres`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .kinematics.equivalent import compose, segment
from .kinematics.rotations import NUMPY, qrotate

KINDS = ("sphere", "capsule", "box", "halfspace")


@dataclass(frozen=True)
class Obstacle:
    """One obstacle of ARM.md section 7; lengths in [m]."""

    kind: str
    """``sphere``, ``capsule``, ``box`` or ``halfspace``."""
    center: tuple = (0.0, 0.0, 0.0)
    """Sphere and box centre; for a halfspace, a point on its boundary plane."""
    radius: float = 0.0
    """Sphere and capsule radius."""
    a: tuple = (0.0, 0.0, 0.0)
    """Capsule segment start."""
    b: tuple = (0.0, 0.0, 0.0)
    """Capsule segment end."""
    size: tuple = (0.0, 0.0, 0.0)
    """Box full edge lengths along its own axes."""
    rotation: tuple = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    """Box axes in the base frame (columns): ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    normal: tuple = (0.0, 0.0, 1.0)
    """Halfspace unit normal: the solid is where ``(x - point) . normal < 0``."""
    name: str = ""
    """``scene.obstacles[i]`` as in the problem file, for messages."""


@dataclass(frozen=True)
class Scene:
    """The obstacles and the clearance the body must keep."""

    obstacles: tuple[Obstacle, ...] = ()
    margin: float = 0.0
    """Clearance every configuration must keep [m]."""
    self_collision: bool = True
    """Links at least 3 apart must keep the margin from each other too."""
    link_radius: float = 0.0
    """Radius of the capsule around each link [m] (``[arm] link_radius``)."""


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """``Rz(yaw) Ry(pitch) Rx(roll)`` [rad]."""
    cr, sr, cp, sp, cy, sy = (f(v) for v in (roll, pitch, yaw) for f in (math.cos, math.sin))
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]])
    ry = np.array([[cp, 0, sp], [0, 1.0, 0], [-sp, 0, cp]])
    rx = np.array([[1.0, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


# ------------------------------------------------------------------ the body
def joint_centres(arm, active) -> np.ndarray:
    """(..., N n + 1, 3) joint centres of the equivalent arm in closed form for active angles (..., N, 2)."""
    a = np.asarray(active, dtype=float)
    n = arm.joints_per_segment
    pitch, yaw = a[..., 0], a[..., 1]
    out = [np.zeros(a.shape[:-2] + (3,))]
    base_q = (np.ones(a.shape[:-2]), *(np.zeros(a.shape[:-2]) for _ in range(3)))
    base_p = tuple(np.zeros(a.shape[:-2]) for _ in range(3))
    for i in range(arm.segments):
        for j in range(1, n + 1):  # after j bends: the segment's closed form with j for n
            _, p = segment(pitch[..., i], yaw[..., i], j, arm.link_lengths[i], NUMPY)
            d = qrotate(base_q, p)
            out.append(np.stack([base_p[k] + d[k] for k in range(3)], axis=-1))
        base_q, base_p = _advance(base_q, base_p, pitch[..., i], yaw[..., i], n, arm.link_lengths[i])
    return np.stack(out, axis=-2)


def _advance(q, p, pitch, yaw, n, length):
    """The frame after one more segment."""
    qs, ps = segment(pitch, yaw, n, length, NUMPY)
    frames = compose([((q[0], q[1], q[2], q[3]), p), (qs, ps)])
    return frames[-1]


def chain_joint_centres(arm, active) -> np.ndarray:
    """(..., N n + 1, 3) joint centres through the 2Nn-axis chain for configurations (..., N, 2): for
    verification (:meth:`eqplan.kinematics.arm.Arm.chain_centres`, one compiled call for all)."""
    return arm.chain_centres(active)


# ------------------------------------------------------------- distances
def _dot(u, v):
    return np.einsum("...i,...i->...", u, v)


def point_segment(x, a, b) -> np.ndarray:
    """Distance from points ``x`` to segments ``a b`` (..., 3)."""
    d = b - a
    dd = _dot(d, d)
    t = np.where(dd > 0, _dot(x - a, d) / np.where(dd > 0, dd, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    return np.linalg.norm(x - (a + t[..., None] * d), axis=-1)


def segment_segment(p1, q1, p2, q2) -> np.ndarray:
    """Distance between segments ``p1 q1`` and ``p2 q2`` (P, 3), exact.

    The interior solution (Ericson's clamped one) and the four ends against
    the other segment are candidates; the least distance wins.
    """
    d1, d2 = q1 - p1, q2 - p2
    r = p1 - p2
    a, e, f = _dot(d1, d1), _dot(d2, d2), _dot(d2, r)
    c, b = _dot(d1, r), _dot(d1, d2)
    denom = a * e - b * b
    safe = lambda v: np.where(v > 0, v, 1.0)  # noqa: E731
    s = np.where(denom > 1e-300, np.clip((b * f - c * e) / safe(denom), 0, 1), 0.0)
    t = np.clip(np.where(e > 0, (b * s + f) / safe(e), 0.0), 0, 1)
    s = np.clip(np.where(a > 0, (b * t - c) / safe(a), 0.0), 0, 1)
    ds = []
    for ss in (s, np.zeros_like(s), np.ones_like(s)):  # s fixed: the best t
        w = p1 + ss[..., None] * d1
        tt = np.clip(np.where(e > 0, _dot(w - p2, d2) / safe(e), 0.0), 0, 1)
        ds.append(np.linalg.norm(w - (p2 + tt[..., None] * d2), axis=-1))
    for tt in (np.zeros_like(t), np.ones_like(t)):  # t fixed at an end: the best s
        w = p2 + tt[..., None] * d2
        ss = np.clip(np.where(a > 0, _dot(w - p1, d1) / safe(a), 0.0), 0, 1)
        ds.append(np.linalg.norm((p1 + ss[..., None] * d1) - w, axis=-1))
    return np.min(np.stack(ds, axis=-1), axis=-1)


def _box_candidates(la: np.ndarray, ld: np.ndarray, h: np.ndarray) -> np.ndarray:
    """(P, 15) segment parameters among which the closest point to a box lies (box frame, half sizes ``h``).

    The squared distance of ``la + t ld`` to the box is the sum of
    ``max(|x_i(t)| - h_i, 0)^2``: convex and piecewise quadratic in ``t``, its
    pieces bounded where ``x_i(t) = +/- h_i``.  Its minimum over ``[0, 1]`` is
    at an end, a bound, or the minimiser of a piece.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        bounds = np.concatenate([(h - la) / ld, (-h - la) / ld], axis=-1)  # (P, 6)
    bounds = np.where(np.isfinite(bounds) & (bounds > 0) & (bounds < 1), bounds, 0.0)
    knots = np.sort(np.concatenate([np.zeros((len(la), 1)), bounds, np.ones((len(la), 1))], axis=-1), axis=-1)
    mids = 0.5 * (knots[:, :-1] + knots[:, 1:])  # (P, 7) one point inside each piece
    x = la[:, None, :] + mids[..., None] * ld[:, None, :]  # (P, 7, 3)
    sign = np.where(x > h, 1.0, np.where(x < -h, -1.0, 0.0))  # which face term is active on the piece
    off = la[:, None, :] - sign * h
    num = -np.sum(sign**2 * ld[:, None, :] * off, axis=-1)
    den = np.sum(sign**2 * ld[:, None, :] ** 2, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        tstar = np.where(den > 0, num / den, mids)
    return np.concatenate([knots, np.clip(tstar, knots[:, :-1], knots[:, 1:])], axis=-1)


def _box_distance(a, b, ob: Obstacle) -> np.ndarray:
    """Distances (L,) of links ``a b`` (L, 3) to a box."""
    rot = np.asarray(ob.rotation, dtype=float)
    h = 0.5 * np.asarray(ob.size)
    la, ld = (a - np.asarray(ob.center)) @ rot, (b - a) @ rot  # in the box's axes
    ts = _box_candidates(la, ld, h)
    pts = la[:, None, :] + ts[..., None] * ld[:, None, :]
    return np.linalg.norm(pts - np.clip(pts, -h, h), axis=-1).min(axis=-1)


def link_obstacle_distances(a: np.ndarray, b: np.ndarray, ob: Obstacle) -> np.ndarray:
    """Distances (L,) between links ``a b`` (L, 3) and one obstacle (signed for a halfspace)."""
    if ob.kind == "sphere":
        return np.maximum(point_segment(np.asarray(ob.center), a, b) - ob.radius, 0.0)
    if ob.kind == "capsule":
        pa, pb = np.broadcast_to(np.asarray(ob.a), a.shape), np.broadcast_to(np.asarray(ob.b), a.shape)
        return np.maximum(segment_segment(a, b, pa, pb) - ob.radius, 0.0)
    if ob.kind == "box":
        return _box_distance(a, b, ob)
    if ob.kind == "halfspace":
        n, p = np.asarray(ob.normal), np.asarray(ob.center)
        return np.minimum((a - p) @ n, (b - p) @ n)
    raise InputError(f"unknown obstacle kind {ob.kind!r}")


#: Links closer than this in the chain (``l - k < 3``) are not checked against each other.
SELF_GAP = 3


def self_pairs(links: int) -> np.ndarray:
    """(P, 2) the link pairs ``(k, l)`` with ``l - k >= 3``."""
    k, l_ = np.triu_indices(links, SELF_GAP)
    return np.column_stack([k, l_])


@dataclass(frozen=True)
class Nearest:
    """The clearance of one configuration and the pair that sets it."""

    clearance: float
    """[m]"""
    link: int
    """The link (0-based, base to tip)."""
    other: str
    """The obstacle's name (``scene.obstacles[i]``) or ``link l``."""


def clearance(scene: Scene, centres: np.ndarray) -> Nearest | None:
    """The clearance of a body with joint centres (N n + 1, 3), or None when nothing is checked."""
    return clearances(scene, np.asarray(centres, dtype=float)[None])[0]


#: Pair distances held at once by :func:`clearances` (samples x self pairs); bounds its memory.
PAIR_BLOCK = 1_000_000


def clearances(scene: Scene, centres: np.ndarray) -> list[Nearest | None]:
    """The :class:`Nearest` of each of many bodies, joint centres (S, N n + 1, 3): all at once.

    The same distances and broad phase as one body at a time, vectorised over the samples; ties go to
    the first obstacle, then to the first self pair, as for one body.
    """
    c = np.asarray(centres, dtype=float)
    samples, links = c.shape[0], c.shape[1] - 1
    a, b = c[:, :-1], c[:, 1:]
    r = scene.link_radius
    best = np.zeros(samples)
    link = np.zeros(samples, dtype=int)
    other = np.zeros(samples, dtype=int)  # index into names
    names: list[str] = []

    def offer(d: np.ndarray, k: np.ndarray, links_of: np.ndarray, names_of: np.ndarray) -> None:
        """Candidates ``d`` (S, C) with each sample's least ``k``: kept where strictly nearer (all first)."""
        v = d[np.arange(samples), k]
        take = np.full(samples, True) if not names else v < best
        best[take], link[take], other[take] = v[take], links_of[k[take]], names_of[k[take]]

    each_link = np.arange(links)
    for ob in scene.obstacles:
        d = (link_obstacle_distances(a.reshape(-1, 3), b.reshape(-1, 3), ob) - r).reshape(samples, links)
        offer(d, np.argmin(d, axis=1), each_link, np.full(links, len(names)))
        names.append(ob.name or ob.kind)
    if scene.self_collision and links > SELF_GAP:
        pairs = self_pairs(links)
        d, k = _self_clearances(a, b, pairs, r)
        offer(d, k, pairs[:, 0], len(names) + np.arange(len(pairs)))
        names.extend(f"link {int(l_)}" for l_ in pairs[:, 1])
    if not names:
        return [None] * samples
    return [Nearest(float(best[s]), int(link[s]), names[other[s]]) for s in range(samples)]


def _self_clearances(a: np.ndarray, b: np.ndarray, pairs: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """(S, P) self-pair clearances of links ``a b`` (S, L, 3) and each sample's nearest pair (S,).

    The broad phase, per sample: a pair's distance lies between its midpoints' distance less both half
    lengths and its midpoints' distance; a pair whose lower bound exceeds the sample's least upper bound
    cannot be the nearest, and gets ``inf`` and no exact distance.
    """
    samples, p0, p1 = len(a), pairs[:, 0], pairs[:, 1]
    mid, half = 0.5 * (a + b), 0.5 * np.linalg.norm(b - a, axis=-1)
    out = np.full((samples, len(pairs)), np.inf)
    block = max(1, PAIR_BLOCK // max(len(pairs), 1))
    for start in range(0, samples, block):
        sl = slice(start, min(start + block, samples))
        gap = np.linalg.norm(mid[sl, p0] - mid[sl, p1], axis=-1)
        keep = gap - half[sl, p0] - half[sl, p1] <= gap.min(axis=1, keepdims=True)
        si, pi = np.nonzero(keep)
        si = si + start
        d = segment_segment(a[si, p0[pi]], b[si, p0[pi]], a[si, p1[pi]], b[si, p1[pi]]) - 2 * r
        out[si, pi] = d
    return out, np.argmin(out, axis=1)


def link_clearances(scene: Scene, centres: np.ndarray) -> np.ndarray:
    """(N n,) each link's own clearance for joint centres (N n + 1, 3) [m]: the least over the obstacles
    and, with ``self_collision``, over the links at least :data:`SELF_GAP` away (inf where nothing is
    checked).  Its minimum is :func:`clearance`'s."""
    a, b = centres[:-1], centres[1:]
    out = np.full(len(a), np.inf)
    r = scene.link_radius
    for ob in scene.obstacles:
        np.minimum(out, link_obstacle_distances(a, b, ob) - r, out=out)
    if scene.self_collision and len(a) > SELF_GAP:
        pairs = self_pairs(len(a))
        d = segment_segment(a[pairs[:, 0]], b[pairs[:, 0]], a[pairs[:, 1]], b[pairs[:, 1]]) - 2 * r
        np.minimum.at(out, pairs[:, 0], d)
        np.minimum.at(out, pairs[:, 1], d)
    return out


def checks_anything(scene: Scene | None, arm=None) -> bool:
    """Whether a scene has anything to measure: obstacles, or self-collision (of an arm with links at
    least :data:`SELF_GAP` apart, when ``arm`` is given) of thick links or with a margin: links of no
    thickness must still keep the margin from each other."""
    if scene is None:
        return False
    links = None if arm is None else arm.segments * arm.joints_per_segment
    thick = scene.link_radius > 0 or scene.margin > 0
    self_ = scene.self_collision and thick and (links is None or links > SELF_GAP)
    return bool(scene.obstacles) or self_
