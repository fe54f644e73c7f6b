"""The refusal of closed-in targets (:mod:`eqplan.enclosure`): sound on clear bodies, and closing what
is closed.

Soundness is the property that matters (a refused target would be a reachable one lost): every body
built here keeps the margin, so the flood fill from its tip must never close.  The known answers are
boxes built wall by wall, closed or with a hole a body does or does not fit through.
"""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

import eqplan
from eqplan import enclosure
from eqplan.enclosure import _OFFSETS, Enclosures
from eqplan.kinematics.reach import ReachBounds
from eqplan.obstacles import Obstacle
from eqplan.scene import Scene, clearance, joint_centres, point_segment

from .conftest import ROOT, random_active

sys.path.insert(0, str(ROOT / "scripts"))
import openings  # noqa: E402

ARM = eqplan.load_problem().arm
REACH = ReachBounds.of(ARM).length
RADIUS, MARGIN = 0.015, 0.01
R = RADIUS + MARGIN
#: A box's inside: off the grid of cubes on purpose (the grid is h (i, j, k), h = R / 2).
CENTRE = np.array([0.3137, -0.2071, 1.1893])
INNER, WALL = 0.2, 0.01


def _box(centre, size, name) -> Obstacle:
    return Obstacle("box", center=tuple(map(float, centre)), size=tuple(map(float, size)), name=name)


def closed_box(hole: float | None = None) -> list[Obstacle]:
    """Six walls around the cube of side :data:`INNER` at :data:`CENTRE`, each spanning the whole outer
    face (so that the walls overlap along the edges); with ``hole`` [m], the ``+x`` wall has a square
    hole of that side in its middle (four bars round it)."""
    outer = INNER + 2 * WALL
    out = []
    for axis in range(3):
        for sign in (-1, 1):
            centre = CENTRE.copy()
            centre[axis] += sign * (INNER + WALL) / 2
            size = np.full(3, outer)
            size[axis] = WALL
            if hole is not None and axis == 0 and sign == 1:
                bar = (outer - hole) / 2  # the bars' width beside the hole
                for j, k in ((1, 2), (2, 1)):
                    for s in (-1, 1):
                        c, sz = centre.copy(), size.copy()
                        c[j] += s * (hole + bar) / 2
                        sz[j] = bar
                        if k == 1:  # the two bars along y cover only the hole's height
                            sz[k] = hole
                        out.append(_box(c, sz, f"scene.obstacles[{len(out)}]"))
                continue
            out.append(_box(centre, size, f"scene.obstacles[{len(out)}]"))
    return out


def _scene(obstacles) -> Scene:
    return Scene(tuple(obstacles), MARGIN, True, RADIUS)


def _start(test: Enclosures, p) -> np.ndarray:
    """The fill's first cubes for a tip at ``p``, as :meth:`Enclosures.why` makes them."""
    centre = np.round(np.asarray(p) / test.h).astype(np.int64)
    return np.vstack([centre[None], centre + _OFFSETS])


def test_a_closed_box_refuses_its_inside_and_names_every_wall():
    obstacles = closed_box()
    why = Enclosures(_scene(obstacles), REACH).why(CENTRE, 1e-12)
    assert why is not None and why.startswith("closed in")
    assert all(ob.name in why for ob in obstacles)
    assert "the arm's reach" not in why  # the walls alone close it, well inside the reach (1.2 m of 3 m)


def test_a_halfspace_closes_a_box_as_its_lid():
    """An unbounded kind as one side: the +z wall replaced by the solid above its inner face."""
    walls = [ob for ob in closed_box() if ob.center[2] <= CENTRE[2] + INNER / 2]
    lid = Obstacle("halfspace", center=tuple(CENTRE + [0, 0, INNER / 2]), normal=(0.0, 0.0, -1.0), name="lid")
    why = Enclosures(_scene([*walls, lid]), REACH).why(CENTRE)
    assert why is not None and "lid" in why


def test_a_hole_the_body_fits_through_lets_the_fill_out():
    """A hole 2 mm wider than the body's ``2 R`` (a clear line runs through it at R + 1 mm): never
    closed, whether the first look or the fill decides."""
    test = Enclosures(_scene(closed_box(hole=2 * R + 0.002)), REACH)
    assert test.fill(_start(test, CENTRE))[0] != "closed"
    assert test.why(CENTRE) is None


def test_a_hole_narrower_than_the_grid_can_tell_is_closed():
    """A hole 2 mm narrower than ``2 (R - delta)``: every cube in it is blocked (its centre nearer than
    ``R - delta`` to a bar), so the fill closes, naming the bars round the hole among the walls."""
    test = Enclosures(_scene(closed_box(hole=2 * (R - R / 4 * math.sqrt(3)) - 0.002)), REACH)
    assert test.delta == pytest.approx(R / 4 * math.sqrt(3), rel=1e-15)
    outcome, why = test.fill(_start(test, CENTRE))
    assert outcome == "closed" and "scene.obstacles[8]" in why


def test_beyond_the_reach_counts_as_closed():
    """A box with its +x side open, at 2.95 m from the base of a 3 m arm and open away from it: the
    inside is reachable only from beyond the arm's length, so the fill closes on the walls and the reach."""
    far = np.array([2.95, 0.0, 0.3])
    shift = far - CENTRE
    walls = [
        Obstacle("box", center=tuple(np.asarray(ob.center) + shift), size=ob.size, name=ob.name)
        for ob in closed_box()
        if not ob.center[0] > CENTRE[0] + INNER / 4  # no +x wall: open away from the base
    ]
    why = Enclosures(_scene(walls), REACH).why(far)
    assert why is not None and "the arm's reach" in why


#: Cubes a soundness test's fill looks at, at most (200,000 cost 3 s a test): a wrong
#: closure is one near the tip, where the spheres crowd the body.
FEW_CUBES = 30_000


@pytest.mark.parametrize("seed", range(4))
def test_no_clear_body_is_refused(seed, monkeypatch):
    """A random configuration's body with up to 200 spheres hugging it (each 1 mm farther than the
    margin from the nearest link): the body keeps the margin, so the fill from its tip must not close."""
    monkeypatch.setattr(enclosure, "MOST_CUBES", FEW_CUBES)
    rng = np.random.default_rng(seed)
    centres = joint_centres(ARM, random_active(rng, ARM, 1)[0])
    a, b = centres[:-1], centres[1:]
    obstacles = []
    for _ in range(200):
        x = centres[rng.integers(len(centres))] + rng.uniform(-0.25, 0.25, 3)
        radius = float(point_segment(x, a, b).min()) - R - 0.001
        if radius > 0.01:
            obstacles.append(Obstacle("sphere", center=tuple(x), radius=radius, name=f"s{len(obstacles)}"))
    scene = _scene(obstacles)
    assert clearance(scene, centres).clearance >= MARGIN + 0.001 - 1e-12  # the body is clear, as built
    test = Enclosures(scene, REACH)
    assert test.fill(_start(test, centres[-1]))[0] != "closed"


@pytest.mark.parametrize("kind", openings.KINDS)
def test_the_threading_problems_known_nodes_are_not_refused(kind, monkeypatch):
    """The generator's problems, each with a known node of 2 cm clearance inside its opening: the fill
    from the target must get out (the sealed twin of a box is refused: ``test_openings.py``)."""
    monkeypatch.setattr(enclosure, "MOST_CUBES", FEW_CUBES)
    problem = openings.problem(openings.generate(kind, 11))
    test = Enclosures(problem.scene, ReachBounds.of(problem.arm).length)
    assert test.fill(_start(test, problem.targets.positions[0]))[0] != "closed"
