"""Scenes (ARM.md section 7): distances against coal, the body in closed form against the chain, problem files.

Tolerances: coal computes the same Euclidean distances in double precision
(GJK/EPA converges to ~1e-12 on these convex pairs): 1e-9 m, the issue's
figure.  Joint centres of the closed form and of the chain agree to round-off
of a 3 m arm (1e-13 m).
"""

from __future__ import annotations

import math
import tomllib
from types import SimpleNamespace

import coal
import numpy as np
import pytest

import eqplan
from eqplan.cli import main
from eqplan.obstacles import KINDS
from eqplan.problem import problem_from_dict
from eqplan.scene import (
    Obstacle,
    Scene,
    _self_clearances,
    chain_joint_centres,
    clearance,
    clearances,
    joint_centres,
    link_clearances,
    link_obstacle_distances,
    rpy_matrix,
    segment_segment,
    self_pairs,
)

from .conftest import ROOT, random_active

TOL = 1e-9


def _frame(rot, pos):
    return coal.Transform3s(np.asarray(rot, dtype=float), np.asarray(pos, dtype=float))


def capsule_of(a, b, r):
    """A coal capsule around segment a-b (coal's capsules lie along their own z, centred)."""
    d = b - a
    length = float(np.linalg.norm(d))
    z = d / length
    helper = np.eye(3)[np.argmin(np.abs(z))]
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return coal.Capsule(r, length), _frame(np.column_stack([x, np.cross(z, x), z]), 0.5 * (a + b))


def coal_distance(g1, t1, g2, t2) -> float:
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    req.rel_err, req.abs_err = 0.0, 1e-14
    return coal.distance(g1, t1, g2, t2, req, res)


def _coal_halfspace(ob):
    n = np.asarray(ob.normal)
    return coal.Halfspace(n, float(n @ np.asarray(ob.center))), coal.Transform3s()


#: Each registered obstacle kind as coal's geometry and placement (the independent reference).
COAL = {
    "sphere": lambda ob: (coal.Sphere(ob.radius), _frame(np.eye(3), ob.center)),
    "capsule": lambda ob: capsule_of(np.asarray(ob.a), np.asarray(ob.b), ob.radius),
    "box": lambda ob: (coal.Box(*ob.size), _frame(ob.rotation, ob.center)),
    "halfspace": _coal_halfspace,
}


def coal_obstacle(ob: Obstacle):
    return COAL[ob.kind](ob)


def _random_capsule(rng, c):
    a = np.asarray(c)
    return Obstacle("capsule", a=c, b=tuple(a + rng.normal(size=3) * 0.4), radius=float(rng.uniform(0.02, 0.2)))


def _random_box(rng, c):
    rot = rpy_matrix(*rng.uniform(-math.pi, math.pi, 3))
    return Obstacle("box", center=c, size=tuple(rng.uniform(0.02, 0.8, 3)), rotation=tuple(map(tuple, rot)))


def _random_halfspace(rng, c):
    n = rng.normal(size=3)
    return Obstacle("halfspace", center=c, normal=tuple(n / np.linalg.norm(n)))


#: A random obstacle of each registered kind near the paper arm, from a point ``c``.
RANDOM = {
    "sphere": lambda rng, c: Obstacle("sphere", center=c, radius=float(rng.uniform(0.02, 0.3))),
    "capsule": _random_capsule,
    "box": _random_box,
    "halfspace": _random_halfspace,
}


def random_obstacle(rng, kind) -> Obstacle:
    return RANDOM[kind](rng, tuple(rng.uniform([-1, -1, 0], [1, 1, 2.5])))


def test_every_registered_kind_has_a_reference_and_a_generator():
    """A new obstacle kind must come with coal's geometry and a random instance here, or no test covers it."""
    assert set(COAL) == set(RANDOM) == set(KINDS)


@pytest.mark.parametrize("kind", [k for k, v in KINDS.items() if v.bounded])
def test_bounding_spheres_hold_the_obstacle(kind):
    """The broad phase's bound: a point's distance to the obstacle plus the kernel's radius is at least
    its distance to the bounding centre less the extent (1e-12 m: round-off of distances of ~1 m)."""
    rng = np.random.default_rng(7)
    spec = KINDS[kind]
    for _ in range(20):
        ob = random_obstacle(rng, kind)
        centre, extent = spec.bound(ob)
        _, radius = spec.kernel_params(ob)
        x = rng.uniform(-2, 2, (200, 3)) + centre
        d = spec.distance(x, x, ob)
        assert np.all(d + radius >= np.linalg.norm(x - centre, axis=1) - extent - 1e-12)
        near = np.flatnonzero(d == 0)  # points inside the obstacle lie inside the viewer's box of it
        pts = spec.points(ob)
        assert np.all(x[near] >= pts.min(axis=0) - 1e-12) and np.all(x[near] <= pts.max(axis=0) + 1e-12)


