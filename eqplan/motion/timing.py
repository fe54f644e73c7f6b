"""Time parametrisation of a geometric path: the second stage of the motion.

* :func:`time_optimal`: the fastest motion along a :class:`.path.HermitePath`
  from rest to rest under the joint velocity and acceleration limits and the
  cable speed limit, by TOPP-RA (toppra's algorithm and constraints; its two passes in compiled
  code, :mod:`.topp`, toppra's own answer to the bit), then *checked and corrected*:
  toppra holds its constraints at its grid points only, so the exact largest
  rates of the returned motion are measured on a dense sampling and the
  whole motion is slowed by the smallest factor that brings every one back
  within its limit.  A straight line with no cable speed limit (every
  approach line, a single target's whole motion) needs no grid: its exact
  bang-coast-bang profile is :func:`time_line`.
* :func:`time_task`: the task's own timing, node ``k`` at ``k * node_time``,
  with the shape-preserving Hermite curve in time (at rest at both ends);
  when that breaks a limit, the factor by which the node times must be
  stretched (rates scale with ``1/f``, accelerations with ``1/f^2``).

Timed curves are returned as :class:`Timed`: functions of time for the
angles, their rates (and accelerations), the times at which each waypoint is
passed, and the duration.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from ..errors import EqplanError
from . import topp
from .connections import expand
from .path import HermiteCurve, HermitePath

log = logging.getLogger(__name__)

#: The cables have no acceleration limit; toppra needs a finite one [m/s^2].
_NO_LIMIT = 1e9
#: Path samples per toppra grid interval for the check of the returned motion.
_CHECK_PER_INTERVAL = 4
#: toppra grid intervals per waypoint interval (at least :data:`_MIN_GRID` in all); the
#: check and correction below bound what happens between them.  A sampled motion's grid starts
#: :data:`_REFINE` doublings coarser and is refined (:func:`_refined`) while a sample has no limit within
#: :data:`ACTIVE`.
_GRID_PER_PIECE = 16
_MIN_GRID = 2000
_LINE_GRID = 256
_REFINE = 2
#: Refinements at most of a sampled motion's grid (:func:`_refined`), each around the samples that have no
#: limit within :data:`ACTIVE`; the grid intervals on either side of such a sample's that are halved with
#: it, and those on either side over which TOPP-RA is solved again.
_REFINEMENTS = 3
_REFINE_SPREAD = 2
_WINDOW = 8
#: A correction of the refined grid's motion by more than this fraction (or a sample left off every
#: limit) has the full grid timed too, and the faster motion kept: the refinement never costs more.
_CORRECTED = 1e-3
#: The fastest timing's promise: at every sample some limit is within 1 % (the motion is as fast as
#: the limits allow, up to toppra's grid).
ACTIVE = 0.99
#: TOPP-RA's passes in compiled code (:mod:`.topp`; toppra's own loops when False or without a compiler).
COMPILED_TOPP = True

# its INFO lines are per call, and its warnings repeat a failure that MotionError reports in one line
logging.getLogger("toppra").setLevel(logging.ERROR)


class MotionError(EqplanError, RuntimeError):
    """The motion cannot be timed or sampled: toppra found no parametrisation (seen only for extreme
    limits, e.g. a cable speed of 1e-9 m/s on a 1e8 m radius), or it would take more samples than
    :data:`MAX_SAMPLES`.  Bad input: the CLI exits 2 and writes nothing."""


@dataclass
class Timed:
    """A timed curve ``q(t)`` for ``0 <= t <= duration`` (angles flat, (samples, 2N))."""

    duration: float
    """[s]"""
    passes: np.ndarray
    """(waypoints,) times at which the path passes its waypoints [s]."""
    evaluate: object
    """``evaluate(t) -> (q, dq, ddq)`` at times ``t`` (n,): angles [rad], rates [rad/s] and
    accelerations [rad/s^2], each (n, 2N)."""
    slowdown: float = 1.0
    """Factor by which the timing had to be stretched to hold the limits (1: not at all)."""


def _limits(dof: int, settings, cables) -> tuple[np.ndarray, np.ndarray]:
    vel = np.full(dof, settings.max_velocity)
    acc = np.full(dof, settings.max_acceleration)
    if cables is not None:
        speed = cables.cables.max_speed
        vel = np.concatenate([vel, np.full(cables.count, _NO_LIMIT if speed is None else speed)])
        acc = np.concatenate([acc, np.full(cables.count, _NO_LIMIT)])
    return vel, acc


def _rest(q: np.ndarray, n: int):
    """``n`` samples at rest at ``q``."""
    return np.repeat(q[None], n, 0), np.zeros((n, len(q))), np.zeros((n, len(q)))


_CONSTRAINTS: dict[tuple, topp.JointLimits] = {}


def _constraints(dof: int, settings, cables) -> topp.JointLimits:
    """toppra's joint velocity and acceleration constraints for these limits, as their arrays
    (:class:`.topp.JointLimits`: toppra's objects only where toppra's own loops run); built once per
    limits (16 us a build, against a fastest timing's few milliseconds)."""
    key = (dof, settings.max_velocity, settings.max_acceleration, None if cables is None else cables.cables)
    if key not in _CONSTRAINTS:
        vel, acc = _limits(dof, settings, cables)
        _CONSTRAINTS[key] = topp.JointLimits(np.column_stack([-vel, vel]), np.column_stack([-acc, acc]))
    return _CONSTRAINTS[key]


def rate_ratios(q: np.ndarray, dq: np.ndarray, ddq: np.ndarray | None, settings, cables) -> tuple[float, float, float]:
    """Largest ``|q'| / v_max``, ``|q''| / a_max`` and cable speed / its limit over samples (n, 2N)."""
    per = sample_ratios(q, dq, ddq, settings, cables)
    return tuple(_column_max(per)) if len(per) else (0.0, 0.0, 0.0)


def _column_max(a: np.ndarray) -> list[float]:
    """Each column's largest entry of a non-empty 2-D array, NaN where it has one.  numpy's reductions along
    an axis of a few entries cost about 35 ns an entry here (2,650 x 3 samples: 88 us); one contiguous pass
    per column is 10 times faster."""
    return [float(a[:, j].max()) for j in range(a.shape[1])]


def _row_max(a: np.ndarray) -> np.ndarray:
    """Each row's largest entry of a 2-D array of at least one column (as :func:`_column_max`: one
    ``np.maximum`` per column instead of numpy's reduction along the rows; NaN propagates alike)."""
    out = a[:, 0].copy()
    for j in range(1, a.shape[1]):
        np.maximum(out, a[:, j], out=out)
    return out


def sample_ratios(q: np.ndarray, dq: np.ndarray, ddq: np.ndarray | None, settings, cables) -> np.ndarray:
    """The ratios of :func:`rate_ratios` at each sample, each the largest over its coordinates: (n, 3)
    (0 where there is no ``ddq`` or no cable speed limit)."""
    out = np.zeros((len(dq), 3))
    if not len(dq):
        return out
    out[:, 0] = _row_max(np.abs(dq)) / settings.max_velocity
    if ddq is not None:
        out[:, 1] = _row_max(np.abs(ddq)) / settings.max_acceleration
    if cables is not None and cables.cables.max_speed is not None:
        _, rate, _ = cables.along(q, dq, np.zeros_like(dq))
        out[:, 2] = _row_max(np.abs(rate)) / cables.cables.max_speed
    return out


def time_optimal(
    waypoints: np.ndarray,
    settings,
    cables=None,
    box: float | None = None,
    stops: bool = False,
    sampled_from: float | None = None,
) -> Timed:
    """The fastest rest-to-rest motion through ``waypoints`` (M+1, 2N) along their path.

    The path is the C2 spline through the waypoints where it stays within
    ``box`` (|angle| <= box [rad]), else the shape-preserving curve (see
    :class:`.path.HermitePath`).  Where every coordinate turns back at a
    waypoint, the path stops there: the parts on either side are timed apart,
    each from rest to rest.  ``stops``: stop at every waypoint (the path is
    then the straight lines between them, exactly).

    ``sampled_from``: the motion's start [s] in a motion sampled every ``settings.control_period``
    from 0; toppra's grid is then a coarser one wherever that keeps some limit within :data:`ACTIVE` at
    every sample and at every waypoint (see :func:`_time_optimal_part`).
    """
    w = np.asarray(waypoints, dtype=float)
    keep = np.concatenate([[True], _row_max(np.abs(w[1:] - w[:-1])) > 0])
    w = w[keep]  # a repeated waypoint adds nothing to the path
    if len(w) < 2:
        return Timed(0.0, np.zeros(len(keep)), lambda t: _rest(w[0], len(t)))
    parts = []
    for a, b, spline in _parts(w, box, stops):
        at = None if sampled_from is None else sampled_from + sum(p.duration for p in parts)
        parts.append(_time_optimal_part(w[a : b + 1], settings, cables, spline, at))
    starts = np.concatenate([[0.0], np.cumsum([p.duration for p in parts])])
    passes = np.concatenate([[0.0]] + [st + p.passes[1:] for st, p in zip(starts, parts, strict=False)])
    # waypoints that were repeated pass at the time of their twin
    full = np.empty(len(keep))
    full[keep] = passes
    for k in np.flatnonzero(~keep):
        full[k] = full[k - 1]

    def evaluate(t):
        t = np.asarray(t, dtype=float)
        idx = np.minimum(np.maximum(np.searchsorted(starts, t, side="right") - 1, 0), len(parts) - 1)
        q, dq, ddq = (np.empty((len(t), w.shape[1])) for _ in range(3))
        for i, p in enumerate(parts):
            m = idx == i
            if m.any():
                q[m], dq[m], ddq[m] = p.evaluate(t[m] - starts[i])
        return q, dq, ddq

    return Timed(float(starts[-1]), full, evaluate, max(p.slowdown for p in parts))


def _parts(w: np.ndarray, box: float | None, stops: bool) -> list[tuple[int, int, object]]:
    """The parts ``(first, last, spline)`` of the path through distinct waypoints ``w`` that
    :func:`time_optimal` times apart: split at every waypoint (``stops``) or where every coordinate
    turns back; ``spline``: the part's path, the C2 spline :class:`.path.SplineCurve` through its
    waypoints at their chord lengths where it stays within ``box``, else None: the shape-preserving
    curve."""
    if stops or len(w) == 2:
        rests = list(range(len(w)))
    else:
        # the shape-preserving slopes vanish where the secants on either side differ in sign (or one is 0)
        sign = np.sign(np.diff(w, axis=0))
        turns = ~(sign[:-1] * sign[1:] > 0).any(axis=1)
        rests = [0, *(np.flatnonzero(turns) + 1).tolist(), len(w) - 1]
    out = []
    for a, b in zip(rests[:-1], rests[1:], strict=True):
        spline = HermitePath(w[a : b + 1], smooth=True).curve if b - a > 1 else None
        if spline is not None and box is not None:
            if spline.largest_magnitude() > box:
                log.debug("the spline through the waypoints leaves the box: the shape-preserving curve instead")
                spline = None
        out.append((a, b, spline))
    return out


class ExecutedCurve:
    """The geometric curve that the task motion follows through the nodes (M+1, 2N), as pieces between
    consecutive nodes for :func:`eqplan.planners.approach.failing_pieces`.

    ``timing = "task"``: the shape-preserving Hermite curve of :func:`time_task` (in time; stretching
    the time does not change it); ``"fastest"``: the parts of :func:`time_optimal` (splines or
    shape-preserving curves on chord-length knots).  Piece ``i`` at fraction ``f`` is the curve
    between node ``i`` and node ``i + 1``; with ``connections`` (:mod:`.connections`), the curve through
    their waypoints, piece ``i`` then spanning its waypoints' intervals in equal shares of ``f``.
    """

    def __init__(self, nodes: np.ndarray, settings, node_time: float, box: float | None, connections=None):
        nodes = np.asarray(nodes, dtype=float).reshape(len(nodes), -1)
        w, knots, self._index = expand(nodes, connections, node_time)
        self.w = w
        self.pieces = len(nodes) - 1
        self._segments = []  # per waypoint interval: (curve, x0, x1) or None for a repeated waypoint
        if len(w) >= 2:
            self._segments = self._pieces(w, knots, settings, box)
        # the same per piece as arrays: the index of its curve (-1: a repeated node) and its knots
        self._curves = list({id(seg[0]): seg[0] for seg in self._segments if seg is not None}.values())
        index = {id(c): k for k, c in enumerate(self._curves)}
        self._curve_of = np.array([-1 if seg is None else index[id(seg[0])] for seg in self._segments], dtype=int)
        self._x0 = np.array([0.0 if seg is None else seg[1] for seg in self._segments])
        self._x1 = np.array([0.0 if seg is None else seg[2] for seg in self._segments])

    @staticmethod
    def _pieces(w, knots, settings, box) -> list:
        """Per interval between consecutive waypoints ``w``: ``(curve, x0, x1)``, or None for a repeated
        waypoint; ``knots``: the task timing's times of the waypoints."""
        if settings.timing == "task":
            curve = HermiteCurve(knots, w)
            return [(curve, curve.x[i], curve.x[i + 1]) for i in range(len(w) - 1)]
        keep = np.concatenate([[True], np.abs(np.diff(w, axis=0)).max(axis=1) > 0])
        wd = w[keep]
        where = {}  # distinct waypoint index -> (curve, knot) in its part
        for a, b, spline in _parts(wd, box, False) if len(wd) > 1 else []:
            curve = spline if spline is not None else HermitePath(wd[a : b + 1]).curve
            for k in range(a, b):
                where[k] = (curve, curve.x[k - a], curve.x[k - a + 1])
        index = np.cumsum(keep) - 1  # node -> its distinct waypoint
        return [None if not keep[i + 1] else where[int(index[i])] for i in range(len(w) - 1)]

    def at(self, piece: np.ndarray, frac: np.ndarray) -> np.ndarray:
        """The curve at fractions ``frac`` (n,) of pieces ``piece`` (n,): (n, 2N), one evaluation per curve."""
        piece, frac = np.asarray(piece, dtype=int), np.asarray(frac, dtype=float)
        first, span = self._index[piece], self._index[piece + 1] - self._index[piece]
        if (span > 1).any():  # a connection's piece: its waypoint intervals in equal shares of the fraction
            scaled = frac * span
            sub = np.minimum(np.floor(scaled), span - 1)
            piece, frac = (first + sub).astype(int), scaled - sub
        else:
            piece = first
        out = np.empty((len(piece), self.w.shape[1]))
        which = self._curve_of[piece]
        for c in np.unique(which):
            m = which == c
            if c < 0:
                out[m] = self.w[piece[m]]
            else:
                x0, x1 = self._x0[piece[m]], self._x1[piece[m]]
                out[m] = self._curves[c](x0 + frac[m] * (x1 - x0))
        return out


def time_line(a: np.ndarray, b: np.ndarray, max_velocity: float, max_acceleration: float) -> Timed:
    """The fastest rest-to-rest motion along the straight line from ``a`` to ``b`` (2N,) [rad] when every
    angle has the same velocity and acceleration limits [rad/s, rad/s^2] and nothing else is limited:
    the exact trapezoidal (or, on a short line, triangular) profile, no grid.

    Along ``q(s) = a + s (b - a) / L`` with ``L = max |b - a|``, the angle that moves most has
    ``|dq/ds| = 1`` and every other less, so the limits are ``|s'| <= v`` and ``|s''| <= a``: bang-coast-bang
    is time-optimal (toppra's grid solution converges to it from above).
    """
    step = np.asarray(b, dtype=float) - np.asarray(a, dtype=float)
    length = float(np.abs(step).max())
    if length == 0.0:
        return Timed(0.0, np.zeros(2), lambda t: _rest(np.asarray(a, dtype=float), len(np.atleast_1d(t))))
    unit = step / length
    v, acc = float(max_velocity), float(max_acceleration)
    if v * v / acc <= length:  # the top speed is reached: accelerate, coast, brake
        t_acc = v / acc
        duration = length / v + t_acc
    else:  # a triangle: brake as soon as the top speed of this short line is reached
        v = math.sqrt(length * acc)
        t_acc = v / acc
        duration = 2 * t_acc
    start = np.asarray(a, dtype=float)

    def evaluate(t):
        t = np.clip(np.asarray(t, dtype=float), 0.0, duration)
        back = duration - t
        s = np.where(t < t_acc, 0.5 * acc * t**2, np.where(back < t_acc, length - 0.5 * acc * back**2, 0.0))
        sd = np.where(t < t_acc, acc * t, np.where(back < t_acc, acc * back, v))
        sdd = np.where(t < t_acc, acc, np.where(back < t_acc, -acc, 0.0))
        coast = (t >= t_acc) & (back >= t_acc)
        s = np.where(coast, 0.5 * v * t_acc + v * (t - t_acc), s)
        s = np.minimum(s, length)
        return start + s[:, None] * unit, sd[:, None] * unit, sdd[:, None] * unit

    return Timed(duration, np.array([0.0, duration]), evaluate)


def _time_optimal_part(w: np.ndarray, settings, cables, spline, sampled_from: float | None = None) -> Timed:
    """toppra on the path through ``w`` (no interior stop; ``spline``: its C2 spline, or None: the
    shape-preserving curve), checked and corrected; a straight line without a cable speed limit by its
    exact profile (:func:`time_line`).

    The grid: :data:`_GRID_PER_PIECE` intervals per waypoint interval, at least :data:`_MIN_GRID` in all.
    With ``sampled_from`` (the part's start in the motion sampled every control period from 0) it starts
    :data:`_REFINE` doublings coarser and is refined around the samples of TOPP-RA's profile (and the
    waypoints) that have no limit within :data:`ACTIVE` (:func:`_refined`), up to :data:`_REFINEMENTS`
    times; the last grid's motion is then checked and corrected.  Where that correction slows it by more
    than :data:`_CORRECTED` or leaves a sample off every limit, the full grid is timed too and the faster
    motion kept (what is then left is mostly the correction's slow-down, which a finer grid reduces but
    does not remove)."""
    pieces = len(w) - 1
    if pieces == 1 and (cables is None or cables.cables.max_speed is None):
        return time_line(w[0], w[1], settings.max_velocity, settings.max_acceleration)
    path = HermitePath(w, cables, curve=spline)
    constraints = _constraints(w.shape[1], settings, cables)
    # a straight line with a cable speed limit: that limit varies slowly along the line
    per_piece = _LINE_GRID if pieces == 1 else max(_GRID_PER_PIECE, math.ceil(_MIN_GRID / pieces))
    knots = path.curve.x
    if sampled_from is None:
        return _on_grid(path, constraints, _uniform_grid(knots, per_piece), settings, cables)[0]
    grid, sd = _uniform_grid(knots, math.ceil(per_piece / 2**_REFINE)), None
    period = settings.control_period

    def activity(timed, activity_at):
        first, last = math.ceil(sampled_from / period - 1e-9), math.floor((sampled_from + timed.duration) / period)
        return activity_at(np.concatenate([np.arange(first, last + 1) * period - sampled_from, timed.passes]))

    # the refinements judged on TOPP-RA's own profile, the check and correction once, on the last grid
    for refinement in range(_REFINEMENTS + 1):
        timed, activity_at, sd = _on_grid(path, constraints, grid, settings, cables, sd, check=False)
        ratios, interval = activity(timed, activity_at)
        if ratios.min() >= ACTIVE or refinement == _REFINEMENTS:
            break
        log.debug("%d grid intervals leave a sample %.4g of a limit: refined there", len(grid) - 1, ratios.min())
        grid, sd = _refined(path, constraints, grid, sd, np.unique(interval[ratios < ACTIVE]))
    timed, activity_at, _ = _on_grid(path, constraints, grid, settings, cables, sd)
    if timed.slowdown <= 1 + _CORRECTED and activity(timed, activity_at)[0].min() >= ACTIVE:
        return timed
    # the correction slows the whole part by its worst overshoot between grid points, which the rounds
    # (on TOPP-RA's own profile) do not see: the full grid too, and the faster motion
    log.debug("%d grid intervals, corrected by %.3g: the full grid too", len(grid) - 1, timed.slowdown)
    full = _on_grid(path, constraints, _uniform_grid(knots, per_piece), settings, cables)[0]
    return min((timed, full), key=lambda t: t.duration)


def _uniform_grid(knots: np.ndarray, per_piece: int) -> np.ndarray:
    """``per_piece`` equal intervals of the path parameter in every waypoint interval (each waypoint's ``s``
    exactly a grid point)."""
    pieces = len(knots) - 1
    grid = np.interp(np.arange(pieces * per_piece + 1) / per_piece, np.arange(pieces + 1), knots)
    grid[::per_piece] = knots
    return grid


def _refined(path, constraints, grid: np.ndarray, sd: np.ndarray, intervals: np.ndarray):
    """``(grid, sd)`` refined around the grid ``intervals`` where a sample has no limit within
    :data:`ACTIVE`: between grid points TOPP-RA's constant path acceleration drifts off the limits by
    about the grid spacing, most where the acceleration switches sign inside one interval.

    Every interval within :data:`_REFINE_SPREAD` of one of them is halved, and TOPP-RA is solved again
    only on a window of :data:`_WINDOW` intervals on either side, from the path velocity of the old answer
    at the window's first point to the old one at its last: the new points cost a few stages, not a
    second pass over the whole path.  The answer is spliced in (its velocity is continuous at both ends);
    where a window has no answer, or the spliced one does not meet the old at the window's end, the whole
    refined grid is solved again (``sd`` None for :func:`_on_grid`).  Returns ``(grid, sd)``."""
    last = len(grid) - 2
    spread = (intervals[:, None] + np.arange(-_REFINE_SPREAD, _REFINE_SPREAD + 1)).ravel()
    halve = np.unique(np.minimum(np.maximum(spread, 0), last))
    refined = np.sort(np.concatenate([grid, 0.5 * (grid[halve] + grid[halve + 1])]))
    # the windows [a, b] (old grid indices), merged where they overlap
    windows: list[list[int]] = []
    for i in intervals:
        a, b = max(int(i) - _WINDOW, 0), min(int(i) + _WINDOW + 1, len(grid) - 1)
        if windows and a <= windows[-1][1]:
            windows[-1][1] = b
        else:
            windows.append([a, b])
    grids, sds, done = [], [], 0
    for a, b in windows:
        sub = refined[np.searchsorted(refined, grid[a]) : np.searchsorted(refined, grid[b]) + 1]
        try:
            local = topp.parametrise(constraints, path, sub, compiled=COMPILED_TOPP, ends=(sd[a], sd[b]))
        except topp.ToppError:
            return refined, None
        if abs(local[-1] - sd[b]) > 1e-9 * max(sd[b], 1.0) or abs(local[0] - sd[a]) > 1e-9 * max(sd[a], 1.0):
            return refined, None
        grids += [grid[done:a], sub]
        sds += [sd[done:a], np.concatenate([[sd[a]], local[1:-1], [sd[b]]])]
        done = b + 1
    grids.append(grid[done:])
    sds.append(sd[done:])
    return np.concatenate(grids), np.concatenate(sds)


def _on_grid(path, constraints, grid: np.ndarray, settings, cables, sd: np.ndarray | None = None, check: bool = True):
    """The motion of :func:`_time_optimal_part` on the toppra grid ``grid`` (values of the path parameter,
    every waypoint's among them; ``sd``: its path velocities when already known, else TOPP-RA's), checked
    and corrected (``check``; else TOPP-RA's profile as it is, which may exceed a limit between grid
    points).  Returns ``(timed, activity, sd)``: ``activity(t) -> (ratios, intervals)`` gives at each
    of the times ``t`` [s] of the motion its largest ratio rate / limit, and the grid interval it falls in."""
    at_knots = np.searchsorted(grid, path.curve.x)
    if sd is None:
        try:
            sd = topp.parametrise(constraints, path, grid, compiled=COMPILED_TOPP)
        except topp.ToppError as exc:
            raise MotionError(
                f"the motion cannot be timed under these [motion] and [cables] limits: toppra found no "
                f"parametrisation ({exc.code.value})"
            ) from None
        sd = np.maximum(sd, 0.0)
    # toppra's own constant-acceleration parametrisation, evaluated vectorised:
    # s(t) = s_i + v_i tau + u_i tau^2 / 2 on each grid interval
    ds = grid[1:] - grid[:-1]  # np.diff, without its few microseconds of set-up
    ts = np.concatenate([[0.0], np.cumsum(2 * ds / (sd[:-1] + sd[1:]))])
    us = (sd[1:] ** 2 - sd[:-1] ** 2) / (2 * ds)
    duration = float(ts[-1])
    passes = ts[at_knots].copy()
    curve = path.curve
    profile = (duration, ts, grid, sd, us, curve)

    def raw(t):
        compiled = topp.sample_profile(t, *profile, compiled=COMPILED_TOPP)
        if compiled is not None:
            return compiled
        t = np.clip(np.asarray(t, dtype=float), 0.0, duration)
        i = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ds) - 1)
        tau = t - ts[i]
        s = np.minimum(grid[i] + sd[i] * tau + 0.5 * us[i] * tau**2, grid[-1])
        v = (sd[i] + us[i] * tau)[:, None]
        d1, d2 = curve(s, 1), curve(s, 2)
        return curve(s, 0), d1 * v, d2 * v**2 + d1 * us[i][:, None]

    # check and correct: the exact rates on a dense sampling and at the grid points, and the smallest
    # slow-down; the sampling is at least as fine as the motion's own, once slowed (so a second pass
    # when the first slows it)
    slow = 1.0
    for _ in range(2 if check else 0):
        count = max(len(grid) * _CHECK_PER_INTERVAL, _check_count(duration * slow, settings))
        times = np.concatenate([np.linspace(0, duration, count), ts])
        rv, ra, rc = _column_max(_ratios(times, raw, profile, settings, cables))
        before, slow = slow, max(slow, max(1.0, rv, math.sqrt(ra), rc) * (1 + 1e-9))
        if slow < before * 1.01:  # the sampling was already fine enough for this slow-down
            break
    if slow > 1 + 1e-6:
        log.debug("toppra's motion exceeds a limit between grid points by %.3g: slowed down", slow - 1)

    def evaluate(t):
        q, dq, ddq = raw(np.asarray(t, dtype=float) / slow)
        return q, dq / slow, ddq / slow**2

    def activity(t):
        # slowing by f divides the rates by f and the accelerations by f^2
        t = np.asarray(t, dtype=float) / slow
        ratios = _ratios(t, raw, profile, settings, cables)
        interval = np.minimum(np.maximum(np.searchsorted(ts, t, side="right") - 1, 0), len(ds) - 1)
        return _row_max(ratios / np.array([slow, slow * slow, slow])), interval

    return Timed(duration * slow, passes * slow, evaluate, slow), activity, sd


