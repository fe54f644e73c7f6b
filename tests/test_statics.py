"""Statics (ARM.md section 10): the gravity load, the tension distribution, and plans the cables can hold.

References, independent of :mod:`eqplan.statics`:

* the potential from the 2Nn-axis chain's joint centres (:func:`eqplan.scene.chain_joint_centres`,
  link midpoints, in numpy), its gradient by central differences (step 1e-5 rad: error
  ~h^2 |V'''| ~ 1e-10 J/rad, bound 1e-7 of the load's size);
* the cable Jacobian by central differences of the plain loop over the joints of ``test_cables``;
* optimality of a distribution by its KKT conditions (equilibrium, bounds, and
  ``t = clip(A^T lambda)`` with ``lambda`` fitted on the free cables), and its sum of squares
  against OSQP's (an operator-splitting solver, asked for 1e-12) at 1e-5 relative (the issue's bound).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import eqplan
from eqplan.cli import main
from eqplan.kinematics.cables import Cables
from eqplan.problem import ProblemError, problem_from_dict
from eqplan.results import read_trajectory_csv, write_results
from eqplan.scene import chain_joint_centres
from eqplan.statics import Masses, StaticsModel, distribute, statics_model

from .conftest import random_active
from .test_cables import reference as cable_reference

ARM = {"segments": 3, "joints_per_segment": 3, "link_length": 0.1, "joint_limit_deg": 15.0}


def _problem(masses=None, cables=None, task=None, arm=ARM):
    rng = np.random.default_rng(5)
    data = {"arm": dict(arm, **(masses or {"link_mass": 0.05, "payload_mass": 0.1}))}
    base = problem_from_dict(
        {
            "arm": dict(arm),
            "task": {"kind": "waypoints", "points": [[0, 0, 0.8]], "direction": [0, 0, 1.0], "node_time": 0.1},
        }
    )
    if task is None:  # five targets on the tip path of a bending motion: feasible by construction
        q0, q1 = random_active(rng, base.arm, 2, limit=math.radians(12))
        qs = np.array([q0 + s * (q1 - q0) for s in np.linspace(0.0, 1.0, 5)])
        frames = base.arm.fk_chain(qs)
        task = {
            "kind": "waypoints",
            "points": frames[:, :3, 3].tolist(),
            "directions": frames[:, :3, 2].tolist(),
            "node_time": 2.0,  # s: slow enough for the default rate limits
        }
    data["task"] = task
    data["cables"] = cables or {"per_segment": 3, "radius": 0.012, "disk_offset": 0.008, "routing": "segment"}
    return problem_from_dict(data, name="statics_test")


def _potential(problem, q) -> float:
    """V(q) [J] from the chain's joint centres (ARM.md section 10), numpy only."""
    arm, m = problem.arm, problem.masses
    c = chain_joint_centres(arm, np.asarray(q).reshape(arm.segments, 2))
    up = -np.asarray(m.gravity)
    per_link = np.repeat(m.link, arm.joints_per_segment)
    return float(sum(mk * up @ (0.5 * (c[k] + c[k + 1])) for k, mk in enumerate(per_link)) + m.payload * up @ c[-1])


@pytest.mark.parametrize("routing", ["segment", "active"])
def test_loads_against_the_chain_and_differences(routing):
    problem = _problem(
        masses={"link_mass": [0.05, 0.03, 0.02], "payload_mass": 0.2, "gravity": [1.0, -2.0, -9.0]},
        cables={"per_segment": 4, "radius": 0.01, "disk_offset": 0.006, "routing": routing},
    )
    model = statics_model(problem)
    rng = np.random.default_rng(1)
    q = random_active(rng, problem.arm, 6).reshape(6, -1)
    a, b = model.loads(q)
    h = 1e-5
    for k in range(len(q)):
        grad = np.zeros(problem.arm.dof)
        jac = np.zeros((problem.arm.dof, model.count))
        for i in range(problem.arm.dof):
            e = np.zeros(problem.arm.dof)
            e[i] = h
            grad[i] = (_potential(problem, q[k] + e) - _potential(problem, q[k] - e)) / (2 * h)
            up = cable_reference(problem.arm, problem.cables, (q[k] + e).reshape(-1, 2))
            down = cable_reference(problem.arm, problem.cables, (q[k] - e).reshape(-1, 2))
            jac[i] = (up - down) / (2 * h)
        np.testing.assert_allclose(b[k], -grad, rtol=0, atol=1e-7 * np.abs(grad).max())
        np.testing.assert_allclose(a[k], jac, rtol=0, atol=1e-9)  # m/rad: as test_cables' bound