@pytest.mark.parametrize("kind", list(KINDS))
def test_every_kind_draws_itself(kind):
    """Each kind draws on a matplotlib axis (artists added) and in the viewer's scene (one named node)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ob = random_obstacle(np.random.default_rng(3), kind)
    fig = plt.figure()
    ax = fig.add_subplot(projection="3d")
    KINDS[kind].draw(ax, ob)
    assert ax.collections or ax.lines
    plt.close(fig)
    added = []

    class Recorder:  # the viser scene methods the kinds call, recording the names they add
        def __getattr__(self, method):
            assert method.startswith("add_"), method
            return lambda name, *args, **kw: added.append(name)

    KINDS[kind].add_to(Recorder(), "/obstacles/0", ob, 2.0, (200, 70, 50))
    assert added and all(n.startswith("/obstacles/0") for n in added)


def planner_clearances(arm, scene, centres) -> np.ndarray:
    """(L,) or (P,) clearances of every link (or link pair) from the planners' CasADi kernels, in link order."""
    from eqplan.constraints.clearance import BodyClearance

    body = BodyClearance(SimpleNamespace(arm=arm, scene=scene))
    (pairs, values, _), *rest = body.evaluate(centres, 1e9)  # every pair: one kernel here
    assert not rest
    order = np.lexsort((pairs.other, pairs.link))
    return values[order]


def numpy_distances(arm, a, b, ob, r):
    return link_obstacle_distances(a, b, ob) - r


def kernel_distances(arm, a, b, ob, r):
    """The planners' clearances.  Against a halfspace the first link is measured by its moving end
    (:func:`eqplan.constraints.clearance.moving_ends`); coal measures it here as that end's capsule."""
    return planner_clearances(arm, Scene((ob,), 0.0, False, r), np.vstack([a, b[-1:]]))


@pytest.mark.parametrize("ours_of", [numpy_distances, kernel_distances], ids=["numpy", "casadi"])
@pytest.mark.parametrize("kind", list(KINDS))
def test_link_obstacle_distances_equal_coal(kind, ours_of):
    """Both implementations: the verifier's (numpy) and the planners' (CasADi kernels)."""
    rng = np.random.default_rng({"sphere": 1, "capsule": 2, "box": 3, "halfspace": 4}[kind])
    arm = eqplan.load_problem().arm
    r = 0.015
    compared = 0
    for q in random_active(rng, arm, 12):
        centres = chain_joint_centres(arm, q)
        a, b = centres[:-1], centres[1:]
        ob = random_obstacle(rng, kind)
        ours = ours_of(arm, a, b, ob, r)
        g2, t2 = coal_obstacle(ob)
        for k in range(len(a)):
            moving = ours_of is kernel_distances and kind == "halfspace" and k == 0
            g1, t1 = (coal.Sphere(r), _frame(np.eye(3), b[0])) if moving else capsule_of(a[k], b[k], r)
            theirs = coal_distance(g1, t1, g2, t2)
            if ours[k] + r > 1e-6 or kind == "halfspace":  # separated (coal's halfspaces are signed too)
                assert ours[k] == pytest.approx(theirs, abs=TOL), (k, ours[k], theirs)
                compared += 1
            else:  # the sets meet: the distance between them is 0 (to 1e-150 m), coal reports a penetration
                assert ours[k] == pytest.approx(-r, abs=1e-15) and theirs <= 1e-9
    assert compared > 100


def test_box_distance_on_known_answers():
    """A segment above a unit box, one crossing it, one beside an edge, in the box's rotated frame."""
    rot = rpy_matrix(0.3, -0.2, 1.1)
    box = Obstacle("box", center=(0.5, 0.5, 0.5), size=(1.0, 2.0, 0.5), rotation=tuple(map(tuple, rot)))
    c, R = np.array(box.center), rot

    def world(p):
        return c + R @ np.asarray(p, dtype=float)

    seg = np.array(
        [
            [world([-2, 0, 0.25 + 0.3]), world([2, 0, 0.25 + 0.3])],  # 0.3 above the top face
            [world([-2, 0, 0]), world([2, 0.1, 0.1])],  # through the box
            [world([0.5 + 0.3, 1 + 0.4, -1]), world([0.5 + 0.3, 1 + 0.4, 1])],
        ]
    )  # beside an edge
    d = link_obstacle_distances(seg[:, 0], seg[:, 1], box)
    np.testing.assert_allclose(d, [0.3, 0.0, 0.5], atol=1e-14)


