"""Targets that no clear body reaches: the free space around them is closed off from the base.

Every link of a configuration that keeps the margin lies at least ``R = link_radius + margin`` from
every obstacle (ARM.md section 7), and the links join the base origin (joint centre 0) to the tip
(joint centre N n) in one unbroken line no longer than the arm.  So a target is reachable clear only if
it lies in the same connected piece as the origin of the free set ``F = {x : phi(x) >= R}`` within the
ball of the arm's length about the base, where ``phi`` is the least distance to an obstacle (signed for
a halfspace, the verifier's exact distances of :mod:`eqplan.scene`).

:class:`Enclosures` proves the opposite where it can: it covers space with cubes of edge ``h = R / 2``
centred on the grid ``h (i, j, k)`` and calls a cube *open* when its centre ``c`` has
``phi(c) >= R - delta`` (``delta`` the cube's half diagonal) and lies within the arm's length plus
``delta`` of the base.  ``phi`` is 1-Lipschitz, so every cube that holds a point of ``F`` in reach is
open, and a line through ``F`` passes from cube to cube through shared faces, edges or corners.  When
the open cubes 26-connected to the target's are all found (a flood fill, at most :data:`MOST_CUBES`)
and the base's cube is not among them, no body keeping the margin reaches the target: the planners
refuse it at once (``unreachable``) instead of searching.  The cubes that close the fill off name the
obstacles.

With ``h = R / 2`` four half diagonals (``2 sqrt(3) h``) are less than ``2 R``, so the blocked cubes
around any obstacle form a band that a 26-connected path cannot cross: a wall of any thickness with
no gap through which ``F`` passes closes the fill off.  The test is sound whatever the scene (it never
refuses a target that can be reached clear); it is complete only up to the grid (a gap narrower than
``2 R`` but wider than about ``1.13 R`` lets the fill through, and the planner's search then decides).

The fill is the costly part (about 1.3 us a cube), so two cheap looks come first, each of which ends the
test with no refusal: the straight line from the target to the base keeps ``R`` (then the target is
connected to it), or one of 26 rays from the target keeps ``R`` up to the edge of the reach and ends
outside every bounded obstacle's bounding sphere (the target is not closed in by the obstacles nearby;
this proves nothing, which is why it refuses nothing).  The fill itself gives up the same way, with no
refusal, once it has left the obstacles nearby (every :data:`LOOK_OUT` waves: an open cube outside
every bounding sphere, or a clear line to the base from the open cube nearest it), so that a box with an
opening costs tens of milliseconds, not a fill of :data:`MOST_CUBES`.  And an :class:`Enclosures` keeps
the cubes of each fill that it could not close: a later target in one of them has the same answer, at
once.
"""

from __future__ import annotations

import math

import numpy as np

from .obstacles import kind_of
from .scene import Scene, link_obstacle_distances

#: The flood fill gives up (no refusal) beyond this many cubes: a box of about 1 m at R = 2.5 cm.
MOST_CUBES = 600_000
#: Slack [m] on ``phi(c) >= R - delta`` for the round-off of the distances (open rather than blocked).
SLACK = 1e-9
#: The fill looks whether it has got out (:meth:`Enclosures._got_out`) every this many waves of cubes.
LOOK_OUT = 8
#: The 26 neighbours of a cube, (26, 3).
_OFFSETS = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)])
#: Directions (unit, 26) of the rays of the first look.
_RAYS = _OFFSETS / np.linalg.norm(_OFFSETS, axis=1, keepdims=True)
#: Cube coordinates are packed into one int64 key: ``_SPAN`` values per axis, ``_SHIFT`` added.
_SHIFT, _SPAN = 1 << 20, 1 << 21


def phi(scene: Scene, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P,) least distance [m] from points (P, 3) to the obstacles (signed for a halfspace) and (P,) the
    index of the obstacle that sets it."""
    d = np.stack([kind_of(ob).point_distance(points, ob) for ob in scene.obstacles])
    which = np.argmin(d, axis=0)
    return d[which, np.arange(len(points))], which


def _keys(cubes: np.ndarray) -> np.ndarray:
    shifted = cubes + _SHIFT
    return (shifted[:, 0] * _SPAN + shifted[:, 1]) * _SPAN + shifted[:, 2]


def _among(keys: np.ndarray, sorted_keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Whether each of ``keys`` is in ``sorted_keys``, and where it would go."""
    at = np.searchsorted(sorted_keys, keys)
    if not len(sorted_keys):
        return np.zeros(len(keys), dtype=bool), at
    return sorted_keys[np.minimum(at, len(sorted_keys) - 1)] == keys, at


