"""Planners: one call shape, one trajectory type.

``solve(problem, planner=NAME, **options)`` runs the planner ``NAME``
(``rr``, ``qp`` or ``nlp``: :data:`eqplan.planner_registry.REGISTERED`) with its options dataclass built from
``options``, times it, and verifies the result on the 2*N*n-axis chain.
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..constraints import node_constraints
from ..errors import OptionsError
from ..planner_registry import REGISTERED
from ..problem import Problem
from ..verify import measure
from .base import Plan, Status, Trajectory

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlannerSpec:
    """A registered planner."""

    name: str
    plan: Callable[[Problem, object], Plan]
    options: type
    summary: str
    prepare: Callable[[Problem, object], None] | None = None
    """Builds (and compiles) the planner's models before the clock starts."""


PLANNERS: dict[str, PlannerSpec] = {}


def register(spec: PlannerSpec) -> None:
    PLANNERS[spec.name] = spec


for _entry in REGISTERED.values():  # the planners of :mod:`eqplan.planner_registry`, loaded
    _module = importlib.import_module(_entry.module, __name__)
    register(
        PlannerSpec(
            _entry.name,
            getattr(_module, _entry.plan),
            getattr(_module, _entry.options),
            _entry.summary,
            getattr(_module, _entry.prepare, None),
        )
    )
del _entry, _module


def planner_options(planner: str, **options):
    """The options dataclass of ``planner`` built from keyword options (checked).

    Raises :class:`eqplan.errors.OptionsError` for an unknown planner or
    option, or a value of the wrong type or out of range.
    """
    spec = _spec(planner)
    if not options and spec.options.__dataclass_params__.frozen:
        # the defaults, checked once (a frozen value, shared: 14 us a solve of checking the same fields)
        opts = _DEFAULTS.get(planner)
        if type(opts) is not spec.options:
            opts = _DEFAULTS[planner] = spec.options()
        return opts
    fields = {f.name for f in dataclasses.fields(spec.options)}
    unknown = sorted(set(options) - fields)
    if unknown:
        valid = ", ".join(sorted(fields))
        message = f"unknown option {unknown[0]!r} for planner {planner!r}; valid: {valid}"
        raise OptionsError(unknown[0], options[unknown[0]], valid, message)
    return spec.options(**options)


#: Each planner's default options (see :func:`planner_options`).
_DEFAULTS: dict[str, object] = {}


def _spec(planner: str) -> PlannerSpec:
    if planner not in PLANNERS:
        choices = ", ".join(PLANNERS)
        raise OptionsError("planner", planner, choices, f"unknown planner {planner!r}; choose one of {choices}")
    return PLANNERS[planner]


#: A planned angle may exceed its limit by this much [rad] and still count as inside
#: (the round trip through the paper's angles leaves ~1e-16 rad).
LIMIT_SLACK = 1e-12


def _tolerance(opts) -> tuple[float, float]:
    return float(opts.pos_tol), float(opts.dir_tol_deg)


def solve(problem: Problem, planner: str = "qp", *, motion: bool = True, **options) -> Trajectory:
    """Plan ``problem`` with ``planner`` and verify the result on the 2Nn-axis chain.

    options: fields of the planner's options dataclass (e.g. ``solver="osqp"``
    for ``qp``); bad ones raise :class:`eqplan.errors.OptionsError`.
    motion: also time the motion (the problem's ``[motion]``, see
    :func:`retime`); ``motion_time_s`` in the summary.
    Building and compiling the models (once per arm and process) and importing the motion's modules
    (once per process) is timed apart: ``summary["setup_time_s"]``, with what the planner built of them
    while planning (its ``info["program_build_s"]``, seconds per build);
    ``solve_time_s`` is the planning alone.  Thread-safe: many threads may plan at once.

    What is checked here, whatever the planner says: the angles are finite
    (else ``failed``); every node within the planner's constraints
    (:func:`eqplan.constraints.node_constraints` of its options: the box or
    the paper's relaxed limit of ``limits``, the rate limit of
    ``max_rate``) to :data:`LIMIT_SLACK` (else ``failed``, naming the
    constraint); every node of a plan the planner calls ``ok`` within the
    clearance of ``scene`` and the tension limit of ``tensions`` (else
    ``collision`` or ``tension_infeasible``, naming the first node); and a
    plan the planner calls
    ``ok`` has every node within its tolerance on the 2Nn-axis chain (else
    ``inaccurate``).
    """
    spec = _spec(planner)
    opts = planner_options(planner, **options)
    t0 = time.perf_counter()
    # the executed curve's module, which every plan's dense checks use: imported once per process, set-up
    # rather than the first plan's planning time (toppra itself only where its own loops run, .motion.topp)
    from ..motion import timing  # noqa: F401

    if spec.prepare is not None:
        spec.prepare(problem, opts)
    t1 = time.perf_counter()
    plan = spec.plan(problem, opts)
    elapsed = time.perf_counter() - t1
    # what the planner spent building models it keeps for the process (nlp's program of an arm and node
    # count, built when first needed): set-up, as the models built before planning are
    built = float(sum(plan.info.pop("program_build_s", ())))
    elapsed -= built
    plan.info.setdefault("setup_time_s", t1 - t0 + built)
    plan = _sanitised(plan, problem)
    from ..statics import statics_model

    constraints = node_constraints(problem, opts)
    model = statics_model(problem)
    measured = measure(problem.arm, plan.active, problem.targets, problem.scene, model, constraints, problem.start)
    tol = _tolerance(opts)
    broken = _outside_limits(measured, constraints, plan.unreachable_nodes)
    # a broken limit fails any plan; a plan the planner calls ok gets the status of the first other
    # constraint it breaks (the clearance's collision, the tension limit's tension_infeasible)
    failed = [msg for c, msg in broken if c.status == Status.FAILED.value]
    if failed and plan.status is not Status.FAILED:
        plan.status, plan.message = Status.FAILED, failed[0]
    elif broken and plan.status is Status.OK:
        plan.status, plan.message = Status(broken[0][0].status), broken[0][1]
    if plan.status is Status.OK:
        bad = np.flatnonzero((measured.pos_err_m > tol[0]) | (measured.dir_err_deg > tol[1]))
        if len(bad):
            plan.status = Status.INACCURATE
            plan.message = f"{len(bad)} node(s) outside the tolerance on the chain, first: {int(bad[0])}"
    log.info("%s on %s: %s in %.4f s", planner, problem.name, plan.status.value, elapsed)
    traj = Trajectory(problem, planner, plan, measured, elapsed, tol)
    return retime(traj) if motion else traj


