"""TOPP-RA's passes in compiled code (:file:`topp.c`): toppra's own answer without its per-stage Python.

toppra (``toppra.algorithm.TOPPRA`` with its Seidel solver, the one installed here) spends about 25 us of
Python per grid stage around a Cython LP of about 1 us: 55 ms on the 2,000 stages the fastest timing
needs.  :func:`parametrise` runs the controllable sets and the forward pass in C, a port of toppra's
loops and its Seidel LP step for step (the same LPs in the same order, warm starts, constants and
safeguards), with the stage rows of toppra's joint velocity and acceleration constraints built in C from
the path's derivatives at the grid points as toppra builds them.  The profile is toppra's to the bit (the
tests compare the two on random paths and limits).  The call releases the GIL.

The same library holds the C2 spline of the fastest timing (:file:`spline.c`: scipy's not-a-knot
``CubicSpline``, its evaluation and its exact largest magnitude, without scipy's per-call Python):
:func:`spline_coefficients`, :func:`spline_at`, :func:`spline_largest`.

Without a compiler, with ``EQPLAN_NO_JIT`` set, or when the build fails (logged once), toppra itself runs
(and scipy's spline).  toppra is imported only then, or when a caller passes toppra's own constraints:
its package imports ``matplotlib.pyplot`` and ``scipy.interpolate`` (about 1.7 s on this project's VM),
which the compiled passes do not need.
"""

from __future__ import annotations

import ctypes
import functools
import logging
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..kinematics.evaluate import checked_address, compile_library, work_folder

log = logging.getLogger(__name__)

SOURCES = [Path(__file__).with_name("topp.c"), Path(__file__).with_name("spline.c")]
FLAGS = ["-O2"]
#: eq_topp's return codes -> the names of toppra's ``ParameterizationReturnCode``.
_CODES = {1: "FailUncontrollable", 2: "FailUncontrollable", 3: "ErrUnknown"}
_P = ctypes.c_void_p


class ToppError(RuntimeError):
    """No parametrisation: ``code`` is toppra's ``ParameterizationReturnCode``."""

    def __init__(self, code):
        super().__init__(code.value)
        self.code = code


class JointLimits(NamedTuple):
    """toppra's joint velocity and joint acceleration constraints (the latter in its Interpolation
    discretisation) as their arrays: what :func:`parametrise` needs, without importing toppra."""

    vlim: np.ndarray
    """(dof, 2) the lower and upper path-coordinate velocity limits."""
    alim: np.ndarray
    """(dof, 2) the lower and upper acceleration limits."""

    def toppra(self) -> list:
        """The same limits as toppra's two constraint objects (toppra imported here)."""
        import toppra.constraint as constraint

        return [constraint.JointVelocityConstraint(self.vlim), constraint.JointAccelerationConstraint(self.alim)]


@functools.cache
def _library():
    """:file:`topp.c` compiled (once per process, kept in the disk cache), or None (logged)."""
    if os.environ.get("EQPLAN_NO_JIT"):
        return None
    try:
        lib = compile_library("topp", [str(s) for s in SOURCES], FLAGS, ["-lm"], ctypes.CDLL, work_folder())
    except (RuntimeError, OSError) as exc:
        log.warning("the compiled TOPP-RA passes cannot be built, toppra's own loops time the motion: %s", exc)
        return None
    i, d = ctypes.c_int, ctypes.c_double
    lib.eq_topp.restype, lib.eq_topp.argtypes = i, [i, i, _P, _P, _P, _P, _P, d, d, _P, _P, _P, _P, _P]
    lib.eq_rates.restype, lib.eq_rates.argtypes = None, [i, _P, d, i, _P, _P, _P, _P, i, i, _P, _P, _P, _P, _P, _P]
    lib.eq_spline.restype, lib.eq_spline.argtypes = None, [i, i, _P, _P, _P, _P]
    lib.eq_spline_at.restype, lib.eq_spline_at.argtypes = None, [i, _P, i, i, _P, _P, i, _P]
    lib.eq_spline_largest.restype, lib.eq_spline_largest.argtypes = d, [i, i, _P, _P]
    return lib


