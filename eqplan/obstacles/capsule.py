"""``kind = "capsule"``: the segment ``a b`` [m] and ``radius`` [m] (>= 0)."""

from __future__ import annotations

import numpy as np

from ..schema import Table, number, vector
from . import Obstacle, ObstacleKind, register
from .geometry import GREY, point_segment, segment_segment, unit_sphere_grid


class CapsuleTable(Table):
    kind: str
    a: vector()
    b: vector()
    radius: number(minimum=0.0)


class Capsule(ObstacleKind):
    name = "capsule"
    schema = CapsuleTable
    kernel = "segment_segment"

    def build(self, t, name):
        return Obstacle("capsule", a=t.a, b=t.b, radius=t.radius, name=name)

    def distance(self, a, b, ob):
        pa, pb = np.broadcast_to(np.asarray(ob.a), a.shape), np.broadcast_to(np.asarray(ob.b), a.shape)
        return np.maximum(segment_segment(a, b, pa, pb) - ob.radius, 0.0)

    def point_distance(self, x, ob):
        a, b = np.asarray(ob.a, dtype=float), np.asarray(ob.b, dtype=float)
        return np.maximum(point_segment(x, a, b) - ob.radius, 0.0)

    def kernel_params(self, ob):
        return np.concatenate([ob.a, ob.b]).astype(float), ob.radius

    def bound(self, ob):
        a, b = np.asarray(ob.a, dtype=float), np.asarray(ob.b, dtype=float)
        return 0.5 * (a + b), 0.5 * float(np.linalg.norm(b - a))

    def points(self, ob):
        a, b = np.asarray(ob.a, dtype=float), np.asarray(ob.b, dtype=float)
        return np.array([a - ob.radius, a + ob.radius, b - ob.radius, b + ob.radius])

    def draw(self, ax, ob):
        ends = [np.asarray(ob.a, dtype=float), np.asarray(ob.b, dtype=float)]
        for c in ends:
            x = c + ob.radius * unit_sphere_grid()
            ax.plot_surface(x[..., 0], x[..., 1], x[..., 2], color=GREY, alpha=0.35, lw=0)
        ax.plot(*np.array(ends).T, "-", color=GREY, lw=4, alpha=0.6)
        return ends

    def add_to(self, scene_api, name, ob, extent, color):
        from ..view import cylinder_mesh, z_to

        a, b = np.asarray(ob.a, dtype=float), np.asarray(ob.b, dtype=float)
        length = float(np.linalg.norm(b - a))
        verts, faces = cylinder_mesh()
        verts = verts * [ob.radius, ob.radius, length]
        axis = (b - a) / length if length > 0 else np.array([0.0, 0.0, 1.0])
        scene_api.add_mesh_simple(name + "/body", verts, faces, color=color, wxyz=z_to(axis)[0], position=0.5 * (a + b))
        for end, p in (("a", a), ("b", b)):
            scene_api.add_icosphere(f"{name}/{end}", radius=ob.radius, color=color, position=p)


register(Capsule())