def _kkt(a, b, t, lo, hi, tol=1e-6):
    """Assert that ``t`` solves ``min |t|^2, a t = b, lo <= t <= hi`` (KKT, relative ``tol``)."""
    scale = np.abs(b).max() + np.abs(a).max() * np.abs(t).max()
    assert np.abs(a @ t - b).max() <= 1e-9 * scale
    assert t.min() >= lo and t.max() <= hi
    band = tol * max(np.abs(t).max(), 1.0)
    free = (t > lo + band) & (t < hi - band)
    lam = np.linalg.lstsq(a[:, free].T, t[free], rcond=None)[0] if free.any() else np.zeros(len(b))
    if not free.any():  # every cable at a bound: lambda from the equilibrium's least squares alone
        return
    z = a.T @ lam
    np.testing.assert_allclose(z[free], t[free], rtol=0, atol=band)
    assert np.all(z[t <= lo + band] <= lo + band)  # at the lower bound: it would want less
    assert np.all(z[t >= hi - band] >= hi - band)


def _reference_qp(a, b, lo, hi):
    """The same QP by OSQP (an operator-splitting solver, independent of eqplan's active sets and of
    DAQP), scaled to unit size first (the active routing's tensions reach tens of kN): its answer, or
    None when it finds the QP infeasible."""
    import warnings

    import qpsolvers
    from scipy import sparse

    m = a.shape[1]
    unit = max(np.abs(b).max() / max(np.abs(a).max(), 1e-300), lo, 1e-9)  # [N]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        x = qpsolvers.solve_qp(
            sparse.csc_matrix(np.eye(m)),
            np.zeros(m),
            A=sparse.csc_matrix(a),
            b=b / unit,
            lb=np.full(m, lo / unit),
            ub=np.full(m, min(hi / unit, 1e9)),
            solver="osqp",
            eps_abs=1e-12,
            eps_rel=1e-12,
            max_iter=400000,
            polishing=True,
        )
    return None if x is None else x * unit


@pytest.mark.parametrize("routing", ["segment", "active"])
def test_distributions_are_the_optimum(routing):
    problem = _problem(cables={"per_segment": 3, "radius": 0.012, "disk_offset": 0.008, "routing": routing})
    model = statics_model(problem)
    rng = np.random.default_rng(2)
    q = random_active(rng, problem.arm, 40).reshape(40, -1)
    a, b = model.loads(q)
    for lo in (0.0, 2.0):
        d = distribute(a, b, lo, np.inf)
        assert d.feasible.sum() >= 30  # most bent configurations of a light arm can be held
        for k in np.flatnonzero(d.feasible):
            _kkt(a[k], b[k], d.tensions[k], lo, np.inf)
            ref = _reference_qp(a[k], b[k], lo, np.inf)
            # OSQP, a first-order method, gives up on some rows of the active routing, whose
            # Jacobians span four orders of magnitude; there the KKT check above is the certificate
            assert ref is not None or routing == "active"
            if ref is not None:
                assert d.tensions[k] @ d.tensions[k] == pytest.approx(ref @ ref, rel=1e-5)