class Enclosures:
    """The test of the module docstring for one scene and arm, remembering the fills it could not close.

    scene: its obstacles, margin and link radius; reach: the arm's length [m]."""

    def __init__(self, scene: Scene, reach: float):
        self.scene, self.reach = scene, float(reach)
        self.radius = scene.link_radius + scene.margin
        """``R`` [m]: how far every point of a clear body is from the obstacles."""
        self.h = self.radius / 2
        """The cubes' edge [m]."""
        self.delta = self.h * math.sqrt(3) / 2
        bounded = [ob for ob in scene.obstacles if kind_of(ob).bounded]
        self._bounds = [(*kind_of(ob).bound(ob), kind_of(ob).kernel_params(ob)[1]) for ob in bounded]
        self._open = np.empty(0, dtype=np.int64)  # sorted keys of the open cubes of fills not closed

    def why(self, target, pos_tol: float = 0.0) -> str | None:
        """Why no body keeping the margin has its tip within ``pos_tol`` [m] of ``target`` (3,) [m], or
        None when that is not shown."""
        if not self.scene.obstacles or self.radius <= 0 or pos_tol >= self.h:
            return None
        p = np.asarray(target, dtype=float).reshape(3)
        if max(self.reach, np.abs(p).max()) / self.h + 3 >= _SHIFT or self._seen_out(p):
            return None  # (the keys would overflow: a radius and margin of under 3 um for a 3 m arm)
        # the tip is within pos_tol < h of the target: in the target's cube or a neighbour of it
        centre = np.round(p / self.h).astype(np.int64)
        start = np.vstack([centre[None], centre + _OFFSETS])
        if _among(_keys(start), self._open)[0].any():
            return None  # a fill from here was not closed before
        return self.fill(start)[1]

    def _seen_out(self, target: np.ndarray) -> bool:
        """The first look: a clear line to the base, or a clear ray that leaves the obstacles nearby."""
        b = target @ _RAYS.T  # each ray to where it leaves the ball of the reach about the base
        length = -b + np.sqrt(np.maximum(b * b - (target @ target - self.reach**2), 0.0))
        ends = np.vstack([np.zeros((1, 3)), target + np.maximum(length, 0.0)[:, None] * _RAYS])
        away = self._away(ends)
        away[0] = True  # the line to the base needs no more
        return bool((self._clear(np.broadcast_to(target, ends.shape), ends) & away).any())

    def _clear(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(S,) whether each segment ``a b`` (S, 3) keeps ``R`` from every obstacle."""
        a = np.ascontiguousarray(a)
        clear = np.ones(len(a), dtype=bool)
        for ob in self.scene.obstacles:
            clear &= link_obstacle_distances(a, b, ob) >= self.radius
        return clear

    def _away(self, x: np.ndarray) -> np.ndarray:
        """(P,) whether each point (P, 3) lies more than ``R`` outside every bounded obstacle's bounding
        sphere."""
        away = np.ones(len(x), dtype=bool)
        for centre, extent, radius in self._bounds:
            away &= np.linalg.norm(x - centre, axis=1) > extent + radius + self.radius
        return away

    def _got_out(self, centres: np.ndarray) -> bool:
        """Whether the fill has left the obstacles nearby (no proof either way, so it ends with no
        refusal): an open cube outside every bounded obstacle's bounding sphere, or a clear line to the
        base from the open cube nearest it."""
        if not len(centres):
            return False
        nearest = centres[np.argmin(np.einsum("ij,ij->i", centres, centres))][None]
        return bool(self._away(centres).any() or self._clear(nearest, np.zeros((1, 3)))[0])

    def _keep_open(self, opened: list[np.ndarray]) -> None:
        """Remember the open cubes (keys) of a fill that did not close: a later target among them has the
        same answer."""
        self._open = np.union1d(self._open, np.concatenate([self._open[:0], *opened]))

    def fill(self, frontier: np.ndarray) -> tuple[str, str | None]:
        """The flood fill from the cubes ``frontier`` (K, 3) (integer coordinates: centres ``h`` times them),
        with no first look: ``("closed", reason)``, or ``("base", None)`` when it reaches the base's cube,
        ``("out", None)`` when it has left the obstacles nearby (:meth:`_got_out`), ``("capped", None)``
        beyond :data:`MOST_CUBES`."""
        h, delta, radius, scene = self.h, self.delta, self.radius, self.scene
        seen = np.empty(0, dtype=np.int64)  # sorted keys of every cube looked at
        opened = []  # keys of the open cubes
        blocked = np.zeros(len(scene.obstacles), dtype=np.int64)  # blocked cubes met, by nearest obstacle
        beyond_reach, waves = False, 0
        while len(frontier):
            keys = _keys(frontier)
            order = np.argsort(keys, kind="stable")
            keys = keys[order]
            once = np.concatenate([[True], keys[1:] != keys[:-1]])  # each key once (sorted; not np.unique:
            keys, order = keys[once], order[once]  # numpy 2's hashing unique was 30x slower here)
            known, at = _among(keys, seen)
            cubes, keys = frontier[order[~known]], keys[~known]
            seen = np.insert(seen, at[~known], keys)
            base = not cubes.any(axis=1).all()
            if base or len(seen) > MOST_CUBES:
                self._keep_open(opened)
                return ("base" if base else "capped"), None
            centres = cubes * h
            d, which = phi(scene, centres)
            in_reach = np.einsum("ij,ij->i", centres, centres) <= (self.reach + delta) ** 2
            open_ = (d >= radius - delta - SLACK) & in_reach
            blocked += np.bincount(which[~open_ & in_reach], minlength=len(blocked))
            beyond_reach |= bool((~in_reach).any())
            opened.append(keys[open_])
            waves += 1
            if waves % LOOK_OUT == 0 and self._got_out(centres[open_]):
                self._keep_open(opened)
                return "out", None
            frontier = (cubes[open_][:, None, :] + _OFFSETS[None]).reshape(-1, 3)
        names = [scene.obstacles[i].name or f"scene.obstacles[{i}]" for i in np.flatnonzero(blocked)]
        if names and not any(len(k) for k in opened):  # every point within h of the target is within R
            return "closed", (
                f"the target is closer to {', '.join(names)} than the links' radius and the margin "
                f"({scene.link_radius:g} + {scene.margin:g} m): no clear tip reaches it"
            )
        closed = ", ".join(names) + (" and the arm's reach" if beyond_reach else "")
        return "closed", (
            f"closed in: no body {scene.margin:g} m clear of the obstacles ({scene.link_radius:g} m links) "
            f"reaches it from the base; the free space around it is closed off by {closed}"
        )
