"""The body's clearance in one C call (constraints/clearance.c) against the numpy path it replaces.

Both compute the same pairs with the same compiled body model and kernels; only the broad phase and the
chain rule are written twice (numpy and C), each as a sum in the same order.  So the answers must agree
bit for bit, pair for pair and in the same order: any difference is a bug, not round-off.  The numpy
path is itself checked against coal's distances in test_scene.py.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from eqplan.constraints.clearance import INFLUENCE, BodyClearance
from eqplan.problem import problem_from_dict

#: Every obstacle kind, near a 4 x 5 arm (links of 0.08 m) bent about, with self collision.
SCENE = {
    "margin": 0.01,
    "self_collision": True,
    "obstacles": [
        {"kind": "sphere", "center": [0.25, 0.1, 1.3], "radius": 0.08},
        {"kind": "capsule", "a": [-0.3, -0.3, 0.9], "b": [-0.3, 0.3, 1.1], "radius": 0.04},
        {"kind": "box", "center": [0.0, -0.35, 1.2], "size": [0.4, 0.1, 0.3], "rpy_deg": [10.0, 20.0, 30.0]},
        {"kind": "box", "center": [0.3, 0.3, 0.8], "size": [0.2, 0.2, 0.2]},
        {"kind": "halfspace", "point": [0.45, 0.0, 0.0], "normal": [-1.0, 0.0, 0.2]},
        {"kind": "sphere", "center": [-0.2, 0.25, 1.45], "radius": 0.05},
        # a wide thin plate: its bounding sphere holds every link, the box bound of clearance.c only those near
        {"kind": "box", "center": [-0.45, 0.05, 1.0], "size": [0.02, 1.6, 1.6], "rpy_deg": [5.0, -8.0, 3.0]},
    ],
}


@pytest.fixture(scope="module")
def bodies():
    arm = {"segments": 4, "joints_per_segment": 5, "link_length": 0.08, "joint_limit_deg": 18.0}
    arm["link_radius"] = 0.015
    task = {"kind": "waypoints", "points": [[0.2, 0.0, 1.3]], "direction": [1, 0, 0], "node_time": 0.1}
    p = problem_from_dict({"arm": arm, "task": task, "scene": SCENE}, name="every_kind")
    compiled = BodyClearance(p)
    assert compiled.compiled is not None, "no compiled clearance on a machine with a compiler"
    numpy_path = copy.copy(compiled)
    numpy_path.compiled = None
    rng = np.random.default_rng(12)
    qs = rng.uniform(-p.arm.joint_limit, p.arm.joint_limit, (400, p.arm.dof))
    return compiled, numpy_path, qs


def test_rows_are_the_numpy_paths_bit_for_bit(bodies):
    compiled, numpy_path, qs = bodies
    within = compiled.margin + INFLUENCE
    rows = 0
    for q in qs:
        c1, g1 = numpy_path.linearise(q, within)
        c2, g2 = compiled.linearise(q, within)
        np.testing.assert_array_equal(c2, c1)
        np.testing.assert_array_equal(g2, g1)
        rows += len(c1)
    assert rows >= len(qs)  # near contact often enough: on average a row per configuration


def test_checks_minimum_and_dense_checks_are_the_numpy_paths(bodies):
    compiled, numpy_path, qs = bodies
    kinds = set()
    for q in qs:
        a, b = numpy_path.minimum(q), compiled.minimum(q)
        assert (a.clearance, a.link, a.other) == (b.clearance, b.link, b.other)
        kinds.add(
            "link" if b.other.startswith("link ") else SCENE["obstacles"][int(b.other.split("[")[1][:-1])]["kind"]
        )
        assert numpy_path.free(q) == compiled.free(q)
    assert {"sphere", "capsule", "box", "halfspace", "link"} <= kinds  # each kind sets some minimum
    free = [compiled.free(q) for q in qs]
    assert any(free) and not all(free)
    centres = compiled.body.centres(qs)
    for within in (compiled.margin, compiled.margin + INFLUENCE, 1.0):
        np.testing.assert_array_equal(compiled.along(centres, within), numpy_path.along(centres, within))


def test_batched_rows_are_each_configurations_rows(bodies):
    """linearise_many computes rows only where a batch's least clearance is near the threshold: every
    configuration still gets exactly its own rows (the 400 random bodies have rows at some and none at
    others, so both branches run)."""
    compiled, _, qs = bodies
    within = compiled.margin + INFLUENCE
    batch = compiled.linearise_many(qs, within)
    counts = []
    for q, (c, g) in zip(qs, batch, strict=True):
        c1, g1 = compiled.linearise(q, within)
        np.testing.assert_array_equal(c, c1)
        np.testing.assert_array_equal(g, g1)
        assert g.shape == (len(c), len(q))
        counts.append(len(c))
    assert 0 in counts and max(counts) > 0


@pytest.mark.parametrize("size", [1, 7, 64, 65, 300])
def test_joint_centres_of_a_batch_are_the_body_models(bodies, size):
    """BodyClearance.centres takes a small batch through the compiled body model's C loop and a large
    one through the body model's map: the same values to the bit as the body model's own (its virtual
    machine row by row up to 64 rows, its map beyond), as IEEE arithmetic in the order the expressions
    state must (the single-configuration build has no -ffast-math and no FMA without -march; the map's
    -march=native build may fuse, which is why a large batch stays on the map), so no plan depends on
    which path ran."""
    compiled, _, qs = bodies
    np.testing.assert_array_equal(compiled.centres(qs[:size]), compiled.body.centres(qs[:size]))


def test_no_scene_pairs_measure_nothing():
    """An arm too short to meet itself, with no obstacles: no rows, no minimum, nothing below any threshold."""
    arm = {"segments": 1, "joints_per_segment": 3, "link_length": 0.1, "joint_limit_deg": 20.0}
    task = {"kind": "waypoints", "points": [[0.0, 0.0, 0.3]], "direction": [0, 0, 1], "node_time": 0.1}
    p = problem_from_dict({"arm": arm, "task": task, "scene": {"self_collision": True}}, name="alone")
    body = BodyClearance(p)
    q = np.zeros(p.arm.dof)
    c, g = body.linearise(q, 1.0)
    assert c.shape == (0,) and g.shape == (0, p.arm.dof)
    assert body.minimum(q) is None and body.free(q)
    assert np.isinf(body.along(body.body.centres(q[None]), 1.0)).all()


def test_without_the_compiled_clearance_the_numpy_path_measures(monkeypatch, caplog):
    """A failed build (here: the compiler's error raised by the driver's build) is logged once and leaves the
    numpy path, with the same answers; so does ``EQPLAN_NO_JIT``."""
    from eqplan.constraints import compiled_clearance
    from eqplan.errors import CompileError

    def broken():
        raise CompileError("gcc failed (1): planted")

    monkeypatch.setattr(compiled_clearance, "_driver", broken)
    # an arm no other test builds, so that its library is not already made in this process
    arm = {"segments": 2, "joints_per_segment": 4, "link_length": 0.07, "joint_limit_deg": 21.0, "link_radius": 0.01}
    task = {"kind": "waypoints", "points": [[0.0, 0.0, 0.5]], "direction": [0, 0, 1], "node_time": 0.1}
    scene = {"obstacles": [{"kind": "sphere", "center": [0.1, 0.0, 0.3], "radius": 0.05}]}
    p = problem_from_dict({"arm": arm, "task": task, "scene": scene}, name="no_library")
    with caplog.at_level("WARNING", logger="eqplan.constraints.compiled_clearance"):
        body = BodyClearance(p)
    assert body.compiled is None and "planted" in caplog.text
    q = np.radians(np.tile([[12.0, -5.0]], (2, 1))).reshape(-1)
    c, g = body.linearise(q, 10.0)  # every pair is within 10 m: a row for each link and sphere, and link pair
    pairs = body.links + len(body.self_pairs)
    assert g.shape == (pairs, p.arm.dof) and body.minimum(q).clearance == pytest.approx(c.min(), abs=1e-15)
    monkeypatch.setenv("EQPLAN_NO_JIT", "1")
    assert compiled_clearance.library_of(p.arm) is None
