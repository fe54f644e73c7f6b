"""``kind = "sphere"``: ``center`` [m] and ``radius`` [m] (>= 0)."""

from __future__ import annotations

import numpy as np

from ..schema import Table, number, vector
from . import Obstacle, ObstacleKind, register
from .geometry import GREY, point_segment, unit_sphere_grid


class SphereTable(Table):
    kind: str
    center: vector()
    radius: number(minimum=0.0)


class Sphere(ObstacleKind):
    name = "sphere"
    schema = SphereTable
    kernel = "segment_segment"  # the centre as a segment of no length

    def build(self, t, name):
        return Obstacle("sphere", center=t.center, radius=t.radius, name=name)

    def distance(self, a, b, ob):
        return np.maximum(point_segment(np.asarray(ob.center), a, b) - ob.radius, 0.0)

    def kernel_params(self, ob):
        c = np.asarray(ob.center, dtype=float)
        return np.concatenate([c, c]), ob.radius

    def bound(self, ob):
        return np.asarray(ob.center, dtype=float), 0.0

    def points(self, ob):
        c = np.asarray(ob.center, dtype=float)
        return np.array([c - ob.radius, c + ob.radius])

    def draw(self, ax, ob):
        c = np.asarray(ob.center, dtype=float)
        x = c + ob.radius * unit_sphere_grid()
        ax.plot_surface(x[..., 0], x[..., 1], x[..., 2], color=GREY, alpha=0.35, lw=0)
        return [c]

    def add_to(self, scene_api, name, ob, extent, color):
        scene_api.add_icosphere(name, radius=ob.radius, color=color, position=np.asarray(ob.center, dtype=float))


register(Sphere())
