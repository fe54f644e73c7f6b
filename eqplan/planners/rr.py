"""``rr``: the paper's resolved-rate method (sections IV-V), implemented faithfully.

Coordinates: the paper's equivalent angles ``e = (beta_1, alpha_1, ...)``
(see :mod:`eqplan.kinematics.coordinates`), on the exact equivalent arm.  At
every Euler step of ``dt``:

    v_ed   = Kp (p_t - p_e)                                   (eqs. 13-14)
    w_ed   = Kp (a_e x a_t) / |a_e x a_t| * phi               (eqs. 13, 15-16)
    de/dt  = pinv(J_Eq) [v_ed; w_ed]                           (eqs. 17-18)
    e     <- e + de/dt * dt                                    (eq. 19)

with ``J_Eq`` the 6 x 2N Jacobian of the tip's linear and angular velocity
with respect to ``e`` (eqs. 7-12) and ``phi`` the angle between ``a_e`` and
``a_t`` (computed with ``atan2``).  Every node gets ``node_time / dt`` steps
of control, and the first node ``approach_time / dt`` steps from the
problem's start configuration; the angles at the end of them are the
node's answer.

Limits (``limits`` option): ``relaxed`` (the paper's, default) clips
``alpha_i`` to ``[0, arccos(cos^2 limit)]`` (eq. 29) after each step;
``box`` clips the active angles to the hardware box instead; ``none`` clips
nothing.  A negative ``alpha`` is the same bend as ``(beta + pi, -alpha)``
and is mapped so.  ``beta`` is kept in ``(-pi, pi]``.

The paper's coordinates are singular at the straight arm (``beta`` has no
effect at ``alpha = 0``); the pseudo-inverse is used as the paper does.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..kinematics.arm import Arm, shared
from ..kinematics.coordinates import active_to_equivalent, equivalent_to_active
from ..kinematics.evaluate import FastFunction, compiled
from ..kinematics.reach import ReachBounds
from ..problem import Problem
from .base import Plan, Status
from .options import at_least, check_types, one_of, positive

LIMIT_MODES = ("relaxed", "box", "none")


@dataclass(frozen=True)
class RROptions:
    """Options of the ``rr`` planner; the defaults reproduce the paper's figures."""

    kp: float = 100.0
    """Proportional gain Kp in [1/s] (the same for position and direction)."""
    dt: float = 1e-3
    """Euler step in [s]."""
    limits: str = "relaxed"
    """``relaxed`` (paper eq. 29), ``box`` (hardware box) or ``none``."""
    rcond: float = 1e-15
    """Relative cut-off of small singular values in the pseudo-inverse."""
    pos_tol: float = 1e-5
    """Position tolerance for the status in [m] (the paper's 0.01 mm)."""
    dir_tol_deg: float = 1e-3
    """Direction tolerance for the status in [deg] (the paper's 0.001 deg)."""
    approach_time: float = 1.0
    """Control time in [s] from the start configuration to the first node.

    The paper's arm starts straight, 0.41 m from its arc's first node, and
    reports every node within 0.01 mm: its first node must have had more
    than one node time of control.  Later nodes get ``node_time`` each."""

    def __post_init__(self):
        check_types(self)
        one_of(self, "limits", LIMIT_MODES)
        positive(self, "kp", "dt", "pos_tol", "dir_tol_deg")
        at_least(self, "approach_time", 0)


def _model(arm: Arm) -> FastFunction:
    """The compiled paper Jacobian of ``arm``, built once per arm and process."""
    return shared(arm, "rr_paper_jacobian", lambda a: FastFunction(compiled(a.paper_jacobian_function)))