def library():
    """The compiled library for :func:`spline_coefficients` and the others (they take it as ``lib``), or
    None without a compiler (logged)."""
    return _library()


def spline_coefficients(lib, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The coefficients (4, n - 1, d) of the not-a-knot cubic spline through ``y`` (n, d) at the increasing
    knots ``x`` (n,), n >= 2, the highest power first (scipy's ``CubicSpline(x, y).c``, to round-off)."""
    x, y = np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(y, dtype=float)
    n, dof = y.shape
    coef, work = np.empty((4, n - 1, dof)), np.empty((3 + dof) * n)
    lib.eq_spline(n, dof, *(checked_address(a, np.float64) for a in (x, y, coef, work)))
    return coef


def spline_at(lib, x: np.ndarray, coef: np.ndarray, points: np.ndarray, order: int) -> np.ndarray:
    """The piecewise cubic (knots ``x``, coefficients ``coef`` (4, m, d)) or its derivative of ``order``
    (0 to 3) at ``points`` (k,): (k, d); the end pieces extend beyond the knots."""
    points = np.ascontiguousarray(points, dtype=float)
    m, dof = coef.shape[1], coef.shape[2]
    out = np.empty((len(points), dof))
    lib.eq_spline_at(
        len(points),
        checked_address(points, np.float64),
        m,
        dof,
        checked_address(x, np.float64),
        checked_address(coef, np.float64),
        order,
        checked_address(out, np.float64),
    )
    return out


def spline_largest(lib, x: np.ndarray, coef: np.ndarray) -> float:
    """The exact largest absolute value of the piecewise cubic over its knots and coordinates."""
    return float(
        lib.eq_spline_largest(
            coef.shape[1], coef.shape[2], checked_address(x, np.float64), checked_address(coef, np.float64)
        )
    )


def _limits(constraints):
    """``(vlim, alim)`` (dof, 2) when ``constraints`` are a :class:`JointLimits` or one joint velocity and
    one joint acceleration constraint of toppra's (the latter in its Interpolation discretisation), else
    None."""
    if isinstance(constraints, JointLimits):
        return np.ascontiguousarray(constraints.vlim, dtype=float), np.ascontiguousarray(constraints.alim, dtype=float)
    import toppra.constraint as constraint

    vel = [c for c in constraints if type(c) is constraint.JointVelocityConstraint]
    acc = [c for c in constraints if type(c) is constraint.JointAccelerationConstraint]
    if len(constraints) != 2 or len(vel) != 1 or len(acc) != 1:
        return None
    if acc[0].discretization_type != constraint.DiscretizationType.Interpolation or constraints[0] is not vel[0]:
        return None
    return np.ascontiguousarray(vel[0].vlim, dtype=float), np.ascontiguousarray(acc[0].alim, dtype=float)


def parametrise(constraints, path, grid: np.ndarray, compiled: bool = True, ends=(0.0, 0.0)) -> np.ndarray:
    """The path velocities ``sd`` (N+1,) of TOPP-RA on ``grid`` under ``constraints``, from the path
    velocity ``ends[0]`` at the grid's first point to ``ends[1]`` at its last (from rest to rest by
    default; toppra's ``problem_data.sd_vec``); raises :class:`ToppError` when there is none.

    ``constraints``: a :class:`JointLimits`, or toppra's ``[JointVelocityConstraint,
    JointAccelerationConstraint]``, which the C passes evaluate as toppra does; any other list,
    ``compiled=False``, or no compiled passes: toppra's own loops."""
    grid = np.asarray(grid, dtype=float)
    lib = _library() if compiled else None
    limits = _limits(constraints) if lib is not None else None
    if limits is None:
        import toppra.algorithm as algo

        if isinstance(constraints, JointLimits):
            constraints = constraints.toppra()
        solver = algo.TOPPRA(constraints, path, gridpoints=grid, solver_wrapper="seidel")
        solver.compute_parameterization(float(ends[0]), float(ends[1]))
        data = solver.problem_data
        if data.return_code != algo.ParameterizationReturnCode.Ok or data.sd_vec is None:
            raise ToppError(data.return_code)
        return np.asarray(data.sd_vec, dtype=float)
    vlim, alim = limits
    n, dof = len(grid) - 1, path.dof
    if vlim.shape != (dof, 2) or alim.shape != (dof, 2):
        raise ValueError(f"constraints of {len(vlim)} and {len(alim)} coordinates on a path of {dof}")
    d1 = np.ascontiguousarray(path(grid, 1), dtype=float).reshape(n + 1, dof)
    d2 = np.ascontiguousarray(path(grid, 2), dtype=float).reshape(n + 1, dof)
    deltas = grid[1:] - grid[:-1]  # a new contiguous array (np.diff's set-up costs more)
    nc = 2 + 4 * dof
    K, xs, us = np.zeros((n + 1, 2)), np.zeros(n + 1), np.zeros(max(n, 1))
    work, iwork = np.zeros(6 * nc + 8 + 2 * (n + 1)), np.zeros(nc, dtype=np.intc)
    inputs = [checked_address(x, np.float64) for x in (d1, d2, vlim, alim, deltas)]
    out = [checked_address(x, np.float64) for x in (K, xs, us, work)] + [checked_address(iwork, np.intc)]
    code = lib.eq_topp(n, dof, *inputs, float(ends[0]) ** 2, float(ends[1]), *out)
    if code:
        import toppra.algorithm as algo

        raise ToppError(getattr(algo.ParameterizationReturnCode, _CODES[code]))
    return np.sqrt(xs)


def sample_rates(times, duration: float, ts, grid, sd, us, curve, compiled: bool = True) -> np.ndarray | None:
    """The largest ``|q'|`` and ``|q''|`` over the coordinates of ``curve`` at each of the ``times``
    (clipped to ``[0, duration]``, in any order: increasing ones cost least), (len(times), 2), of the
    motion along it with TOPP-RA's constant-acceleration profile: grid interval ``i`` begins at time
    ``ts[i]`` at path position ``grid[i]`` with path velocity ``sd[i]`` and path acceleration ``us[i]``.
    One C call, no array of the samples' coordinates; None without the compiled code (or with
    ``compiled=False``): the caller samples the motion itself."""
    return _rates(times, duration, ts, grid, sd, us, curve, compiled, "per")


def sample_profile(times, duration: float, ts, grid, sd, us, curve, compiled: bool = True):
    """The samples ``(q, q', q'')``, each (len(times), d), of the motion of :func:`sample_rates` at
    ``times``, in one C call; None without the compiled code (or with ``compiled=False``)."""
    return _rates(times, duration, ts, grid, sd, us, curve, compiled, "samples")


def _rates(times, duration, ts, grid, sd, us, curve, compiled, what):
    """eq_rates: ``what`` = "per" (the rates per sample) or "samples" (q, q', q'')."""
    lib = _library() if compiled else None
    if lib is None:
        return None
    x, coef = (np.ascontiguousarray(a, dtype=float) for a in curve.ppoly())
    arrays = [np.ascontiguousarray(a, dtype=float) for a in (times, ts, grid, sd, us)]
    count, dof = len(arrays[0]), coef.shape[2]
    per = np.empty((count, 2)) if what == "per" else None
    q = [np.empty((count, dof)) for _ in range(3)] if what == "samples" else None
    lib.eq_rates(
        count,
        *(checked_address(a, np.float64) for a in arrays[:1]),
        float(duration),
        len(arrays[1]) - 1,
        *(checked_address(a, np.float64) for a in arrays[1:]),
        coef.shape[1],
        dof,
        checked_address(x, np.float64),
        checked_address(coef, np.float64),
        None if per is None else checked_address(per, np.float64),
        *((None, None, None) if q is None else (checked_address(a, np.float64) for a in q)),
    )
    return per if what == "per" else q
