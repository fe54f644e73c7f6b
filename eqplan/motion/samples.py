"""Stage 3 of :mod:`eqplan.motion`: the samples the controller consumes (:func:`build_motion`), and
:func:`check_motion`, which measures what ARM.md promises on them (see the package's docstring)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..kinematics.cables import cable_model
from .connections import expand
from .settings import MotionSettings
from .timing import MotionError, check_samples, time_optimal, time_task

#: A grid row closer than this fraction of a control period to a node's time gives way to the node's row.
MERGE = 0.05


@dataclass
class Motion:
    """The samples of a timed motion; angles flat per row as ``(N, 2)`` like :attr:`Trajectory.active`."""

    t: np.ndarray
    """(S,) sample times [s], from 0."""
    phase: np.ndarray
    """(S,) ``"approach"`` until the first node, then ``"task"``."""
    active: np.ndarray
    """(S, N, 2) active angles [rad]."""
    rates: np.ndarray
    """(S, N, 2) their rates [rad/s]."""
    accelerations: np.ndarray
    """(S, N, 2) their accelerations [rad/s^2] (of the timed curve; not written to motion.csv)."""
    node_rows: np.ndarray
    """(nodes,) the row of each node."""
    settings: MotionSettings
    status: str
    """``ok``, or ``too_fast``: the task's node times break a limit; the motion is slowed by ``slowdown``."""
    slowdown: float
    """Factor by which the task's node times were stretched (1 with ``timing = "fastest"``)."""
    cables: np.ndarray | None = None
    """(S, N m) cable displacements [m], or None without ``[cables]``."""
    cable_rates: np.ndarray | None = None
    """(S, N m) cable speeds [m/s]."""
    cable_names: list[str] = field(default_factory=list)
    cable_speed_limit: float | None = None
    """The cables' speed limit [m/s], if any."""
    clearance_m: np.ndarray | None = None
    """(S,) clearance of each sample on the chain [m], with a scene (ARM.md section 7)."""
    tensions: np.ndarray | None = None
    """(S, N m) the quasi-static cable tensions of each sample [N], with masses (ARM.md section 10)."""
    holdable: np.ndarray | None = None
    """(S,) whether each sample's tensions keep ``[min_tension, max_tension]``."""
    nearest: list | None = None
    """(S,) the pair that sets each sample's clearance."""
    info: dict[str, Any] = field(default_factory=dict)
    """Durations and the measured largest rates (see :func:`check_motion`)."""

    @property
    def node_times(self) -> np.ndarray:
        """(nodes,) the time at which each node is passed [s]."""
        return self.t[self.node_rows]

    @property
    def duration(self) -> float:
        return float(self.t[-1])