def test_self_distances_equal_coal_on_a_curled_arm():
    """An arm that curls back near itself: every pair l - k >= 3 against coal."""
    arm = eqplan.Arm(5, 6, (0.1,) * 5, math.radians(15))
    q = np.tile([math.radians(15), math.radians(14)], (5, 1))  # every segment bent the same way: a spiral
    centres = chain_joint_centres(arm, q)
    a, b = centres[:-1], centres[1:]
    pairs = self_pairs(len(a))
    ours = segment_segment(a[pairs[:, 0]], b[pairs[:, 0]], a[pairs[:, 1]], b[pairs[:, 1]])
    r = 0.02
    for (k, l_), d in zip(pairs, ours, strict=True):
        g1, t1 = capsule_of(a[k], b[k], r)
        g2, t2 = capsule_of(a[l_], b[l_], r)
        theirs = coal_distance(g1, t1, g2, t2)
        assert d - 2 * r == pytest.approx(theirs, abs=TOL), (k, l_)
    near = clearance(Scene(link_radius=r), centres)
    assert near.clearance == pytest.approx(ours.min() - 2 * r, abs=1e-15)
    kernels = planner_clearances(arm, Scene(link_radius=r), centres)  # the planners' kernels: the same pairs
    np.testing.assert_allclose(kernels, ours - 2 * r, atol=1e-14, rtol=0)
    assert near.clearance < 0.1  # the spiral comes back within 10 cm of itself


@pytest.mark.parametrize(("segments", "joints"), [(1, 1), (2, 3), (5, 6), (3, 7)])
def test_joint_centres_closed_form_equal_the_chain(segments, joints):
    rng = np.random.default_rng(10 * segments + joints)
    arm = eqplan.Arm(segments, joints, tuple(rng.uniform(0.05, 0.2, segments)), math.radians(15))
    qs = random_active(rng, arm, 6)
    closed = joint_centres(arm, qs)
    for q, c in zip(qs, closed, strict=True):
        np.testing.assert_allclose(c, chain_joint_centres(arm, q), atol=1e-13, rtol=0)


@pytest.mark.parametrize("count", [5, 300], ids=["row by row", "compiled map"])
def test_batched_chain_centres_equal_the_chain_frames(count):
    """The verifier's batch of joint centres against the chain's frames one configuration at a time.
    Both evaluate the same products, in compiled code and in CasADi's VM: round-off of 1 m lengths."""
    rng = np.random.default_rng(count)
    arm = eqplan.Arm(4, 5, tuple(rng.uniform(0.05, 0.2, 4)), math.radians(20))
    qs = random_active(rng, arm, count)
    batch = chain_joint_centres(arm, qs)
    assert batch.shape == (count, 21, 3)
    for q, c in zip(qs, batch, strict=True):
        frames = arm.chain_frames(q)
        tips = np.array([np.zeros(3)] + [t[:3, 3] for kind, _, _, t in frames if kind == "link"])
        np.testing.assert_allclose(c, tips, atol=1e-14, rtol=0)


def test_batched_clearances_equal_brute_force_and_the_broad_phase_culls():
    """Every kind of obstacle and self-collision, many bodies at once, against every pair of each body
    computed without a broad phase (:func:`link_clearances`): the same pair formulas, so the same
    floats; and the nearest pair named is one that has that clearance."""
    rng = np.random.default_rng(7)
    arm = eqplan.Arm(5, 6, (0.1,) * 5, math.radians(40))
    obstacles = tuple(
        Obstacle(**{**random_obstacle(rng, kind).__dict__, "name": f"scene.obstacles[{i}]"})
        for i, kind in enumerate([*KINDS, next(iter(KINDS))])
    )
    scene = Scene(obstacles, 0.01, True, 0.015)
    centres = chain_joint_centres(arm, random_active(rng, arm, 200))
    nearest = clearances(scene, centres)
    for c, n in zip(centres, nearest, strict=True):
        brute = link_clearances(scene, c)
        assert n.clearance == brute.min()
        assert brute[n.link] == n.clearance
        if n.other.startswith("link"):
            assert brute[int(n.other.split()[1])] == n.clearance
    kinds = {n.other.startswith("link") for n in nearest}
    assert kinds == {True, False}, "both obstacles and self pairs must set some body's clearance"
    d, _ = _self_clearances(centres[:, :-1], centres[:, 1:], self_pairs(30), 0.015)
    assert np.isinf(d).mean() > 0.5, "the broad phase culled less than half of the self pairs"