def _ratios(times, raw, profile, settings, cables) -> np.ndarray:
    """The ratios rate / limit of the motion ``raw`` at ``times``, each sample's largest over the
    coordinates: (samples, 3) for the angles' velocity, their acceleration and the cables' speed (0
    without a cable speed limit).  Without a cable speed limit in one C call (:func:`.topp.sample_rates`
    of ``profile``), else from the samples."""
    if cables is None or cables.cables.max_speed is None:
        per = topp.sample_rates(times, *profile, compiled=COMPILED_TOPP)
        if per is not None:
            return np.column_stack([per / [settings.max_velocity, settings.max_acceleration], np.zeros(len(per))])
    return sample_ratios(*raw(times), settings, cables)


#: Dense check samples per control period of the motion (the limits hold at the motion's own samples,
#: and its finite-difference rates are means over one period: a check 4 times finer bounds both).
_CHECK_PER_PERIOD = 4
#: Dense check samples at most in one pass (about 0.5 s of numpy): motions of more than 100,000 samples
#: are checked less than 4 times per period.
_MAX_CHECK = 400_000


#: Most samples a motion may have (``motion.csv`` rows): about 0.5 GB of arrays on a 5-segment arm.
MAX_SAMPLES = 1_000_000


def check_samples(duration: float, period: float) -> None:
    """A :class:`MotionError` when a motion of ``duration`` [s] sampled every ``period`` [s] would have
    more than :data:`MAX_SAMPLES` samples (checked before any array of that size, and before the
    timing's own checks of it)."""
    if not math.isfinite(duration) or duration / period > MAX_SAMPLES:
        raise MotionError(
            f"the motion lasts {duration:.4g} s, {duration / period:.3g} samples of [motion] control_period = "
            f"{period:g} s; expected at most {MAX_SAMPLES:,} samples (a longer control_period, a shorter "
            "node_time or higher rate limits)"
        )