def retime(traj: Trajectory, settings=None, **motion) -> Trajectory:
    """``traj`` with its motion timed again, without planning it again.

    settings: a :class:`eqplan.motion.MotionSettings`; or ``motion``: keys of
    the ``[motion]`` table (``max_velocity_deg_s``, ``max_acceleration_deg_s2``,
    ``control_period``, ``timing``) over the problem's own; default: the
    problem's ``[motion]``.  Bad values raise :class:`eqplan.ProblemError`
    naming the key.  Returns a new :class:`Trajectory`; its status becomes
    ``too_fast`` when the plan is ok but the task's node times break a limit.
    """
    from ..motion import build_motion
    from ..problem import motion_settings

    if settings is None:
        settings = motion_settings(motion, traj.problem.motion) if motion else traj.problem.motion
    elif motion:
        raise TypeError("give either settings or [motion] keys, not both")
    t0 = time.perf_counter()
    timed = build_motion(
        traj.problem, traj.active, settings, approach=traj.plan.approach, connections=traj.plan.connections
    )
    return dataclasses.replace(traj, motion=timed, motion_time_s=time.perf_counter() - t0)


def _outside_limits(measured, constraints, unreachable=()) -> list[tuple]:
    """``(constraint, message)`` for each constraint of the planner's that some node breaks, naming the
    first such node; empty when every node holds every constraint.

    Each constraint's violation (:attr:`eqplan.verify.Measured.violations`) is allowed
    :data:`LIMIT_SLACK` [rad] (a constraint in other units: that much of its unit).  A node left out
    of the plan (unreachable) is not a place the robot is sent to: it is not held to a constraint of
    its own status (the clearance, the tension limit), nor to a coupled one with its neighbours.
    """
    skip = set(unreachable)
    out = []
    for c in constraints:
        excess = measured.violations[c.name]
        slack = math.degrees(LIMIT_SLACK) if c.unit == "deg" else LIMIT_SLACK
        own = c.status != Status.FAILED.value
        bad = [
            int(k)
            for k in np.flatnonzero(~(excess <= slack))
            if not (c.kind.coupled and {k, k - 1} & skip) and not (own and k in skip)
        ]
        if bad:
            msg = f"{len(bad)} node(s) outside the {c.name} limit, first: {bad[0]} by {excess[bad[0]]:.3g} {c.unit}"
            out.append((c, msg))
    return out


def _sanitised(plan: Plan, problem: Problem) -> Plan:
    """A plan with no NaN: a broken planner is reported as failed, never as numbers."""
    a = np.asarray(plan.active, dtype=float)
    expected = (problem.targets.nodes, problem.arm.segments, 2)
    if a.shape != expected:
        raise RuntimeError(f"planner returned shape {a.shape}, expected {expected}")
    if not np.all(np.isfinite(a)):
        bad = np.flatnonzero(~np.isfinite(a).all(axis=(1, 2)))
        plan.status = Status.FAILED
        plan.message = f"non-finite angles at node(s) {bad[:10].tolist()}; replaced by the start"
        a = np.where(np.isfinite(a), a, problem.start[None])
    plan.active = a
    return plan


__all__ = ["PLANNERS", "Plan", "Status", "Trajectory", "planner_options", "retime", "solve"]