def test_a_cap_that_binds_and_rows_to_daqp():
    """Under a cap near what the rows need, some are infeasible (DAQP decides) and the rest optimal."""
    problem = _problem()
    model = statics_model(problem)
    rng = np.random.default_rng(3)
    q = random_active(rng, problem.arm, 60).reshape(60, -1)
    a, b = model.loads(q)
    free = distribute(a, b, 0.0, np.inf)
    cap = float(np.median(free.tensions.max(1)))
    d = distribute(a, b, 0.0, cap)
    need = free.tensions.max(1)
    assert 0 < d.feasible.sum() < len(q)
    for k in range(len(q)):
        if d.feasible[k]:
            _kkt(a[k], b[k], d.tensions[k], 0.0, cap)
        else:  # infeasible: the least tensions without a cap break it, and OSQP finds nothing within it
            assert need[k] > cap * (1 - 1e-9)
            x = _reference_qp(a[k], b[k], 0.0, cap)
            assert x is None or np.abs(a[k] @ x - b[k]).max() > 1e-6 * np.abs(b[k]).max() or x.max() > cap * 1.000001


def test_straight_arm_needs_only_the_pretension():
    """Straight up, gravity has no moment and symmetric cables balance: every cable at min_tension."""
    problem = _problem(cables={"per_segment": 3, "radius": 0.012, "disk_offset": 0.008, "min_tension": 3.0})
    d = statics_model(problem).distribute(np.zeros((1, problem.arm.dof)))
    np.testing.assert_allclose(d.tensions, 3.0, rtol=0, atol=1e-9)
    assert d.feasible.all()


