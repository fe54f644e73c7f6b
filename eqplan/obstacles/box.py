"""``kind = "box"``: ``center`` [m], ``size`` (three full edge lengths > 0 [m]) and optional ``rpy_deg``
(``Rz(yaw) Ry(pitch) Rx(roll)`` [deg], default 0)."""

from __future__ import annotations

from typing import Annotated

import numpy as np
from pydantic import PlainValidator

from ..schema import Table, check_vector, fail, vector
from . import Obstacle, ObstacleKind, register
from .geometry import GREY, rpy_matrix


def _size(v):
    size = check_vector(v)
    if not min(size) > 0:
        fail(f"expected three edge lengths > 0 m, found {list(size)}")
    return size


class BoxTable(Table):
    kind: str
    center: vector()
    size: Annotated[tuple, PlainValidator(_size)]
    """Full edge lengths [m] along the box's own axes."""
    rpy_deg: vector() = (0.0, 0.0, 0.0)
    """``Rz(yaw) Ry(pitch) Rx(roll)`` [deg]."""


#: The eight corners of the unit cube about the origin, (8, 3) signs.
_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)


def box_candidates(la: np.ndarray, ld: np.ndarray, h: np.ndarray) -> np.ndarray:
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


class Box(ObstacleKind):
    name = "box"
    schema = BoxTable
    kernel = "segment_box"

    def build(self, t, name):
        rot = rpy_matrix(*np.radians(t.rpy_deg)) if t.given("rpy_deg") else np.eye(3)
        return Obstacle("box", center=t.center, size=t.size, rotation=tuple(map(tuple, rot)), name=name)

    def distance(self, a, b, ob):
        rot = np.asarray(ob.rotation, dtype=float)
        h = 0.5 * np.asarray(ob.size)
        la, ld = (a - np.asarray(ob.center)) @ rot, (b - a) @ rot  # in the box's axes
        ts = box_candidates(la, ld, h)
        pts = la[:, None, :] + ts[..., None] * ld[:, None, :]
        return np.linalg.norm(pts - np.clip(pts, -h, h), axis=-1).min(axis=-1)

    def point_distance(self, x, ob):
        h = 0.5 * np.asarray(ob.size)
        local = (x - np.asarray(ob.center)) @ np.asarray(ob.rotation, dtype=float)
        return np.linalg.norm(local - np.clip(local, -h, h), axis=-1)

    def kernel_params(self, ob):
        rot = np.asarray(ob.rotation, dtype=float)
        return np.concatenate([ob.center, rot.reshape(-1, order="F"), 0.5 * np.asarray(ob.size)]).astype(float), 0.0

    def bound(self, ob):
        return np.asarray(ob.center, dtype=float), float(np.linalg.norm(0.5 * np.asarray(ob.size, dtype=float)))

    def points(self, ob):
        return np.asarray(ob.center, dtype=float) + (_CORNERS * 0.5 * np.asarray(ob.size)) @ np.asarray(ob.rotation).T

    def draw(self, ax, ob):
        corners = _CORNERS * 0.5 * np.asarray(ob.size)
        world = self.points(ob)
        for i in range(8):
            for j in range(i + 1, 8):
                if np.sum(corners[i] != corners[j]) == 1:  # an edge
                    ax.plot(*world[[i, j]].T, "-", color=GREY, lw=1.2)
        return list(world)

    def add_to(self, scene_api, name, ob, extent, color):
        from ..view import matrix_quaternion

        rot = np.asarray(ob.rotation, dtype=float)
        scene_api.add_box(
            name, color=color, dimensions=tuple(ob.size), wxyz=matrix_quaternion(rot), position=np.asarray(ob.center)
        )


register(Box())
