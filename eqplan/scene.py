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

from dataclasses import dataclass

import numpy as np

from .kinematics.equivalent import joint_centre_points
from .kinematics.rotations import NUMPY
from .obstacles import KINDS, Obstacle, kind_of  # noqa: F401  (KINDS: re-exported)
from .obstacles.geometry import point_segment, rpy_matrix, segment_segment  # noqa: F401  (re-exported)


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


# ------------------------------------------------------------------ the body
def joint_centres(arm, active) -> np.ndarray:
    """(..., N n + 1, 3) joint centres of the equivalent arm in closed form for active angles (..., N, 2)
    (:func:`eqplan.kinematics.equivalent.joint_centre_points`, the planners' formula in numpy)."""
    a = np.asarray(active, dtype=float)
    pitch, yaw = a[..., 0], a[..., 1]
    n = arm.segments
    points = joint_centre_points(
        [pitch[..., i] for i in range(n)],
        [yaw[..., i] for i in range(n)],
        arm.joints_per_segment,
        arm.link_lengths,
        NUMPY,
    )
    shape = a.shape[:-2]
    return np.stack([np.stack([np.broadcast_to(v, shape) for v in c], axis=-1) for c in points], axis=-2)


def chain_joint_centres(arm, active) -> np.ndarray:
    """(..., N n + 1, 3) joint centres through the 2Nn-axis chain for configurations (..., N, 2): for
    verification (:meth:`eqplan.kinematics.arm.Arm.chain_centres`, one compiled call for all)."""
    return arm.chain_centres(active)


# ------------------------------------------------------------- distances
def link_obstacle_distances(a: np.ndarray, b: np.ndarray, ob: Obstacle) -> np.ndarray:
    """Distances (L,) between links ``a b`` (L, 3) and one obstacle (signed for a halfspace): its
    kind's (:meth:`eqplan.obstacles.ObstacleKind.distance`)."""
    return kind_of(ob).distance(a, b, ob)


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