def test_result_files_carry_the_tensions(tmp_path):
    problem = _problem()
    traj = eqplan.solve(problem, "qp")
    files = write_results(traj, tmp_path)
    tr, mo = read_trajectory_csv(files["trajectory.csv"]), read_trajectory_csv(tmp_path / "motion.csv")
    names = problem.cables.names(problem.arm.segments)
    tension = [n.replace("cable_", "tension_") for n in names]
    for cols in (tr, mo):
        header = list(cols)
        assert header[-len(tension) :] == tension  # after the cable columns
        assert header.index(names[-1]) < header.index(tension[0])
    model = statics_model(problem)
    for cols, q in (
        (tr, traj.active.reshape(len(traj.active), -1)),
        (mo, traj.motion.active.reshape(len(mo["t"]), -1)),
    ):
        t = np.column_stack([cols[n] for n in tension])
        a, b = model.loads(q)
        for k in range(0, len(q), max(1, len(q) // 25)):
            _kkt(a[k], b[k], t[k], 0.0, np.inf)
    s = traj.summary
    assert s["max_tension_N"] == pytest.approx(max(np.max(traj.measured.tensions), np.max(traj.motion.tensions)))
    assert s["tension_infeasible_at"] is None and traj.status.value == "ok"


def _blind_need(problem) -> float:
    blind = eqplan.solve(problem, "qp", tensions=False)
    return blind.summary["max_tension_N"]


@pytest.mark.parametrize("planner", ["qp", "nlp"])
def test_plans_keep_a_cap_that_the_blind_plan_breaks(planner, tmp_path):
    free = _problem()
    cap = 0.9 * _blind_need(free)
    problem = dataclasses.replace(free, cables=dataclasses.replace(free.cables, max_tension=cap))
    traj = eqplan.solve(problem, planner)
    assert traj.status.value in ("ok", "too_fast"), traj.plan.message
    write_results(traj, tmp_path)
    names = [n.replace("cable_", "tension_") for n in problem.cables.names(problem.arm.segments)]
    for f in ("trajectory.csv", "motion.csv"):
        cols = read_trajectory_csv(tmp_path / f)
        t = np.column_stack([cols[n] for n in names])
        assert t.max() <= cap and t.min() >= 0.0, f
    assert traj.measured.pos_err_m.max() <= 1e-12 and traj.measured.dir_err_deg.max() <= 1e-10


@pytest.mark.parametrize("planner", ["qp", "nlp"])
def test_an_arm_no_cable_can_hold(planner, tmp_path, capsys):
    arm = _problem().arm
    tip = arm.fk_chain(np.radians(np.full((arm.segments, 2), 8.0)))  # a target the arm reaches, bent
    point, direction = (", ".join(repr(float(v)) for v in tip[:3, c]) for c in (3, 2))
    path = tmp_path / "weak.toml"
    path.write_text(
        "[arm]\nsegments = 3\njoints_per_segment = 3\nlink_length = 0.1\njoint_limit_deg = 15.0\n"
        "link_mass = 0.05\npayload_mass = 0.1\n"
        f'[task]\nkind = "waypoints"\npoints = [[{point}]]\ndirection = [{direction}]\nnode_time = 1.0\n'
        # the cables of _problem (one compiled statics model for the file), with a cap no cable can keep
        '[cables]\nper_segment = 3\nradius = 0.012\ndisk_offset = 0.008\nrouting = "segment"\nmax_tension = 0.01\n'
    )
    code = main(["solve", str(path), "--planner", planner, "--out", str(tmp_path / "out")])
    out = capsys.readouterr()
    assert code == 1 and out.err == ""
    s = eqplan.results.json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["status"] == "tension_infeasible" and s["tension_infeasible_at"] == "node 0"
    assert "cannot be held at node 0" in out.out


def test_nlps_tension_program_has_casadis_own_derivatives(monkeypatch):
    """``nlp``'s program under a cap (:func:`eqplan.planners.nlp._with_tensions`): its derivatives are
    CasADi's own (:func:`.test_jacobians.assert_program_derivatives`; the tensions' own block is only the
    regularisation, 1e-9 of the objective, so it is compared apart), and ``g``'s last rows are each
    node's equilibrium by the statics model (1e-12 relative)."""
    from eqplan.constraints import named, node_constraints
    from eqplan.planners import nlp

    from .test_jacobians import assert_program_derivatives

    free = _problem()
    problem = dataclasses.replace(free, cables=dataclasses.replace(free.cables, max_tension=60.0))
    opts = nlp.NLPOptions()
    limit = named(node_constraints(problem, opts), "tension")
    monkeypatch.setattr(nlp, "_solvers", {})  # built here, and not kept for later tests
    solver, bounds, _ = nlp._build(problem, opts)
    nodes, dof, m = problem.targets.nodes, problem.arm.dof, limit.count
    g_fun = solver.get_function("nlp_g")
    nx, npar, ng = g_fun.size1_in(0), g_fun.size1_in(1), g_fun.size1_out(0)
    assert nx == nodes * (dof + m) and len(bounds["lbg"]) == ng and len(bounds["lbx"]) == nx
    assert_program_derivatives(solver, nodes * dof, seed=17)
    rng = np.random.default_rng(18)
    angles, tensions = rng.uniform(-0.2, 0.2, (nodes, dof)), rng.uniform(2.0, 50.0, (nodes, m))
    xv = np.concatenate([angles.reshape(-1), tensions.reshape(-1)])
    rows = np.asarray(g_fun(xv, rng.normal(size=npar))).reshape(-1)[ng - nodes * dof :].reshape(nodes, dof)
    for k in range(nodes):
        assert np.abs(rows[k] - limit.model.equilibrium(angles[k], tensions[k])[0]).max() <= 1e-12 * np.abs(rows).max()


def test_fewer_than_three_cables_are_accepted():
    """One cable per segment cannot balance two torques per segment: infeasible where the math says so."""
    problem = _problem(cables={"per_segment": 1, "radius": 0.012, "disk_offset": 0.008})
    traj = eqplan.solve(problem, "qp")
    assert traj.status.value == "tension_infeasible"
    assert not traj.measured.holdable.any()


@pytest.mark.parametrize(
    "arm, cables, key, message",
    [
        ({"link_mass": -0.1}, {}, "[arm] link_mass", "expected a number >= 0"),
        ({"link_mass": [0.1, 0.1]}, {}, "[arm] link_mass", "exactly 3 masses"),
        ({"link_mass": 0.1, "payload_mass": -1}, {}, "[arm] payload_mass", ">= 0"),
        ({"link_mass": 0.1, "gravity": [0, -9.81]}, {}, "[arm] gravity", "a list of 3 numbers"),
        ({"link_mass": 0.1, "gravity": [0, 0, math.nan]}, {}, "[arm] gravity", "finite"),
        ({"link_mass": 0.1, "gravity": "down"}, {}, "[arm] gravity", "a list of 3 numbers"),
        ({"link_mass": 0.1}, {"min_tension": 5.0, "max_tension": 2.0}, "[cables] min_tension", "at most"),
        ({"link_mass": 0.1}, {"max_tension": -2.0}, "[cables] max_tension", "> 0"),
        ({}, {"max_tension": 10.0}, "[cables] max_tension", "an arm with masses"),
        ({"link_mass": 0.1, "max_tension": 10.0}, {}, "arm.max_tension", "belongs in the [cables] table"),
    ],
)
def test_bad_statics_input(arm, cables, key, message):
    data = {
        "arm": dict(ARM, **arm),
        "task": {"kind": "waypoints", "points": [[0.0, 0.0, 0.9]], "direction": [0, 0, 1.0], "node_time": 0.1},
        "cables": dict({"per_segment": 3, "radius": 0.012, "disk_offset": 0.008}, **cables),
    }
    with pytest.raises(ProblemError) as err:
        problem_from_dict(data, path="p.toml")
    assert key in str(err.value) and message in str(err.value), str(err.value)


def test_masses_without_cables_have_no_tensions():
    problem = problem_from_dict(
        {
            "arm": dict(ARM, link_mass=0.1),
            "task": {"kind": "waypoints", "points": [[0, 0, 0.9]], "direction": [0, 0, 1.0], "node_time": 0.1},
        }
    )
    assert problem.masses == Masses((0.1, 0.1, 0.1))
    assert statics_model(problem) is None
    assert "max_tension_N" not in eqplan.solve(problem, "qp").summary


def test_one_compiled_model_whatever_the_bounds():
    problem = _problem()
    other = dataclasses.replace(problem, cables=dataclasses.replace(problem.cables, max_tension=50.0, min_tension=1.0))
    a, b = statics_model(problem), statics_model(other)
    assert a is not b and a._one is b._one and a._many is b._many
    assert isinstance(a, StaticsModel) and isinstance(problem.cables, Cables)


def test_export_ros_carries_the_tensions_as_effort(tmp_path):
    """``export-ros --cables`` of an arm with masses: the cables' ``effort`` is ``motion.csv``'s tensions."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from eqplan.result_folder import ResultFolder, read_motion
    from eqplan.ros import write_mcap

    problem = _problem()  # built in memory: its folder is read back by hand, not from a problem file
    traj = eqplan.solve(problem, "qp")
    write_results(traj, tmp_path / "res")
    motion = read_motion(tmp_path / "res" / "motion.csv", problem.arm.segments)
    folder = ResultFolder(tmp_path / "res", problem, traj.summary, traj.active, {}, motion)
    write_mcap(folder, tmp_path / "a.mcap", cables=True)
    with open(tmp_path / "a.mcap", "rb") as fh:
        msgs = {
            ch.topic: m for _, ch, _, m in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages()
        }
    cols = read_trajectory_csv(tmp_path / "res" / "motion.csv")
    names = [n.replace("cable_", "tension_") for n in problem.cables.names(problem.arm.segments)]
    effort = np.array([p.effort for p in msgs["/eqplan/cable_trajectory"].points])
    np.testing.assert_allclose(effort, np.column_stack([cols[n] for n in names]), rtol=0, atol=1e-12)  # float64 both
