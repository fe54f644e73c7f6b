"""The scene as a constraint of ``qp``'s steps: the body keeps its clearance from obstacles and from itself.

At each Gauss-Newton step, every pair (link and obstacle, or two links at
least 3 apart) whose clearance is below ``margin + influence`` gives a hard
row of the step's QP, the clearance linearised by the envelope theorem
(:meth:`eqplan.constraints.clearance.BodyClearance.linearise`):

    -g_i . dq <= damper * (c_i(q) - margin)

(the velocity damper of the collision-avoidance literature: a step may close
at most the fraction ``damper`` of the gap to the margin, so the body slows
as it nears an obstacle and the redundancy moves it aside over several steps
and nodes, instead of running into the obstacle and stalling there).

First-order rows do not bound a large step (a link may cross a thin
obstacle between two configurations), so the *exact* clearance of the new
configuration is computed after the step, and a step that would go below the
margin is halved until it does not (or refused).  A configuration is
accepted only with its exact clearance at least the margin; the closed-form
joint centres used here equal the chain's to 1e-13 m, and every plan is
measured again on the chain afterwards.
"""

from __future__ import annotations

import numpy as np

from ..constraints.clearance import BodyClearance

#: Pairs closer than margin + this [m] get a row in each step's QP.
INFLUENCE = 0.1
#: Fraction of the gap to the margin that one step may close.
DAMPER = 0.3
#: Halvings of a step that would end below the margin before it is refused.
HALVINGS = 12


class ClearanceConstraint:
    """The rows of one step and the exact check of a configuration, for one problem's scene."""

    def __init__(self, problem):
        self.body = BodyClearance(problem)
        self.margin = problem.scene.margin
        self._last = (None, None)  # (q, (clearances, gradients)): a step's end is checked, then linearised

    def _near(self, q):
        """The clearances below ``margin + INFLUENCE`` at ``q`` and their gradients (cached for the last ``q``)."""
        last, near = self._last
        if last is None or not np.array_equal(last, q):
            self.body.checks += 1
            near = self.body.linearise(q, self.margin + INFLUENCE)
            self._last = (np.array(q, dtype=float), near)
        return near

    def with_margin(self, margin: float) -> ClearanceConstraint:
        """The same scene's constraint with another margin [m] (sharing the compiled kernels)."""
        out = object.__new__(ClearanceConstraint)
        out.body = self.body.with_margin(margin)
        out.margin = margin
        out._last = (None, None)
        return out

    @property
    def checks(self) -> int:
        return self.body.checks

    def free(self, q) -> bool:
        values, _ = self._near(q)
        return not len(values) or values.min() >= self.margin

    def rows(self, q, damper: float = DAMPER) -> tuple[np.ndarray | None, np.ndarray | None]:
        """``(G, h)`` with ``G dq <= h`` for the pairs near contact, or ``(None, None)``; ``damper``: the
        fraction of the gap to the margin that the step may close (1: the whole first-order gap)."""
        values, grads = self._near(q)
        if not len(values):
            return None, None
        return -grads, damper * (values - self.margin)

    def nearest(self, q):
        """The :class:`eqplan.scene.Nearest` pair of ``q``."""
        return self.body.minimum(q)
