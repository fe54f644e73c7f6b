"""The compiled TOPP-RA passes (eqplan/motion/topp.c) against toppra itself, and the exact curve helpers
the fastest timing uses.

The C code ports toppra's loops and its Seidel LP step for step, and builds the stage rows of toppra's
joint velocity and acceleration constraints as toppra does, so the profile must be toppra's *to the bit*
on any path, grid and limits: the comparisons below are exact equalities, not tolerances.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest
import toppra.algorithm as algo
import toppra.constraint as constraint

from eqplan.motion import topp
from eqplan.motion.path import HermiteCurve, HermitePath, SplineCurve


def _toppra(constraints, path, grid):
    solver = algo.TOPPRA(constraints, path, gridpoints=grid, solver_wrapper="seidel")
    solver.compute_parameterization(0.0, 0.0)
    return solver.problem_data


def _case(rng, dof, pieces, smooth, symmetric):
    """A random path through ``pieces + 1`` waypoints, an uneven grid on it and random limits (some
    coordinates, like the cables', with limits 1e9)."""
    w = np.cumsum(rng.normal(scale=0.2, size=(pieces + 1, dof)), axis=0)
    path = HermitePath(w, smooth=smooth)
    end = path.curve.x[-1]
    grid = np.concatenate([[0.0], np.sort(rng.uniform(0.0, end, rng.integers(50, 400))), [end]])
    grid = np.unique(grid)
    v = rng.uniform(0.2, 2.0, dof)
    a = rng.uniform(0.5, 5.0, dof)
    v[rng.random(dof) < 0.2] = 1e9
    vel = np.column_stack([-v, v]) if symmetric else np.column_stack([-v * rng.uniform(0.5, 1.5, dof), v])
    acc = np.column_stack([-a, a]) if symmetric else np.column_stack([-a * rng.uniform(0.5, 1.5, dof), a])
    return [constraint.JointVelocityConstraint(vel), constraint.JointAccelerationConstraint(acc)], path, grid


@pytest.mark.parametrize("seed", range(6))
def test_the_compiled_passes_give_toppras_profile_to_the_bit(seed):
    rng = np.random.default_rng(seed)
    for dof, pieces, smooth, symmetric in [(3, 1, False, True), (10, 6, True, True), (14, 12, False, False)]:
        constraints, path, grid = _case(rng, dof, pieces, smooth, symmetric)
        data = _toppra(constraints, path, grid)
        assert data.return_code == algo.ParameterizationReturnCode.Ok
        np.testing.assert_array_equal(topp.parametrise(constraints, path, grid), data.sd_vec)
        # and the eqplan entry point without the C passes is toppra itself
        np.testing.assert_array_equal(topp.parametrise(constraints, path, grid, compiled=False), data.sd_vec)


def test_the_limits_as_arrays_give_toppras_profile_to_the_bit():
    """JointLimits (what the timing passes, so that toppra need not be imported) gives the profile of
    toppra's two constraint objects built from the same arrays, compiled and through toppra's loops."""
    rng = np.random.default_rng(21)
    for dof, pieces, smooth, symmetric in [(4, 3, False, False), (12, 8, True, True)]:
        constraints, path, grid = _case(rng, dof, pieces, smooth, symmetric)
        limits = topp.JointLimits(constraints[0].vlim, constraints[1].alim)
        expected = _toppra(constraints, path, grid).sd_vec
        np.testing.assert_array_equal(topp.parametrise(limits, path, grid), expected)
        np.testing.assert_array_equal(topp.parametrise(limits, path, grid, compiled=False), expected)


def test_planning_and_timing_import_neither_toppra_nor_matplotlib_nor_scipy():
    """toppra's package imports matplotlib.pyplot and scipy.interpolate (seconds of a process's start), and
    qpsolvers and scipy.linalg cost 0.3-0.6 s more; a free-space plan (DAQP, called directly) and its task
    and fastest timings need none of them while the compiled passes are there (three waypoints: the
    fastest timing's task part is two pieces, which TOPP-RA times, not one straight line)."""
    import os
    import subprocess
    import sys

    code = (
        "import math, sys, numpy as np, eqplan\n"
        "from eqplan.problem import problem_from_dict\n"
        "arm = {'segments': 2, 'joints_per_segment': 3, 'link_length': 0.1, 'joint_limit_deg': 20.0}\n"
        "frames = eqplan.Arm(2, 3, (0.1, 0.1), math.radians(20)).fk_chain(np.radians(\n"
        "    [[[5, -3], [4, 6]], [[8, 2], [-3, 7]], [[2, 9], [-6, 1]]]))\n"
        "task = {'kind': 'waypoints', 'points': frames[:, :3, 3].tolist(),\n"
        "        'directions': frames[:, :3, 2].tolist(), 'node_time': 2.0}\n"
        "traj = eqplan.solve(problem_from_dict({'arm': arm, 'task': task}), 'qp')\n"
        "assert traj.summary['status'] == 'ok', traj.summary['status']\n"
        "eqplan.retime(traj, timing='fastest')\n"
        "print(sorted(m for m in ('toppra', 'matplotlib', 'scipy', 'qpsolvers') if m in sys.modules))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "EQPLAN_NO_JIT"}  # the compiled passes, as by default
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", out.stdout


def test_no_parametrisation_is_toppras_failure():
    """An acceleration that must stay positive cannot bring the path to rest: toppra reports the path
    uncontrollable, and so do the C passes, with toppra's code."""
    rng = np.random.default_rng(11)
    constraints, path, grid = _case(rng, 4, 3, True, True)
    constraints[1] = constraint.JointAccelerationConstraint(np.column_stack([np.full(4, 0.5), np.full(4, 2.0)]))
    code = _toppra(constraints, path, grid).return_code
    assert code != algo.ParameterizationReturnCode.Ok
    with pytest.raises(topp.ToppError) as err:
        topp.parametrise(constraints, path, grid)
    assert err.value.code == code


def test_a_failed_build_leaves_toppra_timing(monkeypatch, caplog):
    """Without the compiled passes (a failing compiler, logged once; or EQPLAN_NO_JIT) toppra's own loops
    give the same profile."""
    from eqplan.errors import CompileError

    def broken(*args, **kwargs):
        raise CompileError("gcc failed (1): planted")

    rng = np.random.default_rng(5)
    constraints, path, grid = _case(rng, 5, 4, True, True)
    expected = _toppra(constraints, path, grid).sd_vec
    topp._library.cache_clear()
    monkeypatch.setattr(topp, "compile_library", broken)
    try:
        with caplog.at_level(logging.WARNING, logger="eqplan.motion.topp"):
            np.testing.assert_array_equal(topp.parametrise(constraints, path, grid), expected)
        assert "planted" in caplog.text and topp.sample_rates([0.0], 1.0, [0, 1], [0, 1], [0, 0], [0], None) is None
        topp._library.cache_clear()
        monkeypatch.setenv("EQPLAN_NO_JIT", "1")
        assert topp._library() is None
    finally:
        topp._library.cache_clear()


@pytest.mark.parametrize("smooth", [False, True])
def test_the_compiled_samples_are_those_of_the_numpy_motion(smooth):
    """eq_rates (the rates per sample, and the samples q, q', q'') against the same profile sampled in
    numpy (the curve's own evaluation): the two evaluate the cubic in different but exact forms, so they
    agree to round-off, 1e-12 of the largest value."""
    rng = np.random.default_rng(8)
    constraints, path, grid = _case(rng, 6, 5, smooth, True)
    sd = topp.parametrise(constraints, path, grid)
    ds = np.diff(grid)
    ts = np.concatenate([[0.0], np.cumsum(2 * ds / (sd[:-1] + sd[1:]))])
    us = (sd[1:] ** 2 - sd[:-1] ** 2) / (2 * ds)
    t = np.sort(rng.uniform(-0.1, ts[-1] + 0.1, 5000))  # some outside [0, duration]: clipped
    tc = np.clip(t, 0.0, ts[-1])
    i = np.clip(np.searchsorted(ts, tc, side="right") - 1, 0, len(ds) - 1)
    tau = tc - ts[i]
    s = np.minimum(grid[i] + sd[i] * tau + 0.5 * us[i] * tau**2, grid[-1])
    v = (sd[i] + us[i] * tau)[:, None]
    d1, d2 = path.curve(s, 1), path.curve(s, 2)
    dq, ddq = d1 * v, d2 * v**2 + d1 * us[i][:, None]
    expected = np.column_stack([np.abs(dq).max(axis=1), np.abs(ddq).max(axis=1)])
    got = topp.sample_rates(t, ts[-1], ts, grid, sd, us, path.curve)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12 * expected.max())
    samples = topp.sample_profile(t, ts[-1], ts, grid, sd, us, path.curve)
    for value, ref in zip(samples, (path.curve(s), dq, ddq), strict=True):
        np.testing.assert_allclose(value, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    # the times in any order (the interval search only starts from the last sample's interval)
    order = rng.permutation(len(t))
    np.testing.assert_array_equal(topp.sample_rates(t[order], ts[-1], ts, grid, sd, us, path.curve), got[order])


def test_the_hermite_curve_as_a_piecewise_polynomial():
    """HermiteCurve.ppoly evaluated by scipy's PPoly gives the curve and its two derivatives (1e-12 of the
    values' scale: a change of basis, round-off only)."""
    from scipy.interpolate import PPoly

    rng = np.random.default_rng(2)
    x = np.cumsum(rng.uniform(0.05, 1.0, 9)) - 0.05
    curve = HermiteCurve(x, rng.normal(size=(9, 4)), ends="secant")
    knots, coef = curve.ppoly()
    poly = PPoly(coef, knots)
    s = np.linspace(x[0], x[-1], 2001)
    for order in (0, 1, 2):
        ref = curve(s, order)
        np.testing.assert_allclose(poly(s, order), ref, rtol=0, atol=1e-12 * np.abs(ref).max())


@pytest.mark.parametrize("nodes", [2, 3, 4, 13])
def test_the_hermite_rates_are_the_curves_extremes_and_their_gradient_its_differences(nodes):
    """hermite_rates on random walks (turning points included, where a slope is 0): the values' largest
    magnitudes are derivative_bounds (two evaluations of the same cubics: 1e-12 of the scale); the
    gradient matches central differences of the values at 1e-7 (truncation ~1e-14 times the third
    derivatives, round-off ~1e-16 |v| / 1e-7 ~ 1e-7 for values up to ~100: 1e-6 of the largest entry;
    measured 4e-10), the vertices' positions moving with ``y`` (stationary: their motion changes the
    rates to second order only)."""
    from eqplan.motion.path import hermite_rates

    rng = np.random.default_rng(nodes)
    h = 0.3
    for _ in range(5):
        y = np.cumsum(rng.normal(size=(nodes, 3)), axis=0) * 0.1
        values, gradient, order = hermite_rates(y, h)
        curve = HermiteCurve(np.arange(nodes) * h, y)
        vel, acc = curve.derivative_bounds()
        scale = max(vel.max(), acc.max())
        assert np.abs(values[order == 1]).max(initial=0.0) == pytest.approx(vel.max(), abs=1e-12 * scale)
        assert np.abs(values[order == 2]).max() == pytest.approx(acc.max(), abs=1e-12 * scale)
        assert set(order) <= {1, 2} and gradient.shape == (len(values), y.size)
        numeric = np.zeros(gradient.shape)
        for k in range(y.size):
            moved = []
            for e in (1e-7, -1e-7):
                yk = y.reshape(-1).copy()
                yk[k] += e
                v, _, o = hermite_rates(yk.reshape(y.shape), h)
                assert np.array_equal(o, order)  # the same extremes (no slope or vertex appears or goes)
                moved.append(v)
            numeric[:, k] = (moved[0] - moved[1]) / 2e-7
        dense = gradient.toarray()
        np.testing.assert_allclose(dense, numeric, rtol=0, atol=1e-6 * np.abs(dense).max())


@pytest.mark.parametrize("knots", [2, 3, 4, 5, 10, 101])
def test_the_compiled_spline_is_scipys(knots):
    """spline.c's not-a-knot spline against scipy's CubicSpline on random knots and values: values and
    the first three derivatives, inside the knots and extrapolated 0.1 beyond, agree to 1e-11 of their
    scale (two eliminations of the same tridiagonal system, round-off only; extrapolating a 3-point
    parabola amplifies it most); the numpy fallback is scipy itself."""
    from scipy.interpolate import CubicSpline

    rng = np.random.default_rng(knots)
    for _ in range(10):
        x = np.cumsum(rng.uniform(0.01, 1.0, knots))
        y = rng.normal(size=(knots, 4))
        ours, ref = SplineCurve(x, y), CubicSpline(x, y)
        assert ours._lib is not None  # the compiled spline is what is tested
        s = np.linspace(x[0] - 0.1, x[-1] + 0.1, 777)
        for order in range(4):
            expected = ref(s, order)
            np.testing.assert_allclose(ours(s, order), expected, rtol=0, atol=1e-11 * max(1.0, np.abs(expected).max()))
        np.testing.assert_array_equal(SplineCurve(x, y, compiled=False)(s), ref(s))


def test_the_splines_largest_magnitude_is_exact():
    """The exact largest |y| of a spline is at least every sample's, and exceeds the densest sampling by
    no more than Taylor's bound max|y''| dt^2 / 8 (the sampled point nearest the maximum is dt / 2 from
    it, where y' = 0), plus round-off."""
    rng = np.random.default_rng(6)
    # 3 knots: a parabola, whose round-off cubic term made the textbook root formula cancel (it missed
    # the extreme by up to 30 %); both the compiled and the numpy box check
    for knots, compiled in [(12, True), (12, False), (3, True), (3, False)] * 5:
        x = np.cumsum(rng.uniform(0.1, 1.0, knots)) - 0.1
        spline = SplineCurve(x, rng.normal(size=(knots, 3)), compiled=compiled)
        s = np.linspace(x[0], x[-1], 400_001)
        sampled = np.abs(spline(s)).max()
        bound = np.abs(spline(s, 2)).max() * (s[1] - s[0]) ** 2 / 8
        exact = spline.largest_magnitude()
        assert sampled - 1e-14 <= exact <= sampled + bound + 1e-14