def _check_count(duration: float, settings) -> int:
    """Check samples for a motion of ``duration`` [s] sampled every ``settings.control_period``."""
    check_samples(duration, settings.control_period)
    return int(min(_MAX_CHECK, math.ceil(_CHECK_PER_PERIOD * duration / settings.control_period) + 1))


def time_task(nodes: np.ndarray, node_time: float, settings, cables=None, connections=None) -> Timed:
    """Node ``k`` at ``k * node_time * f``, ``f >= 1`` the least stretch that holds every limit; with
    ``connections`` (:mod:`.connections`) their waypoints between the nodes they join.  ``passes``: the
    nodes' times."""
    w = np.asarray(nodes, dtype=float)
    if len(w) == 1:
        return Timed(0.0, np.zeros(1), lambda t: _rest(w[0], len(t)))
    w, knots, index = expand(w, connections, node_time)
    curve = HermiteCurve(knots, w)
    vmax, amax = curve.derivative_bounds()
    need = max(float(vmax.max() / settings.max_velocity), math.sqrt(float(amax.max() / settings.max_acceleration)))
    if cables is not None and cables.cables.max_speed is not None:
        # the cable speeds between nodes, sampled at least as finely as the motion once stretched
        for _ in range(2):
            count = max(16 * len(w), _check_count(curve.x[-1] * max(1.0, need), settings))
            t = np.unique(np.concatenate([np.linspace(0, curve.x[-1], count), curve.x]))
            rc = rate_ratios(curve(t), curve(t, 1), None, settings, cables)[2]
            before, need = need, max(need, rc)
            if max(1.0, need) < max(1.0, before) * 1.01:
                break
    f = max(1.0, need * (1 + 1e-9))  # with a margin for the round-off of the rates

    def evaluate(t):
        s = np.asarray(t, dtype=float) / f
        return curve(s), curve(s, 1) / f, curve(s, 2) / f**2

    return Timed(float(curve.x[-1] * f), curve.x[index] * f, evaluate, f)
