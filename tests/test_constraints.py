"""The node constraints (:mod:`eqplan.constraints`), pink and mink style: each inactive far from its bound,
active near it, its Jacobian against finite differences, its violation against its definition, bad
parameters refused; and the interface itself: a new constraint is one builder that both planners and
the verification take up."""

from __future__ import annotations

import math
from dataclasses import replace
from types import SimpleNamespace

import casadi as ca
import numpy as np
import pytest

import eqplan
from eqplan.constraints import BUILDERS, Constraint, Kind, cache_key, node_constraints
from eqplan.constraints.box import box
from eqplan.constraints.rate import rate
from eqplan.constraints.relaxed import relaxed
from eqplan.planners import PLANNERS
from eqplan.planners.node_solver import Limits
from eqplan.planners.qp import QPOptions

from .conftest import make_problem, random_active

#: Central differences with step 1e-6 rad on functions of unit size: truncation ~1e-12, round-off
#: ~1e-16 / 1e-6 = 1e-10; the Jacobians must agree to 1e-8.
FD_STEP, FD_TOL = 1e-6, 1e-8


@pytest.fixture(scope="module")
def arm():
    return make_problem(segments=3, joints=2, limit_deg=20.0).arm


def each(arm):
    """One of each constraint module's, on ``arm`` (rate: 0.05 rad per node)."""
    return [box(arm), box(arm, "relaxed"), relaxed(arm), rate(arm, 0.05)]


def _g(c: Constraint) -> ca.Function:
    """``g(q, q_prev)`` as a function."""
    q, prev = ca.SX.sym("q", c.dof), ca.SX.sym("q_prev", c.dof)
    return ca.Function("g", [q, prev], [c.symbolic(q, prev)])


def _fd_jacobian(c: Constraint, q, q_prev):
    g = _g(c)
    cols = []
    for i in range(c.dof):
        e = np.zeros(c.dof)
        e[i] = FD_STEP
        cols.append((np.asarray(g(q + e, q_prev)) - np.asarray(g(q - e, q_prev))).ravel() / (2 * FD_STEP))
    return np.column_stack(cols)


@pytest.mark.parametrize("index", range(4), ids=["box", "relaxed box", "relaxed", "rate"])
def test_rows_are_the_exact_linearisation(arm, index):
    """``rows(q)`` is ``lower - g <= J dq <= upper - g``, J against central differences of ``g``."""
    c = each(arm)[index]
    rng = np.random.default_rng(index)
    q, q_prev = (random_active(rng, arm, 2, 0.3).reshape(2, -1)).astype(float)
    G, h = c.rows(q, q_prev if c.kind.coupled else None)
    jac = _fd_jacobian(c, q, q_prev)
    up, lo = np.isfinite(c.upper), np.isfinite(c.lower)
    g = np.asarray(_g(c)(q, q_prev)).ravel()
    assert np.allclose(G, np.vstack([jac[up], -jac[lo]]), atol=FD_TOL, rtol=0)
    assert np.allclose(h, np.concatenate([(c.upper - g)[up], (g - c.lower)[lo]]), atol=1e-15, rtol=0)


@pytest.mark.parametrize("index", range(4), ids=["box", "relaxed box", "relaxed", "rate"])
def test_inactive_far_away_and_active_past_the_bound(arm, index):
    """Well inside (angles of 1e-3 rad, changes of 1e-3 rad) no node violates and every row has slack;
    past the bound by a known amount, the violation is that amount (in degrees, to 1e-9 deg)."""
    c = each(arm)[index]
    start = np.zeros(arm.dof)
    inside = np.full((2, arm.segments, 2), 1e-3)
    inside[1] += 1e-3
    assert np.all(c.violation(inside, start) == 0)
    G, h = c.rows(inside[1].ravel(), inside[0].ravel() if c.kind.coupled else None)
    assert np.all(h > 0)  # every row has slack: the constraint is inactive there
    over = 1e-2  # rad past the bound
    out = inside.copy()
    if c.name == "box":
        out[1, 1, 0] = arm.joint_limit + over
        want = math.degrees(over)
    elif c.name == "relaxed box":
        out[1, 1, 0] = arm.relaxed.alpha_max + over
        want = math.degrees(over)  # alpha of a pure pitch is the pitch
    elif c.name == "relaxed":
        out[1, 1] = (arm.relaxed.alpha_max + over, 0.0)
        want = math.degrees(over)
    else:
        out[1, 2, 1] = out[0, 2, 1] + 0.05 + over
        want = math.degrees(over)
    v = c.violation(out, start)
    assert v[0] == 0 and v[1] == pytest.approx(want, abs=1e-9)


