"""``kind = "halfspace"``: a ``point`` [m] on its plane and its ``normal`` (non-zero, made unit); the solid
is where ``(x - point) . normal < 0``.  Its distance is signed: negative inside the solid."""

from __future__ import annotations

import numpy as np

from ..kinematics.directions import unit_vector
from ..schema import Table, vector
from . import Obstacle, ObstacleKind, register


class HalfspaceTable(Table):
    kind: str
    point: vector()
    normal: vector(nonzero=True)


class Halfspace(ObstacleKind):
    name = "halfspace"
    schema = HalfspaceTable
    kernel = "segment_halfspace"
    bounded = False

    def build(self, t, name):
        return Obstacle("halfspace", center=t.point, normal=tuple(unit_vector(np.array(t.normal))), name=name)

    def distance(self, a, b, ob):
        n, p = np.asarray(ob.normal), np.asarray(ob.center)
        return np.minimum((a - p) @ n, (b - p) @ n)

    def kernel_params(self, ob):
        return np.concatenate([ob.center, ob.normal]).astype(float), 0.0

    def bound(self, ob):
        return np.asarray(ob.center, dtype=float), np.asarray(ob.normal, dtype=float)

    def points(self, ob):
        n = np.asarray(ob.normal, dtype=float)
        return (np.dot(np.asarray(ob.center, dtype=float), n) * n)[None]

    def draw(self, ax, ob):
        n = np.asarray(ob.normal)
        e1 = np.cross(n, np.eye(3)[np.argmin(np.abs(n))])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        a, b = np.meshgrid(np.linspace(-0.5, 0.5, 2), np.linspace(-0.5, 0.5, 2))
        x = np.asarray(ob.center) + a[..., None] * e1 + b[..., None] * e2
        ax.plot_surface(x[..., 0], x[..., 1], x[..., 2], color="tab:brown", alpha=0.2, lw=0)
        return []

    def add_to(self, scene_api, name, ob, extent, color):
        from ..view import z_to

        # a square slab of the solid, just under its plane, around the base
        n = np.asarray(ob.normal, dtype=float)
        thick = 0.01 * extent
        scene_api.add_box(
            name,
            color=color,
            dimensions=(2 * extent, 2 * extent, thick),
            opacity=0.6,
            wxyz=z_to(n)[0],
            position=self.points(ob)[0] - 0.5 * thick * n,
        )


register(Halfspace())
