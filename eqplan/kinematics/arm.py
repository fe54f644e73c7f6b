"""The arm: its parameters, its two kinematic models and their Jacobians.

An :class:`Arm` evaluates

* :meth:`Arm.fk`, the equivalent arm (closed-form segments, 2N small
  transforms), and
* :meth:`Arm.fk_chain`, the original 2*N*n-axis chain,

on one configuration or a batch, both from CasADi expressions, so that
Jacobians come from automatic differentiation.  Active angles are arrays of
shape (..., N, 2): ``active[..., i, 0]`` is ``pitch_{i+1}``, ``active[..., i, 1]``
is ``yaw_{i+1}``, in [rad].  The flat vector used by the solvers is
``active.reshape(-1)``: ``(pitch_1, yaw_1, pitch_2, yaw_2, ...)``.
"""

from __future__ import annotations

import logging
import os
import threading
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import InputError
from .chain import chain_frames
from .coordinates import equivalent_to_active, relaxed_alpha_max
from .equivalent import arm_frames
from .evaluate import BatchFunction, FastFunction, compiled
from .limits import BoxLimit, RelaxedLimit
from .rotations import CASADI, qmatrix

_SHARED: dict[tuple, object] = {}
#: Held while a model is built: two threads asking for the same model build it once.
#: Re-entrant, since a model's build asks for the models it is made of.
_BUILD_LOCK = threading.RLock()


def shared(arm: Arm, name: str, build):
    """``build(arm)``, built once per process for all arms equal to ``arm``, cached under ``name``.

    Thread-safe: the lookup takes no lock; a missing model is built under
    :data:`_BUILD_LOCK`, so concurrent first calls build it once.
    """
    key = (arm, name)
    try:
        return _SHARED[key]
    except KeyError:
        pass
    with _BUILD_LOCK:
        if key not in _SHARED:
            _SHARED[key] = build(arm)
        return _SHARED[key]


def shared_compiled(arm: Arm, name: str, build, failure: str, logger: logging.Logger):
    """:func:`shared` ``build(arm)`` of compiled code, or None: with ``EQPLAN_NO_JIT`` set, or when the build
    fails (no compiler, a compiler error, a library that does not load), warned on ``logger`` as
    ``failure`` (what could not be compiled and what the caller does instead) with the error's message;
    None is then kept for this arm and process."""
    if os.environ.get("EQPLAN_NO_JIT"):
        return None

    def attempt(arm):
        try:
            return build(arm)
        except (RuntimeError, OSError) as exc:
            logger.warning("%s: %s", failure, exc)
            return None

    return shared(arm, name, attempt)


class shared_property:
    """Like ``functools.cached_property``, but one value for all *equal* arms.

    Models are built from an arm's parameters alone, and problem files create
    a new :class:`Arm` each time: keying the cache on the parameters means that
    the CasADi functions (and their compiled code) are built once per process.
    """

    def __init__(self, build):
        self.build = build
        self.name = build.__name__
        self.__doc__ = build.__doc__

    def __get__(self, arm, owner=None):
        if arm is None:
            return self
        return shared(arm, self.name, self.build)


def _frame(rot, pos) -> ca.SX:
    """4x4 SX homogeneous transform from nested-row rotation and a 3-tuple."""
    rows = [ca.horzcat(*rot[i], pos[i]) for i in range(3)]
    return ca.vertcat(*rows, ca.SX([[0, 0, 0, 1]]))


def angular_jacobian(rot: ca.SX, q: ca.SX) -> ca.SX:
    """3 x len(q) Jacobian of the angular velocity (base frame) of the rotation ``rot(q)``.

    Column ``k`` is ``vee(dR/dq_k R^T)``.
    """
    cols = []
    for k in range(q.numel()):
        dr = ca.jacobian(rot, q[k])
        dr = ca.reshape(dr, 3, 3)
        w = dr @ rot.T
        cols.append(ca.vertcat(w[2, 1], w[0, 2], w[1, 0]))
    return ca.horzcat(*cols)