def test_kinds_and_bounds(arm):
    """Each module's kind; a coupled bound shifts with the previous node; a coupled constraint asked for
    without the previous node refuses (it would be linearised against zeros)."""
    kinds = {c.name: c.kind for c in each(arm)}
    assert kinds == {
        "box": Kind.BOUND,
        "relaxed box": Kind.BOUND,
        "relaxed": Kind.ROW,
        "rate": Kind.COUPLED_BOUND,
    }
    r = rate(arm, 0.05)
    prev = np.linspace(-0.1, 0.1, arm.dof)
    lo, hi = r.bounds(prev)
    assert np.array_equal(lo, prev - 0.05) and np.array_equal(hi, prev + 0.05)
    with pytest.raises(ValueError, match="needs the previous node"):
        r.rows(prev)
    with pytest.raises(ValueError, match="not a bound"):
        relaxed(arm).bounds()


def test_relaxed_projection_lands_on_the_limit(arm):
    """The relaxed limit's projection: points outside end on ``cos p cos y = cos alpha_max`` (to 1e-15),
    points inside are left as they are."""
    c = relaxed(arm)
    rng = np.random.default_rng(5)
    q = rng.uniform(-0.8, 0.8, arm.dof)
    p = c.project(q).reshape(-1, 2)
    cos = np.cos(p[:, 0]) * np.cos(p[:, 1])
    was_in = (np.cos(q[0::2]) * np.cos(q[1::2])) >= arm.relaxed.cos_bound()
    assert np.all(cos >= arm.relaxed.cos_bound())
    assert np.allclose(cos[~was_in], arm.relaxed.cos_bound(), atol=1e-15, rtol=0)
    assert np.array_equal(p[was_in], q.reshape(-1, 2)[was_in])


@pytest.mark.parametrize("bad", [0.0, -1.0, math.inf, math.nan, "1"])
def test_bad_parameters_raise(arm, bad):
    with pytest.raises(eqplan.InputError, match="rate limit"):
        rate(arm, bad)


def test_bad_limit_mode_raises(arm):
    with pytest.raises(eqplan.InputError, match="limits: expected 'box' or 'relaxed'"):
        box(arm, "soft")


def test_assembled_from_the_options_and_keyed_by_them():
    """``node_constraints`` takes what the options ask for; the cache key changes with any of it."""
    p = make_problem(segments=3, joints=2)
    plain = node_constraints(p, QPOptions())
    assert [c.name for c in plain] == ["box"]
    both = node_constraints(p, QPOptions(limits="relaxed", max_rate=0.5))
    assert [c.name for c in both] == ["relaxed box", "relaxed", "rate"]
    keys = {cache_key(node_constraints(p, QPOptions(max_rate=r))) for r in (None, 0.5, 0.6)}
    assert len(keys) == 3
    assert node_constraints(p, SimpleNamespace(limits="none")) == []


def _narrow_builder(index: int, upper: float):
    """A new constraint, as a module would add it: one angle bounded above (a BOUND)."""

    def of(problem, opts):
        dof = problem.arm.dof
        hi = np.full(dof, np.inf)
        hi[index] = upper

        def measure(active, _start):
            return np.degrees(np.maximum(active.reshape(len(active), -1)[:, index] - upper, 0.0))

        return Constraint("narrow", Kind.BOUND, lambda q, _p: q, np.full(dof, -np.inf), hi, dof, measure, key=(upper,))

    return of


