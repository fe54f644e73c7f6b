"""What every planner shares: the call shape, the outcome and the trajectory type.

A planner is a function ``plan(problem, options) -> Plan``; :func:`eqplan.solve`
times it, verifies its active angles on the 2*N*n-axis chain and returns a
:class:`Trajectory`.  Planners differ only in their options dataclass.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from ..kinematics.arm import Arm, shared
from ..kinematics.coordinates import active_to_equivalent
from ..kinematics.evaluate import HOT_FLAGS, FastFunction, compiled
from ..problem import Problem
from ..verify import Measured


class Status(enum.StrEnum):
    """Outcome of a plan."""

    OK = "ok"
    """Every node within the planner's tolerance and inside its limits."""
    INACCURATE = "inaccurate"
    """Every node planned, some outside the planner's tolerance (e.g. ``rr``'s fixed gain)."""
    UNREACHABLE = "unreachable"
    """Some node could not be reached within the limits; its residual is reported."""
    FAILED = "failed"
    """The planner broke down; ``message`` says why."""
    COLLISION = "collision"
    """Every node planned, but some node or motion sample keeps less than the scene's margin
    from an obstacle or from the arm itself (``summary["min_clearance_m"]``, measured on the chain)."""
    TENSION_INFEASIBLE = "tension_infeasible"
    """Every node planned, but some node or motion sample cannot be held by its cables within
    ``[min_tension, max_tension]`` (ARM.md section 10): ``summary["tension_infeasible_at"]`` names the first."""
    TOO_FAST = "too_fast"
    """Every node planned, but the task's node times break a rate limit: the motion is
    written slower, by ``summary["motion"]["slowdown_factor"]``."""


@dataclass
class Plan:
    """A planner's raw answer, before verification."""

    active: np.ndarray
    """(nodes, N, 2) active angles [rad]."""
    status: Status
    message: str = ""
    iterations: int = 0
    """Total solver iterations (QP solves, Euler steps or IPOPT iterations)."""
    node_iterations: np.ndarray | None = None
    """(nodes,) iterations spent on each node, where meaningful."""
    unreachable_nodes: list[int] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)
    """Planner-specific facts for the summary (options used, solver status...)."""
    approach: np.ndarray | None = None
    """(K, N, 2) waypoints [rad] of the collision-free path from the start to the first node
    (straight lines between them), or None: the straight line (no scene to avoid)."""
    connections: dict[int, np.ndarray] = field(default_factory=dict)
    """``{k: (V, N, 2)}`` [rad]: the corners of a certified connection that the task motion passes between
    node ``k`` and node ``k + 1`` (:mod:`eqplan.motion.connections`; V = 0: the straight line); empty for
    most plans."""
    misses: dict[int, np.ndarray] = field(default_factory=dict)
    """``{k: (N, 2)}`` [rad]: where the search for each unreachable node ``k`` ended, when ``active`` holds
    another configuration there (``qp`` in a scene holds such a node at the last one reached; the nodes that
    :func:`eqplan.planners.approach.check_path` holds, listed as unreachable, keep their planned
    configuration here)."""