def _sample_times(total: float, period: float, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Grid times every ``period`` up to ``total`` merged with the node times; (times, node rows)."""
    count = int(math.floor(total / period + 1e-9))
    grid = np.arange(count + 1) * period
    if total - grid[-1] > MERGE * period:
        grid = np.append(grid, total)
    elif count:
        grid[-1] = total  # the last grid row, within 5 % of a period of the end, becomes the end
    elif total > 0:
        grid = np.array([0.0, total])
    keep = np.ones(len(grid), dtype=bool)
    pos = np.clip(np.searchsorted(grid, nodes), 1, len(grid) - 1)
    near = np.concatenate([pos - 1, pos])  # the grid rows on either side of each node
    keep[near[np.abs(grid[near] - np.concatenate([nodes, nodes])) < MERGE * period]] = False
    keep[0] = True  # the motion starts at t = 0 whatever the first node's time
    times = np.union1d(grid[keep], nodes)
    return times, np.searchsorted(times, nodes)


def build_motion(
    problem, active: np.ndarray, settings: MotionSettings | None = None, approach=None, connections=None
) -> Motion:
    """The motion of the node configurations ``active`` (nodes, N, 2) [rad] of ``problem``.

    settings: the limits and timing (default: the problem's ``[motion]``);
    approach: waypoints (K, N, 2) of a geometric path from the start to the
    first node, joined by straight lines (default: the straight line between
    them); each line is timed from rest to rest, so that the motion stays on
    the lines that were checked for collisions; connections: ``{k: (V, 2N)}``,
    waypoints that the task passes between node ``k`` and node ``k + 1``
    (:mod:`.connections`).
    """
    settings = settings or problem.motion
    arm = problem.arm
    cables = None if problem.cables is None else cable_model(arm, problem.cables)
    nodes = np.asarray(active, dtype=float).reshape(len(active), -1)
    start = problem.start.reshape(-1).astype(float)
    way = np.vstack([start, nodes[0]]) if approach is None else np.asarray(approach, dtype=float).reshape(-1, arm.dof)
    try:
        return _build_motion(problem, arm, cables, nodes, way, settings, approach, connections)
    except MotionError as exc:
        if problem.path is None:
            raise
        raise MotionError(f"{problem.path}: {exc}") from exc


def _build_motion(problem, arm, cables, nodes, way, settings, approach, connections) -> Motion:
    period = settings.control_period
    # --- timing: the approach (as fast as the limits allow), then the task
    # with "fastest" the approach's samples are the motion's first (see time_optimal's sampled_from)
    sampled = 0.0 if settings.timing == "fastest" else None
    app = time_optimal(way, settings, cables, arm.joint_limit, stops=approach is not None, sampled_from=sampled)
    t_app, stretch = app.duration, 1.0
    if settings.timing == "task" and app.duration > 0:
        # onto the sample grid, so that with a node time that is a multiple of the period every
        # node falls on a sample (slower by less than one period: every limit still held)
        t_app = math.ceil(app.duration / period - 1e-9) * period
        stretch = t_app / app.duration
    if settings.timing == "task":
        task = time_task(nodes, problem.node_time, settings, cables, connections)
    else:
        through, _, index = expand(nodes, connections)
        task = time_optimal(through, settings, cables, arm.joint_limit, sampled_from=t_app)
        task.passes = task.passes[index]
    total = t_app + task.duration

    # --- samples
    check_samples(total, period)
    times, node_rows = _sample_times(total, period, t_app + task.passes)
    q, dq, ddq = (np.empty((len(times), arm.dof)) for _ in range(3))
    in_app = times < t_app
    if in_app.any():
        qa, va, aa = app.evaluate(times[in_app] / stretch)
        q[in_app], dq[in_app], ddq[in_app] = qa, va / stretch, aa / stretch**2
    q[~in_app], dq[~in_app], ddq[~in_app] = task.evaluate(np.maximum(times[~in_app] - t_app, 0.0))
    lim = arm.joint_limit
    if np.abs(way).max() <= lim and np.abs(nodes).max() <= lim:
        # the curves stay in the box their waypoints span; this removes the last bit of round-off
        np.clip(q, -lim, lim, out=q)
    q[node_rows] = nodes  # the nodes exactly, not to round-off
    dq[0] = 0.0  # at rest at the start and the end
    dq[-1] = 0.0
    phase = np.where(in_app, "approach", "task")
    slow = task.slowdown if settings.timing == "task" else 1.0
    motion = Motion(
        t=times,
        phase=phase,
        active=q.reshape(len(times), -1, 2),
        rates=dq.reshape(len(times), -1, 2),
        accelerations=ddq.reshape(len(times), -1, 2),
        node_rows=node_rows,
        settings=settings,
        status="too_fast" if slow > 1 + 1e-6 else "ok",
        slowdown=float(slow) if slow > 1 + 1e-6 else 1.0,
    )
    if cables is not None:
        disp, rate, _ = cables.along(q, dq, np.zeros_like(dq))
        motion.cables, motion.cable_rates = disp, rate
        motion.cable_names = problem.cables.names(arm.segments)
        motion.cable_speed_limit = problem.cables.max_speed
    from ..scene import checks_anything
    from ..statics import statics_model

    statics = statics_model(problem)
    if statics is not None:
        dist = statics.distribute(q)
        motion.tensions, motion.holdable = dist.tensions, dist.feasible
    if checks_anything(problem.scene, arm):
        from ..verify import body_clearances

        motion.nearest = body_clearances(arm, problem.scene, motion.active)
        motion.clearance_m = np.array([n.clearance for n in motion.nearest])
    motion.info = {
        "timing": settings.timing,
        "duration_s": float(total),
        "approach_duration_s": float(t_app),
        "task_duration_s": float(task.duration),
        "slowdown_factor": motion.slowdown,
        "approach_toppra_correction": float(app.slowdown),
        "samples": len(times),
        "control_period_s": period,
        "max_velocity_deg_s": math.degrees(settings.max_velocity),
        "max_acceleration_deg_s2": math.degrees(settings.max_acceleration),
        "max_cable_speed_m_s": None if problem.cables is None else problem.cables.max_speed,
        **check_motion(motion, arm, nodes),
    }
    return motion


def check_motion(motion: Motion, arm, nodes: np.ndarray | None = None) -> dict[str, float]:
    """What ARM.md section 8 asks of the samples, measured on them.

    Returns the largest finite-difference velocity and acceleration of
    consecutive rows over their limits (``*_ratio``, at most 1 + 1e-6 when
    held), the cable speeds' (finite differences and rates), the box excess
    [rad], the largest distance of a node row from its node [rad], and the
    rates at the first and last row.
    """
    t = motion.t
    q = motion.active.reshape(len(t), -1)
    s = motion.settings
    out: dict[str, float] = {}
    if len(t) > 1:
        h = np.diff(t)
        v = np.diff(q, axis=0) / h[:, None]
        out["fd_velocity_ratio"] = float(np.abs(v).max() / s.max_velocity)
        if len(t) > 2:
            a = 2 * np.diff(v, axis=0) / (h[:-1] + h[1:])[:, None]
            out["fd_acceleration_ratio"] = float(np.abs(a).max() / s.max_acceleration)
        out["rate_ratio"] = float(np.abs(motion.rates).max() / s.max_velocity)
        if motion.cables is not None:
            limit = motion.cable_speed_limit
            if limit is not None:
                fd = np.diff(motion.cables, axis=0) / h[:, None]
                out["fd_cable_speed_ratio"] = float(np.abs(fd).max() / limit)
                out["cable_rate_ratio"] = float(np.abs(motion.cable_rates).max() / limit)
    out["box_excess_rad"] = float(max(0.0, np.abs(q).max() - arm.joint_limit))
    if nodes is not None:
        out["node_row_error_rad"] = float(np.abs(q[motion.node_rows] - nodes).max())
    out["rest_at_ends_rad_s"] = float(max(np.abs(motion.rates[0]).max(), np.abs(motion.rates[-1]).max()))
    return out