def test_a_new_bound_is_held_by_both_planners_and_verified(paper, monkeypatch):
    """One builder added to the list, nothing else: qp and nlp both keep the new bound (exactly: a bound),
    the summary reports it, and a plan that breaks it is ``failed`` naming it."""
    free = eqplan.solve(paper, "qp", motion=False)
    flat = free.active.reshape(len(free.active), -1)
    index = int(np.argmax(flat.max(axis=0)))  # the angle that rises highest on the free plan
    upper = 0.8 * float(flat[:, index].max())
    monkeypatch.setattr("eqplan.constraints.BUILDERS", [*BUILDERS, _narrow_builder(index, upper)])
    for planner in ("qp", "nlp"):
        traj = eqplan.solve(paper, planner, motion=False)
        assert traj.status is eqplan.Status.OK, traj.plan.message
        assert traj.active.reshape(len(traj.active), -1)[:, index].max() <= upper
        assert traj.summary["constraint_violations"]["narrow"] == {"max": 0.0, "unit": "deg"}
    # a planner that ignores it (the free plan handed back) is failed by the verification
    spec = PLANNERS["qp"]
    monkeypatch.setitem(PLANNERS, "qp", replace(spec, plan=lambda problem, opts: free.plan))
    broken = eqplan.solve(paper, "qp", motion=False)
    assert broken.status is eqplan.Status.FAILED
    assert "outside the narrow limit" in broken.plan.message


def test_a_planner_that_ignores_max_rate_is_failed(paper, monkeypatch):
    """``solve`` checks every constraint of the options, the rate limit included, whatever the planner says."""
    free = eqplan.solve(paper, "qp", motion=False)
    spec = PLANNERS["qp"]
    monkeypatch.setitem(PLANNERS, "qp", replace(spec, plan=lambda problem, opts: free.plan))
    traj = eqplan.solve(paper, "qp", motion=False, max_rate=0.005)
    assert traj.status is eqplan.Status.FAILED
    assert "outside the rate limit" in traj.plan.message


def test_a_coupled_row_is_linearised_against_the_previous_node():
    """qp's limits take a coupled row's rows only with the previous node, and from the real one."""
    p = make_problem(segments=3, joints=2)
    dof = p.arm.dof

    def of(problem, opts):
        # |q - q_prev|^2 <= 0.01: a coupled row
        return Constraint(
            "step",
            Kind.COUPLED_ROW,
            lambda q, prev: ca.sumsqr(q - prev),
            np.array([-np.inf]),
            np.array([0.01]),
            dof,
            lambda a, s: np.zeros(len(a)),
        )

    import eqplan.constraints as constraints

    old = constraints.BUILDERS
    constraints.BUILDERS = [*old, of]
    try:
        limits = Limits(p, QPOptions())
    finally:
        constraints.BUILDERS = old
    assert limits.couples and not limits.box_only
    q, prev = np.full(dof, 0.02), np.full(dof, -0.01)
    assert limits.inequalities(q) == (None, None)  # the first node: no previous one, no row
    G, h = limits.inequalities(q, prev)
    assert np.allclose(G, 2 * (q - prev)[None], atol=1e-15, rtol=0)
    assert h == pytest.approx([0.01 - np.sum((q - prev) ** 2)], abs=1e-15)


# ------------------------------------------------------------------ the clearance and the tension limit


def _beside(gap: float, link_radius: float = 0.01, margin: float = 0.01, start="straight"):
    """A 3x2 arm (links of 0.1 m), and a sphere of 0.05 m whose clearance from the arm straight up is
    ``margin + gap``: beside the fourth link, on the x axis."""
    p = make_problem(segments=3, joints=2)
    x = 0.05 + link_radius + margin + gap
    scene = {"margin": margin, "self_collision": False}
    scene["obstacles"] = [{"kind": "sphere", "center": [x, 0.0, 0.35], "radius": 0.05}]
    data = _data(p)
    data["arm"]["link_radius"] = link_radius
    data["start"]["active_deg"] = start
    return eqplan.problem.problem_from_dict({**data, "scene": scene}, name="beside")


def _data(p) -> dict:
    """The tables of the conftest's 3x2 problem (start straight)."""
    return {
        "arm": {"segments": 3, "joints_per_segment": 2, "link_length": 0.1, "joint_limit_deg": 15.0},
        "start": {"active_deg": "straight"},
        "task": {
            "kind": "waypoints",
            "points": p.targets.positions.tolist(),
            "direction": [0.3, 0.1, 1.0],
            "node_time": 0.1,
        },
    }