@dataclass
class Trajectory:
    """A verified plan: what users and the result files get."""

    problem: Problem
    planner: str
    plan: Plan
    measured: Measured
    solve_time_s: float
    """Wall time of the planner in [s], verification excluded."""
    tolerance: tuple[float, float]
    """(position [m], direction [deg]) the status was judged against."""
    motion: Any = None
    """The timed motion (:class:`eqplan.motion.Motion`): what the robot executes."""
    motion_time_s: float = 0.0
    """Wall time of computing the motion in [s]."""
    label: str = ""
    """What a comparison calls this run (e.g. ``qp-blind``); the planner's name when empty."""

    @property
    def name(self) -> str:
        """:attr:`label`, or the planner's name."""
        return self.label or self.planner

    @property
    def active(self) -> np.ndarray:
        """(nodes, N, 2) active angles [rad]: ``[..., 0]`` pitch, ``[..., 1]`` yaw."""
        return self.plan.active

    @property
    def status(self) -> Status:
        """The plan's status; when the plan is ok: ``collision`` when a node or a motion sample keeps
        less than the margin, else ``too_fast`` when its motion had to be slowed."""
        if self.plan.status is not Status.OK:
            return self.plan.status
        margin = None if self.problem.scene is None else self.problem.scene.margin
        if self.measured.clearance_m is not None and self.measured.clearance_m.min() < margin:
            return Status.COLLISION
        motion = self.motion
        if motion is not None and motion.clearance_m is not None and motion.clearance_m.min() < margin:
            return Status.COLLISION
        if self.unholdable_at is not None:
            return Status.TENSION_INFEASIBLE
        if motion is not None and motion.status == "too_fast":
            return Status.TOO_FAST
        return self.plan.status

    @property
    def unholdable_at(self) -> str | None:
        """The first node, else the first motion row, that the cables cannot hold (ARM.md section 10),
        or None when every one can (or the arm has no statics)."""
        held = self.measured.holdable
        if held is not None and not held.all():
            return f"node {int(np.flatnonzero(~held)[0])}"
        m = self.motion
        if m is not None and m.holdable is not None and not m.holdable.all():
            j = int(np.flatnonzero(~m.holdable)[0])
            return f"motion t = {m.t[j]:.4g} s (row {j})"
        return None

    @property
    def approach(self) -> np.ndarray:
        """(K, N, 2) waypoints [rad] of the path from the start to the first node, joined by straight
        lines in the active angles: the start, then the first node last (ARM.md section 8's approach)."""
        if self.plan.approach is not None:
            return self.plan.approach
        return np.stack([self.problem.start, self.active[0]])

    @property
    def cables(self) -> np.ndarray | None:
        """(nodes, N m) cable displacements at the nodes [m], or None when the arm has no cables."""
        if self.problem.cables is None:
            return None
        from ..kinematics.cables import cable_model

        model = cable_model(self.problem.arm, self.problem.cables)
        q = self.active.reshape(len(self.active), -1)
        return model.along(q, np.zeros_like(q), np.zeros_like(q))[0]

    @property
    def equivalent(self) -> tuple[np.ndarray, np.ndarray]:
        """``(beta, alpha)``, each (nodes, N) [rad], see :mod:`eqplan.kinematics.coordinates`."""
        return active_to_equivalent(self.active)

    @property
    def summary(self) -> dict[str, Any]:
        """The content of ``summary.json`` (ARM.md section 5 and more)."""
        m, p = self.measured, self.problem
        return {
            "planner": self.planner,
            "status": self.status.value,
            "message": self.plan.message,
            "problem": str(p.path) if p.path is not None else p.name,
            "problem_name": p.name,
            "arm": p.arm.describe(),
            "nodes": int(p.targets.nodes),
            "max_pos_err_m": float(m.pos_err_m.max()),
            "median_pos_err_m": float(np.median(m.pos_err_m)),
            "max_dir_err_deg": float(m.dir_err_deg.max()),
            "median_dir_err_deg": float(np.median(m.dir_err_deg)),
            "max_limit_violation_deg": float(m.box_violation_deg.max()),
            "max_relaxed_violation_deg": float(m.relaxed_violation_deg.max()),
            "constraint_violations": {
                name: {"max": float(v.max()), "unit": m.violation_units[name]} for name, v in m.violations.items()
            },
            "max_active_deg": float(np.degrees(np.abs(self.active)).max()),
            "tolerance_pos_m": self.tolerance[0],
            "tolerance_dir_deg": self.tolerance[1],
            "solve_time_s": self.solve_time_s,
            "iterations": int(self.plan.iterations),
            "unreachable_nodes": list(self.plan.unreachable_nodes),
            "joint_path_length_rad": float(
                np.linalg.norm(np.diff(self.active.reshape(len(self.active), -1), axis=0), axis=1).sum()
            ),
            "max_joint_step_deg": float(np.degrees(np.abs(np.diff(self.active, axis=0))).max())
            if len(self.active) > 1
            else 0.0,
            "errors_measured_on": f"{p.arm.axes}-axis chain",
            **self.plan.info,
            **(
                {}
                if self.motion is None
                else {"motion": {"status": self.motion.status, **self.motion.info}, "motion_time_s": self.motion_time_s}
            ),
            **self._clearance_summary(),
            **self._tension_summary(),
        }

    def _tension_summary(self) -> dict[str, Any]:
        """``max_tension_N`` and ``min_tension_N`` over every node and motion row (ARM.md section 10)."""
        t = self.measured.tensions
        if t is None:
            return {}
        rows = [t] + ([] if self.motion is None or self.motion.tensions is None else [self.motion.tensions])
        every = np.vstack(rows)
        c = self.problem.cables
        out = {
            "max_tension_N": float(every.max()),
            "min_tension_N": float(every.min()),
            "max_tension_nodes_N": float(t.max()),
            "tension_bounds_N": [c.min_tension, c.max_tension],
            "tension_infeasible_at": self.unholdable_at,
        }
        if self.motion is not None and self.motion.tensions is not None:
            out["max_tension_motion_N"] = float(self.motion.tensions.max())
        return out

    def _clearance_summary(self) -> dict[str, Any]:
        """``min_clearance_m`` over every node and every motion sample (ARM.md section 7), and where."""
        m, scene = self.measured, self.problem.scene
        if m.clearance_m is None:
            return {}
        k = int(np.argmin(m.clearance_m))
        out = {
            "min_clearance_m": float(m.clearance_m[k]),
            "min_clearance_nodes_m": float(m.clearance_m[k]),
            "min_clearance_at": f"node {k}: link {m.nearest[k].link} and {m.nearest[k].other}",
            "margin_m": scene.margin,
            "nodes_below_margin": [int(i) for i in np.flatnonzero(m.clearance_m < scene.margin)],
        }
        if self.motion is not None and self.motion.clearance_m is not None:
            j = int(np.argmin(self.motion.clearance_m))
            out["min_clearance_motion_m"] = float(self.motion.clearance_m[j])
            if self.motion.clearance_m[j] < out["min_clearance_m"]:
                near = self.motion.nearest[j]
                out["min_clearance_m"] = float(self.motion.clearance_m[j])
                out["min_clearance_at"] = f"motion t = {self.motion.t[j]:.4g} s: link {near.link} and {near.other}"
        return out