CLUTTER = ROOT / "problems" / "clutter_arc.toml"


def test_blind_plan_in_clutter_is_a_collision_exit_1(tmp_path, capsys):
    out = tmp_path / "qp"
    assert main(["solve", str(CLUTTER), "--out", str(out), "-o", "scene=false"]) == 1
    import json

    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "collision"
    assert summary["min_clearance_m"] < 0 and "scene.obstacles[" in summary["min_clearance_at"]
    from eqplan.results import read_trajectory_csv

    cols = read_trajectory_csv(out / "trajectory.csv")
    assert cols["clearance_m"].min() == summary["min_clearance_nodes_m"]


def test_start_in_collision_is_bad_input(tmp_path, capsys):
    text = CLUTTER.read_text().replace("center = [-0.9035, 0.2758, 0.9435]", "center = [0.05, 0.0, 1.0]")
    (tmp_path / "p.toml").write_text(text)
    assert main(["solve", str(tmp_path / "p.toml"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "[start] active_deg: the start configuration is in collision" in err[0]
    assert "scene.obstacles[0]" in err[0] and "margin, 0.01 m" in err[0]
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (("radius = 0.07", "radius = -0.07"), r"scene.obstacles\[0\].radius: expected a number > 0"),
        (('kind = "sphere"', 'kind = "cone"'), r"scene.obstacles\[0\].kind: expected one of"),
        (("radius = 0.07", "radius = 0.07\nheight = 1"), r"scene.obstacles\[0\].height: unknown key"),
        (("margin = 0.01", "margin = -0.01"), r"\[scene\] margin: expected a number >= 0"),
        (("self_collision = true", "self_collision = 1"), r"\[scene\] self_collision: expected true or false"),
        (("link_radius = 0.015", "link_radius = -1.0"), r"\[arm\] link_radius: expected a number >= 0"),
    ],
)
def test_bad_scene_keys(tmp_path, edit, message):
    (tmp_path / "p.toml").write_text(CLUTTER.read_text().replace(*edit, 1))
    with pytest.raises(eqplan.ProblemError, match=message):
        eqplan.load_problem(tmp_path / "p.toml")


def test_qp_keeps_the_margin_on_the_clutter_arc():
    """Every node to 1e-12 m / 1e-10 deg, in the box, every node and motion sample at least the margin
    from the spheres and from itself (on the chain), where the blind plan runs through them."""
    problem = eqplan.load_problem(CLUTTER)
    traj = eqplan.solve(problem, "qp")
    assert traj.plan.status is eqplan.Status.OK, traj.plan.message
    s = traj.summary
    assert s["max_pos_err_m"] <= 1e-12 and s["max_dir_err_deg"] <= 1e-10 and s["max_limit_violation_deg"] == 0
    assert traj.measured.clearance_m.min() >= problem.scene.margin
    assert traj.motion.clearance_m.min() >= problem.scene.margin
    assert s["status"] != "collision"
    # the nodes as first reached need the task slowed; smoothed over the whole path they need not
    assert traj.plan.info["smoothing"]["slowdown_before"] > 1.2 and traj.motion.slowdown == 1.0
    blind = eqplan.solve(problem, "qp", scene=False, motion=False)
    assert blind.measured.clearance_m.min() < 0


def _tip_problem(rng, kind, planner="qp"):
    """A reachable single target, and an obstacle of ``kind`` on the body of ``planner``'s scene-blind plan."""
    arm = eqplan.load_problem().arm
    base = {"segments": 5, "joints_per_segment": 6, "link_length": 0.1, "joint_limit_deg": 15.0, "link_radius": 0.015}
    for _ in range(DRAWS):
        f = arm.fk_chain(rng.uniform(-0.2, 0.2, (5, 2)))
        task = {"kind": "waypoints", "points": [f[:3, 3].tolist()], "direction": f[:3, 2].tolist(), "node_time": 1.0}
        blind = eqplan.solve(problem_from_dict({"arm": base, "task": task}), planner, motion=False)
        c = joint_centres(arm, blind.active[0])
        x, tip = c[18], c[-1]
        tang = (c[19] - c[18]) / np.linalg.norm(c[19] - c[18])
        side = np.cross(tang, rng.normal(size=3))
        side /= np.linalg.norm(side)
        if kind == "sphere":
            ob = {"kind": "sphere", "center": (x + 0.03 * side).tolist(), "radius": 0.05}
        elif kind == "capsule":
            w = np.cross(side, tang)
            ob = {
                "kind": "capsule",
                "a": (x + 0.03 * side - 0.2 * w).tolist(),
                "b": (x + 0.03 * side + 0.2 * w).tolist(),
                "radius": 0.03,
            }
        elif kind == "box":
            ob = {
                "kind": "box",
                "center": (x + 0.05 * side).tolist(),
                "size": [0.08, 0.08, 0.08],
                "rpy_deg": [10, 20, 30],
            }
        else:  # a wall 2 cm into the blind body, with the tip, the base and the straight start clear of it
            wall = _wall_beside(x, tang, tip, clear=0.04)
            if wall is None:
                continue
            ob = {"kind": "halfspace", "point": wall[0].tolist(), "normal": wall[1].tolist()}
        try:
            return problem_from_dict({"arm": base, "task": task, "scene": {"margin": 0.01, "obstacles": [ob]}}), blind
        except eqplan.ProblemError:  # the straight start would be in collision: another draw
            continue
    raise AssertionError(f"no {kind} problem in {DRAWS} draws")


#: Draws of :func:`_tip_problem` before it gives up (each costs one scene-blind solve, about 0.1 s).
DRAWS = 20


def _wall_beside(x, tang, tip, clear):
    """``(point, normal)`` of a halfspace whose solid holds ``x`` 2 cm deep, its boundary along the body's
    tangent ``tang``, with the base, the straight arm's tip (0, 0, 3) and ``tip`` at least ``clear`` [m]
    on its free side (so the straight start is clear by construction); None when no side of 72 does."""
    u = np.cross(tang, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(tang, u)
    for angle in np.linspace(0.0, 2 * np.pi, 72, endpoint=False):
        n = np.cos(angle) * u + np.sin(angle) * v
        point = x + 0.02 * n
        if min((y - point) @ n for y in (np.zeros(3), np.array([0.0, 0.0, 3.0]), tip)) >= clear:
            return point, n
    return None


@pytest.mark.parametrize("kind", list(KINDS))
def test_a_points_distance_is_a_links_of_no_length(kind):
    """:meth:`~eqplan.obstacles.ObstacleKind.point_distance` (the flood fill's, its own formula for a box
    and a capsule) against the link distance compared with coal above, at points near and inside random
    obstacles (1e-12 m: round-off of distances of about 1 m)."""
    rng = np.random.default_rng({"sphere": 21, "capsule": 22, "box": 23, "halfspace": 24}[kind])
    spec = KINDS[kind]
    for _ in range(20):
        ob = random_obstacle(rng, kind)
        corners = np.asarray(spec.points(ob), dtype=float)  # and their middle: inside a bounded kind
        x = np.vstack([corners, corners.mean(axis=0) + rng.uniform(-0.6, 0.6, (300, 3)), corners.mean(axis=0)])
        assert spec.point_distance(x, ob) == pytest.approx(spec.distance(x, x, ob), abs=1e-12)


@pytest.mark.parametrize("kind", list(KINDS))
def test_qp_keeps_the_margin_from_each_kind_of_obstacle(kind):
    rng = np.random.default_rng({"sphere": 11, "capsule": 12, "box": 13, "halfspace": 14}[kind])
    for _ in range(2):
        problem, blind = _tip_problem(rng, kind)
        assert measure_clearance(problem, blind.active[0]) < problem.scene.margin  # the blind plan collides
        traj = eqplan.solve(problem, "qp", motion=False)
        assert traj.status is eqplan.Status.OK, traj.plan.message
        assert traj.summary["max_pos_err_m"] <= 1e-12 and traj.summary["max_dir_err_deg"] <= 1e-10
        assert traj.measured.clearance_m.min() >= problem.scene.margin


def measure_clearance(problem, active) -> float:
    return clearance(problem.scene, chain_joint_centres(problem.arm, active)).clearance


def test_no_way_through_is_unreachable_naming_the_closest_pair(tmp_path, capsys):
    """A target inside a sphere: refused at once (:mod:`eqplan.enclosure`), exit 1, the message names the
    sphere."""
    text = CLUTTER.read_text().replace("nodes = 101", "nodes = 3")
    # a huge sphere around the arc's middle: the tip cannot get there
    text = text.replace("center = [-0.9161, 0.0817, 1.4035]\nradius = 0.07", "center = [0.35, 0.1, 1.45]\nradius = 0.2")
    (tmp_path / "p.toml").write_text(text)
    assert main(["solve", str(tmp_path / "p.toml"), "--out", str(tmp_path / "out")]) == 1
    out = capsys.readouterr().out
    assert "unreachable" in out and "the target is closer to scene.obstacles[2] than" in out
    assert (tmp_path / "out" / "summary.json").is_file()


@pytest.mark.parametrize("kind", [*KINDS, "self"])
def test_clearance_gradients_against_finite_differences(kind):
    """The planners' clearance gradients (the kernels' derivatives carried through the body's Jacobian)
    against central differences of the verifier's exact clearances (numpy, joint centres of the chain).

    Step 1e-6 rad: the error is ~ h^2 |c'''| ~ 1e-12 plus round-off 1e-16 / h ~ 1e-10 m/rad; bound 1e-8.
    """
    from eqplan.constraints.clearance import BodyClearance

    arm = eqplan.load_problem().arm
    rng = np.random.default_rng({"sphere": 1, "capsule": 2, "box": 3, "halfspace": 4, "self": 5}[kind])
    checked = 0
    for _ in range(6):
        q = rng.uniform(-0.12, 0.12, arm.dof)
        scene = (
            Scene((), 0.0, True, 0.02) if kind == "self" else Scene((random_obstacle(rng, kind),), 0.0, False, 0.015)
        )

        values, grads = BodyClearance(SimpleNamespace(arm=arm, scene=scene)).linearise(q, 1e9)

        def exact(x, scene=scene):  # every pair's clearance, in the order of the planners' pairs
            centres = chain_joint_centres(arm, x.reshape(-1, 2))
            a, b = centres[:-1], centres[1:]
            if kind == "self":
                p = self_pairs(len(a))
                return segment_segment(a[p[:, 0]], b[p[:, 0]], a[p[:, 1]], b[p[:, 1]]) - 2 * scene.link_radius
            if kind == "halfspace":  # the planners measure the first link by its moving end (moving_ends)
                a = a.copy()
                a[0] = b[0]
            return link_obstacle_distances(a, b, scene.obstacles[0]) - scene.link_radius

        np.testing.assert_allclose(values, exact(q), atol=1e-13, rtol=0)
        h = 1e-6
        fd = np.stack([(exact(q + h * e) - exact(q - h * e)) / (2 * h) for e in np.eye(arm.dof)], axis=-1)
        apart = exact(q) > 1e-3  # pairs in contact have no gradient (and no planner goes there)
        np.testing.assert_allclose(grads[apart], fd[apart], atol=1e-8, rtol=0)
        checked += int(apart.sum())
    assert checked > 20


def test_body_model_against_the_chain_and_differences():
    from eqplan.kinematics.body import body_model

    arm = eqplan.Arm(3, 4, (0.1, 0.07, 0.12), math.radians(15))
    body = body_model(arm)
    q = np.random.default_rng(8).uniform(-0.26, 0.26, arm.dof)
    centres, jac = body(q)
    np.testing.assert_allclose(centres, chain_joint_centres(arm, q.reshape(3, 2)), atol=1e-14, rtol=0)
    h = 1e-6
    fd = np.stack([(body(q + h * e)[0] - body(q - h * e)[0]) / (2 * h) for e in np.eye(arm.dof)], axis=-1)
    np.testing.assert_allclose(jac, fd, atol=1e-8, rtol=0)  # ~ h^2 |x'''| + 1e-16 / h


def _distance_to_polyline(q: np.ndarray, way: np.ndarray) -> np.ndarray:
    """(S,) distance in active angles of each row of q (S, 2N) to the polyline through way (K, 2N)."""
    best = np.full(len(q), np.inf)
    for a, b in zip(way[:-1], way[1:], strict=True):
        d = b - a
        t = np.clip((q - a) @ d / max(d @ d, 1e-300), 0, 1)
        best = np.minimum(best, np.linalg.norm(q - (a + t[:, None] * d), axis=1))
    return best


def test_the_approach_goes_around_an_obstacle_on_the_straight_line():
    """A sphere on the body halfway along the straight line from the straight start to the first node:
    the approach (a retraction along the tip's axis, or OMPL) goes around it; the motion keeps the margin
    at every row (measured on the chain)
    and moves exactly along the approach's lines (1e-9 rad: the motion's interpolation of a line)."""
    rng = np.random.default_rng(21)
    base = {"segments": 5, "joints_per_segment": 6, "link_length": 0.1, "joint_limit_deg": 15.0, "link_radius": 0.015}
    arm = eqplan.load_problem().arm
    around = 0
    for _ in range(6):
        f = arm.fk_chain(rng.uniform(-0.25, 0.25, (5, 2)))
        task = {"kind": "waypoints", "points": [f[:3, 3].tolist()], "direction": f[:3, 2].tolist(), "node_time": 1.0}
        blind = eqplan.solve(problem_from_dict({"arm": base, "task": task}), "qp", motion=False)
        mid = joint_centres(arm, 0.5 * blind.active[0])
        ob = {"kind": "sphere", "center": mid[int(rng.integers(15, 28))].tolist(), "radius": 0.04}
        try:
            problem = problem_from_dict({"arm": base, "task": task, "scene": {"margin": 0.01, "obstacles": [ob]}})
        except eqplan.ProblemError:  # the start itself is too close: another draw
            continue
        traj = eqplan.solve(problem, "qp")
        line = np.linspace(0, 1, 200)[:, None] * (traj.active[0].reshape(-1) - problem.start.reshape(-1))
        if min(measure_clearance(problem, q.reshape(5, 2)) for q in line) >= problem.scene.margin:
            continue  # the plan's first node has a free straight line: nothing to go around
        assert traj.status is eqplan.Status.OK, traj.plan.message
        assert traj.summary["approach"]["method"] in ("retraction", "RRTConnect") and len(traj.approach) > 2
        assert traj.motion.clearance_m.min() >= problem.scene.margin
        assert traj.summary["min_clearance_m"] >= problem.scene.margin
        rows = traj.motion.active[traj.motion.phase == "approach"].reshape(-1, arm.dof)
        way = traj.approach.reshape(len(traj.approach), -1)
        assert _distance_to_polyline(rows, way).max() <= 1e-9
        around += 1
    assert around >= 2


def test_qp_keeps_the_self_margin_on_an_arm_that_curls_back():
    """Targets of a 4 x 4 arm with 40 deg joints curled one way: the scene-blind plan brings links
    within the margin of each other (or through each other); with ``self_collision`` the plan keeps
    the margin at every node and motion sample (on the chain)."""
    base = {"segments": 4, "joints_per_segment": 4, "link_length": 0.1, "joint_limit_deg": 40.0, "link_radius": 0.02}
    rng = np.random.default_rng(3)
    lim = math.radians(40)
    checked = 0
    for _ in range(12):
        q = rng.uniform(-lim, lim, (4, 2))
        q[:, 0] = np.minimum(np.abs(q[:, 0]) + 0.3, lim)  # every pitch the same way: the arm curls
        task = {"kind": "waypoints", "points": [[0, 0, 1.0]], "direction": [0, 0, 1], "node_time": 1.0}
        arm = problem_from_dict({"arm": base, "task": task}).arm
        f = arm.fk_chain(q)
        task.update(points=[f[:3, 3].tolist()], direction=f[:3, 2].tolist())
        problem = problem_from_dict({"arm": base, "task": task, "scene": {"margin": 0.01}})
        blind = eqplan.solve(problem, "qp", scene=False, motion=False)
        if blind.plan.status is not eqplan.Status.OK or blind.measured.clearance_m.min() >= 0.01:
            continue
        traj = eqplan.solve(problem, "qp")
        assert traj.plan.status is eqplan.Status.OK, traj.plan.message
        assert traj.summary["max_pos_err_m"] <= 1e-12 and traj.summary["max_dir_err_deg"] <= 1e-10
        assert traj.summary["min_clearance_m"] >= 0.01 and "link" in traj.summary["min_clearance_at"]
        checked += 1
    assert checked >= 2


def test_nlp_keeps_the_margin_on_the_clutter_arc():
    """nlp on the clutter arc: every node to 1e-12 m / 1e-10 deg, in the box, every node and motion
    sample at least the margin (on the chain).  (Whether IPOPT needs clearance constraints here
    depends on its seed; the test below puts an obstacle where its blind answer goes.)"""
    problem = eqplan.load_problem(CLUTTER)
    traj = eqplan.solve(problem, "nlp")
    assert traj.plan.status is eqplan.Status.OK, traj.plan.message
    s = traj.summary
    assert s["max_pos_err_m"] <= 1e-12 and s["max_dir_err_deg"] <= 1e-10 and s["max_limit_violation_deg"] == 0
    assert s["min_clearance_m"] >= problem.scene.margin


@pytest.mark.parametrize("kind", list(KINDS))
def test_nlp_keeps_the_margin_where_its_blind_answer_collides(kind):
    """A single target with an obstacle on the body of the least-motion answer: the scene-blind nlp
    collides, nlp with the scene keeps the margin (its constraints, not luck, hold the body off)."""
    rng = np.random.default_rng({"sphere": 31, "capsule": 32, "box": 33, "halfspace": 34}[kind])
    checked = 0
    for _ in range(2):
        problem, blind = _tip_problem(rng, kind, "nlp")
        assert measure_clearance(problem, blind.active[0]) < problem.scene.margin  # the blind answer collides
        traj = eqplan.solve(problem, "nlp")
        assert traj.plan.status is eqplan.Status.OK, traj.plan.message
        assert traj.summary["max_pos_err_m"] <= 1e-12 and traj.summary["max_dir_err_deg"] <= 1e-10
        assert traj.summary["min_clearance_m"] >= problem.scene.margin
        checked += 1
    assert checked >= 2


def test_a_scene_with_nothing_to_measure_plans_without_clearance(tmp_path):
    """Three links (none 3 apart) and no obstacles: no pair to measure; every planner plans, and the
    results have no clearance (ARM.md section 7: absent when nothing is checked)."""
    base = {"segments": 1, "joints_per_segment": 3, "link_length": 0.1, "joint_limit_deg": 30.0, "link_radius": 0.01}
    task = {"kind": "waypoints", "points": [[0, 0, 0.3]], "direction": [0, 0, 1], "node_time": 1.0}
    arm = problem_from_dict({"arm": base, "task": task}).arm
    f = arm.fk_chain(np.array([[0.3, 0.2]]))
    task.update(points=[f[:3, 3].tolist()], direction=f[:3, 2].tolist())
    problem = problem_from_dict({"arm": base, "task": task, "scene": {"margin": 0.01}})
    for planner in ("rr", "qp", "nlp"):
        traj = eqplan.solve(problem, planner)
        assert traj.measured.clearance_m is None and "min_clearance_m" not in traj.summary
        assert planner == "rr" or traj.status is eqplan.Status.OK


@pytest.mark.parametrize("far_sphere", [False, True])
def test_the_margin_holds_between_links_of_no_thickness(far_sphere):
    """``link_radius = 0`` with a margin: links must keep the margin from each other whether or not the
    scene has obstacles (a spiralling start, links 6 and 23 crossing, was accepted without one)."""
    scene = {"margin": 0.05}
    if far_sphere:
        scene["obstacles"] = [{"kind": "sphere", "center": [5.0, 5.0, 5.0], "radius": 0.1}]
    data = {
        "arm": {"segments": 5, "joints_per_segment": 6, "link_length": 0.1, "joint_limit_deg": 15.0},
        "start": {"active_deg": [[15.0, 14.0]] * 5},
        "task": {"kind": "waypoints", "points": [[0.3, 0.3, 2.5]], "direction": [0, 0, 1.0], "node_time": 1.0},
        "scene": scene,
    }
    with pytest.raises(eqplan.ProblemError, match="start configuration is in collision: link 6 is 0 m from link 23"):
        problem_from_dict(data)
    data["scene"]["margin"] = 0.0  # no thickness and no margin: links that touch keep it
    assert problem_from_dict(data).scene.margin == 0.0


@pytest.mark.parametrize(("planner", "gap", "margin", "radius"), [("qp", 0.025, 0.01, 0.015), ("nlp", 0.0, 0.0, 0.0)])
def test_a_floor_at_exactly_the_margin_below_the_base(planner, gap, margin, radius):
    """The paper's arc over a floor ``gap`` below the base, the base link exactly at the margin from it
    (0.025 m - 0.015 m link radius = 0.01 m; or a floor through the base with margin 0): the base end
    never moves, so nothing a planner does changes that pair, and the dense checks must not wait on it
    (both planners gave up after 36-42 s, 'no collision-free approach', before).  Every node and every
    motion row keeps the margin, on the chain."""
    data = tomllib.loads((ROOT / "problems" / "paper_arc.toml").read_text())
    data["arm"]["link_radius"] = radius
    data["scene"] = {
        "margin": margin,
        "obstacles": [{"kind": "halfspace", "point": [0.0, 0.0, -gap], "normal": [0.0, 0.0, 1.0]}],
    }
    problem = problem_from_dict(data, name="over_a_floor")
    traj = eqplan.solve(problem, planner)
    assert traj.status is eqplan.Status.OK, traj.plan.message
    s = traj.summary
    assert s["max_pos_err_m"] <= 1e-12 and s["max_dir_err_deg"] <= 1e-10 and s["max_limit_violation_deg"] == 0
    assert traj.measured.clearance_m.min() >= margin and traj.motion.clearance_m.min() >= margin
    assert traj.measured.clearance_m.min() == pytest.approx(margin, abs=1e-15)  # the base link, at the margin