@dataclass(frozen=True)
class Arm:
    """A cable-driven segmented arm of ``segments`` x ``joints_per_segment`` universal joints."""

    segments: int
    """N, number of segments (>= 1)."""
    joints_per_segment: int
    """n, universal joints per segment (>= 1), all coupled to the first."""
    link_lengths: tuple[float, ...]
    """L_i for each segment in [m]."""
    joint_limit: float
    """Hardware box on every active pitch and yaw in [rad]."""

    def __post_init__(self):
        if int(self.segments) != self.segments or self.segments < 1:
            raise InputError(f"segments must be an integer >= 1, got {self.segments!r}")
        if int(self.joints_per_segment) != self.joints_per_segment or self.joints_per_segment < 1:
            raise InputError(f"joints_per_segment must be an integer >= 1, got {self.joints_per_segment!r}")
        lengths = tuple(float(x) for x in self.link_lengths)
        if len(lengths) != self.segments or not all(np.isfinite(x) and x > 0 for x in lengths):
            raise InputError(f"link_lengths must be {self.segments} positive lengths, got {lengths}")
        if not 0 < self.joint_limit < np.pi / 2:
            raise InputError(f"joint_limit must be in (0, pi/2) rad, got {self.joint_limit!r}")
        object.__setattr__(self, "link_lengths", lengths)

    # ----------------------------------------------------------------- facts
    @property
    def dof(self) -> int:
        """Degrees of freedom, 2N (the active angles)."""
        return 2 * self.segments

    @property
    def axes(self) -> int:
        """Revolute axes of the real chain, 2*N*n."""
        return 2 * self.segments * self.joints_per_segment

    @property
    def length(self) -> float:
        """Length of the straight arm in [m]: ``n * sum(L_i)``."""
        return self.joints_per_segment * sum(self.link_lengths)

    @property
    def box(self) -> BoxLimit:
        """The robot's hardware limits."""
        return BoxLimit(self.joint_limit)

    @property
    def relaxed(self) -> RelaxedLimit:
        """The paper's relaxed limit (eq. 29)."""
        return RelaxedLimit(relaxed_alpha_max(self.joint_limit))

    def describe(self) -> str:
        """One line for humans."""
        lengths = sorted(set(self.link_lengths))
        lstr = f"{lengths[0]:g} m" if len(lengths) == 1 else f"{list(self.link_lengths)} m"
        return (
            f"{self.segments} segments x {self.joints_per_segment} universal joints, links {lstr}, "
            f"{self.axes} axes, {self.dof} DOF, box +/-{np.degrees(self.joint_limit):g} deg, "
            f"length {self.length:g} m"
        )

    # ---------------------------------------------------------- symbolics
    @shared_property
    def q_sym(self) -> ca.SX:
        """Flat symbolic active vector ``(pitch_1, yaw_1, ...)``, 2N x 1."""
        return ca.SX.sym("q", self.dof)

    def _pitch_yaw(self, q):
        return [q[2 * i] for i in range(self.segments)], [q[2 * i + 1] for i in range(self.segments)]

    def segment_frames_sym(self, q: ca.SX) -> list[ca.SX]:
        """4x4 SX frame of every segment end (equivalent model) for the flat ``q``."""
        pitch, yaw = self._pitch_yaw(q)
        frames = arm_frames(pitch, yaw, self.joints_per_segment, self.link_lengths, CASADI)
        return [_frame(qmatrix(quat), pos) for quat, pos in frames]

    def tip_sym(self, q: ca.SX) -> ca.SX:
        """4x4 SX tip frame of the equivalent model."""
        return self.segment_frames_sym(q)[-1]

    def chain_frames_sym(self, q: ca.SX) -> list[tuple[str, int, int, ca.SX]]:
        """Every joint and link-tip frame of the 2Nn-axis chain, see :func:`.chain.chain_frames`."""
        pitch, yaw = self._pitch_yaw(q)
        frames = chain_frames(pitch, yaw, self.joints_per_segment, self.link_lengths, CASADI)
        return [(kind, i, j, _frame(r, p)) for kind, i, j, r, p in frames]

    def chain_tip_sym(self, q: ca.SX) -> ca.SX:
        """4x4 SX tip frame of the 2Nn-axis chain."""
        return self.chain_frames_sym(q)[-1][3]

    def equivalent_sym(self) -> tuple[ca.SX, ca.SX]:
        """Flat symbolic paper coordinates ``(beta_1, alpha_1, ...)`` and the active vector they map to."""
        e = ca.SX.sym("e", self.dof)
        pairs = [equivalent_to_active(e[2 * i], e[2 * i + 1], CASADI) for i in range(self.segments)]
        return e, ca.vertcat(*[v for pair in pairs for v in pair])

    # ----------------------------------------------------------- functions
    @shared_property
    def fk_function(self) -> ca.Function:
        """CasADi Function ``q (2N) -> tip frame (4x4)``, equivalent model."""
        return ca.Function("fk_eq", [self.q_sym], [self.tip_sym(self.q_sym)], ["q"], ["T"])

    @shared_property
    def chain_function(self) -> ca.Function:
        """CasADi Function ``q (2N) -> tip frame (4x4)``, 2Nn-axis chain."""
        return ca.Function("fk_chain", [self.q_sym], [self.chain_tip_sym(self.q_sym)], ["q"], ["T"])

    @shared_property
    def jacobian_function(self) -> ca.Function:
        """CasADi Function ``q -> (p (3), R (3x3), Jp (3 x 2N), Jw (3 x 2N))`` of the equivalent model.

        ``Jp = dp/dq`` [m/rad]; ``Jw`` maps joint rates to the tip's angular
        velocity in the base frame [1] (so ``da/dq = -skew(a) Jw`` for the tip axis ``a``).
        """
        q = self.q_sym
        t = self.tip_sym(q)
        p, r = t[:3, 3], t[:3, :3]
        jp = ca.jacobian(p, q)
        jw = angular_jacobian(r, q)
        return ca.Function("tip_jacobian", [q], [p, r, ca.densify(jp), ca.densify(jw)], ["q"], ["p", "R", "Jp", "Jw"])

    @shared_property
    def paper_jacobian_function(self) -> ca.Function:
        """CasADi Function ``e (2N) -> (p (3), a (3), J_Eq (6 x 2N))``, paper eqs. 6-12.

        ``e = (beta_1, alpha_1, ...)`` [rad], the paper's equivalent angles; rows
        0-2 of ``J_Eq`` map ``de/dt`` to the tip's linear velocity [m/s], rows 3-5
        to its angular velocity [rad/s].  Singular at ``alpha_i = 0``, where
        ``beta_i`` has no effect (the paper's coordinates, used by ``rr``).
        """
        e, q = self.equivalent_sym()
        t = ca.substitute(self.tip_sym(self.q_sym), self.q_sym, q)
        p, r = t[:3, 3], t[:3, :3]
        jac = ca.vertcat(ca.jacobian(p, e), angular_jacobian(r, e))
        return ca.Function("paper_jacobian", [e], [p, r[:, 2], ca.densify(jac)])

    @shared_property
    def chain_centres_function(self) -> ca.Function:
        """CasADi Function ``q (2N) -> (3, N n + 1)`` joint centres through the 2Nn-axis chain: the base
        origin, then the tip of every link (ARM.md section 7's body), for verification."""
        links = [t[:3, 3] for kind, _, _, t in self.chain_frames_sym(self.q_sym) if kind == "link"]
        return ca.Function("chain_centres", [self.q_sym], [ca.horzcat(ca.SX.zeros(3, 1), *links)])

    @shared_property
    def _batch_chain_centres(self) -> BatchFunction:
        return BatchFunction(self.chain_centres_function, compile_one=True)

    @shared_property
    def _fast_fk(self) -> FastFunction:
        return FastFunction(self.fk_function)

    @shared_property
    def _fast_chain(self) -> FastFunction:
        return FastFunction(self.chain_function)

    @shared_property
    def _batch_fk(self) -> BatchFunction:
        return BatchFunction(self.fk_function)

    @shared_property
    def _batch_chain(self) -> BatchFunction:
        return BatchFunction(self.chain_function)

    @shared_property
    def _fast_jacobian(self) -> FastFunction:
        return FastFunction(compiled(self.jacobian_function))

    # ------------------------------------------------------------ numerics
    def _flat(self, active) -> tuple[np.ndarray, tuple[int, ...]]:
        a = np.asarray(active, dtype=float)
        if a.shape[-2:] != (self.segments, 2):
            raise InputError(f"active angles must have shape (..., {self.segments}, 2), got {a.shape}")
        return a.reshape(-1, self.dof), a.shape[:-2]

    def _eval_frames(self, one: FastFunction, many: BatchFunction, active) -> np.ndarray:
        flat, lead = self._flat(active)
        if flat.shape[0] == 1:
            out = one(flat[0])[0].reshape(1, 4, 4, order="F").copy()
        else:
            out = many(flat).reshape(-1, 4, 4, order="F")
        return out.reshape(*lead, 4, 4)

    def fk(self, active) -> np.ndarray:
        """Tip frames (..., 4, 4) of the equivalent model for active angles (..., N, 2) [rad]."""
        return self._eval_frames(self._fast_fk, self._batch_fk, active)

    def fk_chain(self, active) -> np.ndarray:
        """Tip frames (..., 4, 4) through the 2Nn-axis chain for active angles (..., N, 2) [rad]."""
        return self._eval_frames(self._fast_chain, self._batch_chain, active)

    def tip_jacobian(self, active) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(p, R, Jp, Jw)`` at one configuration (N, 2) [rad]; see :attr:`jacobian_function`."""
        flat, lead = self._flat(active)
        if lead != ():
            raise InputError("tip_jacobian takes one configuration of shape (N, 2)")
        p, r, jp, jw = (v.copy() for v in self._fast_jacobian(flat[0]))
        return p, r.reshape(3, 3, order="F"), jp.reshape(3, -1, order="F"), jw.reshape(3, -1, order="F")

    def chain_centres(self, active) -> np.ndarray:
        """Joint centres (..., N n + 1, 3) [m] through the 2Nn-axis chain for active angles (..., N, 2)
        [rad]: the base origin, then every link's tip.  Many configurations in one compiled call."""
        flat, lead = self._flat(active)
        out = self._batch_chain_centres(flat).reshape(-1, self.segments * self.joints_per_segment + 1, 3)
        return out.reshape(*lead, *out.shape[1:])

    def chain_frames(self, active) -> list[tuple[str, int, int, np.ndarray]]:
        """Every joint and link-tip frame of the 2Nn-axis chain at one configuration (N, 2) [rad].

        Returns ``[(kind, segment, joint, T (4x4)), ...]`` base to tip; see
        :func:`.chain.chain_frames` for the kinds.  For plots and exports.
        """
        flat, lead = self._flat(active)
        if lead != ():
            raise InputError("chain_frames takes one configuration of shape (N, 2)")
        frames = self._chain_frames_function(flat[0])
        return [(kind, i, j, np.asarray(frames[k])) for k, (kind, i, j) in enumerate(self._chain_frame_labels)]

    @shared_property
    def _chain_frame_labels(self) -> list[tuple[str, int, int]]:
        return [(kind, i, j) for kind, i, j, _ in self.chain_frames_sym(self.q_sym)]

    @shared_property
    def _chain_frames_function(self) -> ca.Function:
        frames = [t for *_, t in self.chain_frames_sym(self.q_sym)]
        return ca.Function("chain_frames", [self.q_sym], frames)