def test_clearance_is_a_local_row_built_from_the_options():
    p = _beside(0.5)
    (c,) = [c for c in node_constraints(p, QPOptions()) if c.name == "clearance"]
    assert c.kind is Kind.ROW and c.local and c.status == "collision" and c.unit == "m"
    assert "clearance" not in [c.name for c in node_constraints(p, QPOptions(scene=False))]
    # its rows are chosen per solve: not part of a built program's key
    assert cache_key(node_constraints(p, QPOptions())) == cache_key(node_constraints(p, QPOptions(scene=False)))
    with pytest.raises(eqplan.InputError, match="pairs near contact"):
        c.symbolic(ca.SX.sym("q", c.dof))


def test_clearance_inactive_far_away_active_near_contact():
    """Beyond ``margin + INFLUENCE`` no row; within it the row of the pair is the velocity damper
    ``-g . dq <= DAMPER (c - margin)``, ``g`` against central differences of the exact clearance."""
    from eqplan.constraints.clearance import DAMPER, INFLUENCE

    q = np.zeros(6)
    far = node_constraints(_beside(INFLUENCE + 0.01), QPOptions())[-1]
    G, h = far.rows(q)
    assert G.shape == (0, 6) and h.shape == (0,) and far.admits(q)
    near = node_constraints(_beside(0.03), QPOptions())[-1]
    G, h = near.rows(q)
    i = int(np.argmin(h))
    c0 = near.nearest(q).clearance
    # the straight arm is 0.05 + 0.01 + 0.01 + 0.03 m from the sphere's centre, less its radius and the
    # link's: 0.04 m clear, 0.03 m above the margin (round-off of the closed-form body: 1e-13 m)
    assert c0 == pytest.approx(0.04, abs=1e-12)
    assert h[i] == pytest.approx(DAMPER * (c0 - 0.01), abs=1e-15)
    rng = np.random.default_rng(11)
    q = rng.uniform(-0.05, 0.05, 6)  # a generic pose: one nearest pair, a smooth clearance
    G, h = near.rows(q, damper=1.0)
    i = int(np.argmin(h))
    fd = np.array(
        [(near.nearest(q + e).clearance - near.nearest(q - e).clearance) / (2 * FD_STEP) for e in FD_STEP * np.eye(6)]
    )
    np.testing.assert_allclose(-G[i], fd, rtol=0, atol=FD_TOL)


def test_clearance_violation_is_the_shortfall_on_the_chain():
    """A sphere 0.004 m inside the margin of the straight arm: the violation is 0.004 m (the chain's joint
    centres equal the closed form's to 1e-13 m), the exact check refuses the pose, and a plan of it that a
    planner calls ok is a ``collision`` naming the constraint."""
    p = _beside(-0.004, start=[[-10.0, 0.0]] * 3)  # the start bent away from the sphere
    c = node_constraints(p, QPOptions())[-1]
    straight = np.zeros((1, 3, 2))
    assert c.violation(straight, np.zeros(6)) == pytest.approx([0.004], abs=1e-12)
    assert not c.admits(np.zeros(6))
    assert c.violation(np.radians(np.tile([[-10.0, 0.0]], (1, 3, 1))), np.zeros(6)) == pytest.approx([0.0])


def test_many_configurations_linearised_at_once_are_each_linearised_alone():
    """The clearance of 60 configurations of the clutter arc's arm (spheres and self pairs) linearised in
    one broad phase and one kernel call per kind: bit for bit each configuration's own rows, in the same
    order; inside :meth:`ClearanceLimit.batch` its rows and exact checks are those rows too."""
    from eqplan.constraints.clearance import INFLUENCE, ClearanceLimit

    p = eqplan.load_problem("problems/clutter_arc.toml")
    clear = ClearanceLimit(p)
    qs = eqplan.solve(p, "qp", motion=False, scene=False).active.reshape(-1, p.arm.dof)[::5]
    qs = np.vstack([qs, qs[:20] + np.random.default_rng(3).normal(0.0, 0.05, (20, p.arm.dof))])
    within = clear.margin + INFLUENCE
    many = clear.body.linearise_many(qs, within)
    assert sum(len(c) for c, _ in many) > 100 and any(len(c) == 0 for c, _ in many)  # rows, and bodies with none
    for q, (c, g) in zip(qs, many, strict=True):
        c1, g1 = clear.body.linearise(q, within)
        np.testing.assert_array_equal(c, c1)
        np.testing.assert_array_equal(g, g1)
    alone = [(clear.rows(q), clear.free(q)) for q in qs]
    with clear.batch(qs):
        checks = clear.checks
        batched = [(clear.rows(q), clear.free(q)) for q in qs]
        assert clear.checks == checks  # nothing computed again
    for ((ga, ha), fa), ((gb, hb), fb) in zip(alone, batched, strict=True):
        np.testing.assert_array_equal(ga, gb)
        np.testing.assert_array_equal(ha, hb)
        assert fa == fb
    assert any(f for _, f in batched) and not all(f for _, f in batched)  # the blind plan: free and colliding


