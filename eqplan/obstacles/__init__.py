"""Obstacle kinds (ARM.md section 7), one module each, gathered in one registry.

An obstacle is an :class:`Obstacle` record; what can be done with it depends
on its kind, a :class:`ObstacleKind` registered in :data:`KINDS` by its module:

* its table in a problem file (:attr:`ObstacleKind.schema`, a :class:`eqplan.schema.Table`) and the
  obstacle built from it (:meth:`ObstacleKind.build`);
* the verifier's exact distance from links, in numpy (:meth:`ObstacleKind.distance`);
* the planners' CasADi pair kernel (:data:`eqplan.constraints.distance.KERNELS`)
  with its parameters (:meth:`ObstacleKind.kernel_params`);
* a bound for the broad phase (:meth:`ObstacleKind.bound`);
* its drawing in matplotlib (:meth:`ObstacleKind.draw`) and in the 3D viewer
  (:meth:`ObstacleKind.add_to`, :meth:`ObstacleKind.points`).

Every dispatch on a kind goes through :func:`kind_of`; a new kind is one new
module that calls :func:`register` (and is imported at the end of this file).
The tests are parametrised over :data:`KINDS`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError


@dataclass(frozen=True)
class Obstacle:
    """One obstacle of ARM.md section 7; lengths in [m].  Which fields a kind uses is its module's to say."""

    kind: str
    """A name in :data:`KINDS`: ``sphere``, ``capsule``, ``box`` or ``halfspace``."""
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


class ObstacleKind:
    """One kind of obstacle: subclasses set the attributes and implement the methods."""

    name: str
    """The ``kind`` key's value in a problem file."""
    schema: type
    """Its ``[[scene.obstacles]]`` table: a :class:`eqplan.schema.Table` with ``kind`` and its own keys."""
    kernel: str
    """The planners' pair kernel (:data:`eqplan.constraints.distance.KERNELS`)."""
    bounded: bool = True
    """Bounded: :meth:`bound` is a bounding sphere; unbounded (a halfspace): its plane."""

    def build(self, table, name: str) -> Obstacle:
        """The obstacle of one validated table (an instance of :attr:`schema`), named ``name``."""
        raise NotImplementedError

    def distance(self, a: np.ndarray, b: np.ndarray, ob: Obstacle) -> np.ndarray:
        """(L,) exact distances [m] between links ``a b`` (L, 3) and the obstacle (0 where they meet;
        signed, negative inside, for an unbounded kind)."""
        raise NotImplementedError

    def point_distance(self, x: np.ndarray, ob: Obstacle) -> np.ndarray:
        """(P,) exact distances [m] between points ``x`` (P, 3) and the obstacle, as :meth:`distance` (a
        point is a link of no length); a kind may give a quicker formula."""
        return self.distance(x, x, ob)

    def kernel_params(self, ob: Obstacle) -> tuple[np.ndarray, float]:
        """The kernel's parameters after the link's points, and the radius [m] that the clearance
        subtracts from the kernel's distance."""
        raise NotImplementedError

    def bound(self, ob: Obstacle) -> tuple[np.ndarray, float | np.ndarray]:
        """Bounded: ``(centre, extent)``, every point of the obstacle's core (the set whose distance the
        kernel measures) within ``extent`` [m] of ``centre``; unbounded: ``(point, unit normal)``."""
        raise NotImplementedError

    def points(self, ob: Obstacle) -> np.ndarray:
        """(k, 3) points [m] whose bounding box holds the obstacle (unbounded: one point of it near the
        base origin), for the viewer's extent."""
        raise NotImplementedError

    def draw(self, ax, ob: Obstacle) -> list[np.ndarray]:
        """Draw the obstacle on a matplotlib 3D axis; returns points that bound the drawing."""
        raise NotImplementedError

    def add_to(self, scene_api, name: str, ob: Obstacle, extent: float, color) -> None:
        """Add the obstacle to a viser scene as ``name`` (an unbounded kind as a patch of side ``2 extent``)."""
        raise NotImplementedError


#: Every obstacle kind by name, in the order of ARM.md section 7.
KINDS: dict[str, ObstacleKind] = {}


def register(kind: ObstacleKind) -> ObstacleKind:
    """Add ``kind`` to :data:`KINDS`."""
    KINDS[kind.name] = kind
    return kind


def kind_of(ob: Obstacle) -> ObstacleKind:
    """The registered kind of ``ob``."""
    try:
        return KINDS[ob.kind]
    except KeyError:
        raise InputError(f"unknown obstacle kind {ob.kind!r}; expected one of {', '.join(KINDS)}") from None


# the built-in kinds register themselves
from . import sphere, capsule, box, halfspace  # noqa: E402, F401, I001