def plan_rr(problem: Problem, opts: RROptions | None = None) -> Plan:
    """Track every node of ``problem`` with the paper's resolved-rate control."""
    opts = opts or RROptions()
    arm, tg = problem.arm, problem.targets
    model = _model(arm)
    n = arm.segments
    amax = arm.relaxed.alpha_max
    steps = max(1, round(problem.node_time / opts.dt))
    beta, alpha = active_to_equivalent(problem.start)
    e = np.stack([beta, alpha], axis=-1).reshape(-1)
    out = np.zeros((tg.nodes, n, 2))
    total = 0
    # out of reach for sure: no control for those nodes (the arm holds where it is), the
    # first reachable node gets the approach time; the relaxed limit's largest tilt per joint
    # equals the box corner's, and without limits only the reach bound holds
    bounds = ReachBounds.of(arm) if opts.limits != "none" else ReachBounds(arm.length, arm.link_lengths[-1], math.pi)
    refused = bounds.refusals(tg.positions, tg.directions, opts.pos_tol, math.radians(opts.dir_tol_deg))
    node_steps = np.full(tg.nodes, steps)
    reachable = [k for k in range(tg.nodes) if k not in refused]
    if reachable:
        node_steps[reachable[0]] = max(1, round(opts.approach_time / opts.dt))
    node_steps[sorted(refused)] = 0
    for k in range(tg.nodes):
        p_t, a_t = tg.positions[k], tg.directions[k]
        for _ in range(node_steps[k]):
            p, a, jac = model(e)
            j = jac.reshape(2 * n, 6).T
            cross = np.array(
                [a[1] * a_t[2] - a[2] * a_t[1], a[2] * a_t[0] - a[0] * a_t[2], a[0] * a_t[1] - a[1] * a_t[0]]
            )
            s = math.sqrt(float(cross @ cross))
            phi = math.atan2(s, float(a @ a_t))
            d_o = cross * (phi / s) if s > 0 else np.zeros(3)
            twist = opts.kp * np.concatenate([p_t - p, d_o])
            e = e + np.linalg.pinv(j, rcond=opts.rcond) @ twist * opts.dt
            e = _normalise(e, arm, opts.limits, amax)
            total += 1
        pairs = e.reshape(n, 2)
        out[k] = equivalent_to_active(pairs[:, 0], pairs[:, 1])
        if opts.limits == "box":  # the round trip through (beta, alpha) may leave 1e-16 rad of excess
            out[k] = np.clip(out[k], -arm.joint_limit, arm.joint_limit)
    message = f"{steps} Euler steps of {opts.dt:g} s per node ({node_steps.max()} to the first)"
    if refused:
        first = min(refused)
        message = f"{len(refused)} node(s) out of reach: {sorted(refused)[:10]}; node {first}: {refused[first]}"
    return Plan(
        active=out,
        status=Status.UNREACHABLE if refused else Status.OK,
        message=message,
        unreachable_nodes=sorted(refused),
        iterations=total,
        node_iterations=node_steps,
        info={
            "options": asdict(opts),
            "euler_steps": total,
            "refused_nodes": {str(k): v for k, v in sorted(refused.items())},
        },
    )


def _normalise(e: np.ndarray, arm: Arm, mode: str, amax: float) -> np.ndarray:
    """Map ``alpha < 0`` to ``(beta + pi, -alpha)``, wrap beta, and apply the limit mode."""
    pairs = e.reshape(-1, 2).copy()
    neg = pairs[:, 1] < 0
    pairs[neg, 0] += math.pi
    pairs[neg, 1] *= -1
    pairs[:, 0] = math.pi - np.mod(math.pi - pairs[:, 0], 2 * math.pi)  # (-pi, pi]
    if mode == "relaxed":
        pairs[:, 1] = np.minimum(pairs[:, 1], amax)
    elif mode == "box":
        act = np.clip(equivalent_to_active(pairs[:, 0], pairs[:, 1]), -arm.joint_limit, arm.joint_limit)
        beta, alpha = active_to_equivalent(act)
        pairs = np.stack([beta, alpha], axis=-1)
    return pairs.reshape(-1)


def prepare_rr(problem: Problem, opts: RROptions) -> None:
    """Build the equivalent Jacobian of ``problem.arm`` (once per arm and process)."""
    _model(problem.arm)