def test_a_planner_that_ignores_the_scene_is_a_collision(monkeypatch):
    """``solve`` checks the clearance of the options whatever the planner says: the blind plan handed back
    as the planner's is ``collision``, the message naming the clearance."""
    p = eqplan.load_problem("problems/clutter_arc.toml")
    blind = eqplan.solve(p, "qp", motion=False, scene=False)
    assert blind.status is eqplan.Status.COLLISION  # the verification's own clearance, as before
    spec = PLANNERS["qp"]
    monkeypatch.setitem(PLANNERS, "qp", replace(spec, plan=lambda problem, opts: blind.plan))
    traj = eqplan.solve(p, "qp", motion=False)
    assert traj.status is eqplan.Status.COLLISION
    assert "outside the clearance limit" in traj.plan.message
    assert traj.summary["constraint_violations"]["clearance"]["max"] == pytest.approx(
        p.scene.margin - traj.measured.clearance_m.min(), abs=1e-12
    )


def _held(cap_factor: float):
    """A 3x3 arm with masses and cables bent by 8 deg per angle, and ``max_tension`` at ``cap_factor``
    times what its least-norm distribution needs (no cap); and that need [N]."""
    from eqplan.statics import statics_model

    data = {
        "arm": {"segments": 3, "joints_per_segment": 3, "link_length": 0.1, "joint_limit_deg": 15.0},
        "task": {"kind": "waypoints", "points": [[0.05, 0.02, 0.85]], "direction": [0.3, 0.1, 1.0], "node_time": 1.0},
        "cables": {"per_segment": 3, "radius": 0.012, "disk_offset": 0.008},
    }
    data["arm"].update(link_mass=0.05, payload_mass=0.1)
    q = np.radians(np.full((1, 6), 8.0))
    need = float(statics_model(eqplan.problem.problem_from_dict(data)).distribute(q, upper=np.inf).tensions.max())
    data["cables"]["max_tension"] = cap_factor * need
    return eqplan.problem.problem_from_dict(data), q, need


def test_tension_limit_is_a_row_with_the_tensions_as_its_own_unknowns():
    p, q, need = _held(1.5)
    (c,) = [c for c in node_constraints(p, QPOptions()) if c.name == "tension"]
    assert c.kind is Kind.ROW and c.auxiliary == 9 and not c.local and c.status == "tension_infeasible"
    assert "tension" not in [c.name for c in node_constraints(p, QPOptions(tensions=False))]
    # the program's structure (layout, masses) is in the key, the bound is not: one program for both caps
    assert cache_key(node_constraints(p, QPOptions())) == cache_key(node_constraints(_held(3.0)[0], QPOptions()))
    assert cache_key(node_constraints(p, QPOptions())) != cache_key(node_constraints(p, QPOptions(tensions=False)))
    lo, hi = c.tension_bounds()
    assert (lo == 0.0).all() and hi == pytest.approx(np.full(9, 1.5 * need * (1 - c.margin)), rel=1e-15)
    with pytest.raises(eqplan.InputError, match="hold with its tensions"):
        c.symbolic(ca.SX.sym("q", c.dof))


@pytest.mark.parametrize("factor", [1.5, 0.8])
def test_tension_violation_is_the_excess_over_max_tension(factor):
    """Held within the cap: 0 and admitted; under a cap of 0.8 of the need: the excess, ``0.2 need``
    (the least-norm distribution is the same with and without the cap where it is within it; to
    round-off, 1e-9 N), and refused."""
    p, q, need = _held(factor)
    c = [c for c in node_constraints(p, QPOptions()) if c.name == "tension"][0]
    v = c.violation(q.reshape(1, 3, 2), np.zeros(6))
    assert v == pytest.approx([max(0.0, (1 - factor) * need)], abs=1e-9)
    assert c.admits(q.ravel()) is (factor > 1)