class TipModel:
    """The tip task at one configuration, in one compiled call.

    ``__call__(q, p_t, a_t)`` with the flat active vector ``q`` (2N) [rad] and
    a target (position [m], unit direction) returns a :class:`TipState` of the
    equivalent model (exact).  The residual is ``r = (p - p_t, a - a_t)``, whose
    squared norm is the Gauss-Newton cost; ``dir_err`` is
    ``atan2(|a x a_t|, a . a_t)`` [rad].

    Every output is one slice of a single output vector: a call is one
    compiled evaluation into the calling thread's buffer and one copy, and the
    state's arrays are views of that copy.  Thread-safe.
    """

    def __init__(self, arm: Arm):
        q = arm.q_sym
        pt, at = ca.SX.sym("p_t", 3), ca.SX.sym("a_t", 3)
        t = arm.tip_sym(q)
        p, a = t[:3, 3], t[:3, 2]
        r = ca.vertcat(p - pt, a - at)
        j = ca.densify(ca.jacobian(r, q))
        errs = ca.vertcat(ca.norm_2(p - pt), ca.atan2(ca.norm_2(ca.cross(a, at)), ca.dot(a, at)), ca.dot(r, r))
        parts = [p, a, r, ca.vec(j), ca.vec(ca.densify(j.T @ j)), j.T @ r, errs]
        self.function = ca.Function("tip_task", [q, pt, at], [ca.vertcat(*parts)])
        self._fast = FastFunction(compiled(self.function, HOT_FLAGS))
        n = self.dof = arm.dof
        sizes = [3, 3, 6, 6 * n, n * n, n, 3]
        self._cuts = [int(c) for c in np.cumsum([0, *sizes])]

    def __call__(self, q: np.ndarray, p_t: np.ndarray, a_t: np.ndarray) -> TipState:
        return TipState(self._fast(q, p_t, a_t)[0].copy(), self.dof, self._cuts)


class TipState:
    """The tip task at one configuration (see :class:`TipModel`).

    The three errors are plain floats; the arrays are views of the one
    output vector, made when first asked for (a Gauss-Newton step reads only
    some of them).
    """

    __slots__ = ("_v", "_n", "_cuts", "pos_err", "dir_err", "cost")

    def __init__(self, v: np.ndarray, n: int, cuts):
        self._v, self._n, self._cuts = v, n, cuts
        self.pos_err, self.dir_err, self.cost = v[-3:].tolist()
        """``|p - p_t|`` [m]; the angle between ``a`` and ``a_t`` [rad]; ``|r|^2``."""

    @property
    def p(self) -> np.ndarray:
        """(3,) tip position [m]."""
        return self._v[0:3]

    @property
    def a(self) -> np.ndarray:
        """(3,) tip direction (unit)."""
        return self._v[3:6]

    @property
    def r(self) -> np.ndarray:
        """(6,) residual ``(p - p_t, a - a_t)``."""
        return self._v[6:12]

    @property
    def jac(self) -> np.ndarray:
        """(6, 2N) ``dr/dq``: rows 0-2 in [m/rad], rows 3-5 in [1/rad]."""
        c = self._cuts
        return self._v[c[3] : c[4]].reshape(self._n, 6).T  # column-major nonzeros

    @property
    def jtj(self) -> np.ndarray:
        """(2N, 2N) ``J^T J`` (symmetric: either storage order)."""
        c = self._cuts
        return self._v[c[4] : c[5]].reshape(self._n, self._n)

    @property
    def jtr(self) -> np.ndarray:
        """(2N,) ``J^T r``."""
        c = self._cuts
        return self._v[c[5] : c[6]]


def tip_model(arm: Arm) -> TipModel:
    """The :class:`TipModel` of ``arm``, built once per arm and process."""
    return shared(arm, "planner_tip_model", TipModel)
