"""Constraints of one node, each written once: ``lower <= g(q, q_prev) <= upper``.

``q`` is a node's flat active angles ``(pitch_1, yaw_1, ...)`` [rad] and
``q_prev`` the previous node's (for constraints that couple consecutive
nodes).  Each constraint is one module that builds a :class:`Constraint`:
its expression in CasADi and its bounds.  The planners use it as it is:

* ``qp`` linearises it at each Gauss-Newton step into rows of the step's QP,
  ``lower - g <= (dg/dq) dq <= upper - g`` (:meth:`Constraint.rows`); a
  *simple* constraint (``g = q - shift``: the box, the rate limit) becomes
  bounds on the step instead (:meth:`Constraint.bounds`);
* ``nlp`` puts ``g`` of every node, with its bounds, into the NLP (simple
  ones as bounds on the variables, or rows where they couple nodes).

The modules: :mod:`.box` (the hardware box, or the box that contains the
paper's relaxed set), :mod:`.relaxed` (paper eq. 29), :mod:`.rate` (a joint
rate limit between consecutive nodes) and :mod:`.clearance` (the body's
clearance, whose pairs near contact change with the configuration: it
gives rows and expressions for the pairs that matter,
:class:`.clearance.BodyClearance`).  :func:`node_constraints` lists those of a
planner's options.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..kinematics.evaluate import FastFunction, compiled


@dataclass(eq=False)
class Constraint:
    """``lower <= g(q, q_prev) <= upper`` at one node (flat angles [rad]; the units of ``g``'s rows)."""

    name: str
    expression: Callable[[ca.SX, ca.SX], ca.SX]
    """``g(q, q_prev)``, a CasADi expression of the node's angles (and the previous node's)."""
    lower: np.ndarray
    upper: np.ndarray
    dof: int
    coupled: bool = False
    """``g`` uses ``q_prev`` (the constraint holds between consecutive nodes, from the second on)."""
    simple: bool = False
    """``g = q - shift(q_prev)``: bounds on the angles themselves."""
    _fast: FastFunction | None = field(default=None, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def symbolic(self, q, q_prev=None):
        """``g`` of symbols (SX or MX) ``q`` and ``q_prev``."""
        return self.expression(q, q_prev if q_prev is not None else ca.DM.zeros(self.dof))

    def bounds(self, q_prev=None) -> tuple[np.ndarray, np.ndarray]:
        """A simple constraint's bounds on ``q`` itself."""
        shift = 0.0 if not self.coupled else np.asarray(q_prev, dtype=float)
        return self.lower + shift, self.upper + shift

    def _linear(self) -> FastFunction:
        if self._fast is None:
            with self._lock:
                if self._fast is None:
                    q, qp = ca.SX.sym("q", self.dof), ca.SX.sym("q_prev", self.dof)
                    g = self.expression(q, qp)
                    f = ca.Function(self.name, [q, qp], [g, ca.densify(ca.jacobian(g, q))])
                    self._fast = FastFunction(compiled(f))
        return self._fast

    def rows(self, q, q_prev=None) -> tuple[np.ndarray, np.ndarray]:
        """``(G, h)`` with ``G dq <= h``: the constraint linearised at ``q`` (both sides where finite)."""
        qp = np.zeros(self.dof) if q_prev is None else q_prev
        g, jac = self._linear()(np.asarray(q, dtype=float), np.asarray(qp, dtype=float))
        m = len(self.lower)
        jac = jac.reshape(self.dof, m).T  # column-major nonzeros of the dense Jacobian
        up, lo = np.isfinite(self.upper), np.isfinite(self.lower)
        G = np.vstack([jac[up], -jac[lo]])
        h = np.concatenate([(self.upper - g)[up], (g - self.lower)[lo]])
        return G, h


def node_constraints(arm, limits: str, max_rate: float | None = None, node_time: float = 1.0) -> list[Constraint]:
    """The constraints of a planner's options: the box (``limits="box"``) or the box around the relaxed
    set and the relaxed limit (``"relaxed"``), and the rate limit ``max_rate`` [rad/s] over ``node_time`` [s]."""
    from .box import box
    from .rate import rate
    from .relaxed import relaxed

    out = [box(arm, limits)]
    if limits == "relaxed":
        out.append(relaxed(arm))
    if max_rate is not None:
        out.append(rate(arm, max_rate * node_time))
    return out