def test_the_readmes_example_constraint_is_held_by_both_planners(monkeypatch, tmp_path):
    """The README's example module, as written there, loaded as a module of the package: the paper arc's
    middle joint centre (the arc at 21 nodes: a smaller NLP to build), down to 0.95 m unconstrained,
    stays at 1 m or above at every node of both planners' plans on the chain (to 1e-12 m: the chain's
    joint centres equal the closed form's to 1e-13 m), the plans stay exact, and the summary reports it."""
    import importlib.util

    from .conftest import ROOT

    arc = tmp_path / "arc21.toml"
    arc.write_text((ROOT / "problems" / "paper_arc.toml").read_text().replace("nodes = 101", "nodes = 21"))
    paper = eqplan.load_problem(arc)
    assert paper.targets.nodes == 21

    text = (ROOT / "README.md").read_text()
    start = text.index("  # eqplan/constraints/middle_height.py")
    code = "\n".join(line[2:] for line in text[start : text.index("  ```", start)].splitlines())
    path = tmp_path / "middle_height.py"
    path.write_text(code + "\n")
    mid = paper.arm.segments * paper.arm.joints_per_segment // 2
    free = paper.arm.chain_centres(eqplan.solve(paper, "qp", motion=False).active)[:, mid, 2]
    assert free.min() < 0.96  # active: the unconstrained plan goes below it
    monkeypatch.setattr("eqplan.constraints.BUILDERS", list(BUILDERS))
    spec = importlib.util.spec_from_file_location("eqplan.constraints.middle_height", path)
    spec.loader.exec_module(importlib.util.module_from_spec(spec))  # its @builder registers it
    for planner in ("qp", "nlp"):
        traj = eqplan.solve(paper, planner, motion=False)
        assert traj.status is eqplan.Status.OK, traj.plan.message
        assert paper.arm.chain_centres(traj.active)[:, mid, 2].min() >= 1.0 - 1e-12
        assert traj.summary["constraint_violations"]["middle height"]["max"] <= 1e-12
        assert traj.measured.pos_err_m.max() <= 1e-12


def test_nlp_counts_building_its_program_while_planning_as_set_up(monkeypatch):
    """A program that nlp builds when planning first needs it (one its set-up did not build: here none
    is built before planning), kept for the process, is set-up: ``setup_time_s``, not
    ``solve_time_s``.  The build is made 0.5 s longer here, so the split shows whatever the machine."""
    import dataclasses
    import time

    import eqplan.planners as planners
    import eqplan.planners.nlp as nlp

    far = _beside(0.5)  # a sphere far from the arm: no pair near contact
    tip = far.arm.fk_chain(np.radians(np.full((3, 2), 5.0)))  # a target the arm reaches
    data = _data(far)
    data["task"].update(points=[tip[:3, 3].tolist()], direction=tip[:3, 2].tolist())
    data["arm"]["link_radius"] = far.scene.link_radius
    scene = {"margin": far.scene.margin, "self_collision": False, "obstacles": [{"kind": "sphere"}]}
    scene["obstacles"][0].update(center=list(far.scene.obstacles[0].center), radius=0.05)
    p = eqplan.problem.problem_from_dict({**data, "scene": scene}, name="far")
    make = nlp._make

    def slow_make(*args, **kwargs):
        time.sleep(0.5)
        return make(*args, **kwargs)

    monkeypatch.setattr(nlp, "_solvers", {})  # this process has built no program yet
    monkeypatch.setattr(nlp, "_make", slow_make)
    monkeypatch.setitem(planners.PLANNERS, "nlp", dataclasses.replace(planners.PLANNERS["nlp"], prepare=None))
    t0 = time.perf_counter()
    traj = eqplan.solve(p, "nlp", motion=False)
    wall = time.perf_counter() - t0
    assert traj.status is eqplan.Status.OK, traj.plan.message
    s = traj.summary
    assert s["setup_time_s"] >= 0.5 and s["solve_time_s"] < wall - 0.5
    assert "program_build_s" not in s
