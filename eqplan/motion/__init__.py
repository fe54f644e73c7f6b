"""What the robot executes: the timed motion from the start through every node (ARM.md section 8).

The pipeline, one module per stage:

1. the geometric path (:mod:`.path`): the approach from the start
   configuration to the first node (the straight line in active angles), then
   the task through every node, each a shape-preserving Hermite curve that
   never leaves the box its waypoints span;
2. its timing (:mod:`.timing`): the approach always as fast as the limits
   allow (toppra, checked and corrected between its grid points), ending at
   rest at the first node (with task timing, stretched onto the sample grid:
   less than one period slower); the task at its own node times (``timing =
   "task"``, stretched by the factor that the limits need, if any) or as
   fast as the limits allow (``"fastest"``), from rest to rest;
3. the samples the controller consumes (:func:`build_motion`): one row every
   ``control_period`` from ``t = 0``, plus a row at each node's time (a grid
   row closer than 5 % of a period to a node's time gives way to it), the
   rates, and the cable displacements and speeds when the arm has cables.

:func:`check_motion` measures what ARM.md promises on the samples themselves
(the finite differences of consecutive rows against the limits, the box, the
node rows); :func:`eqplan.retime` times a planned trajectory again.
"""

from __future__ import annotations

from ..lazy import lazy_exports

# imported on first use (PEP 562): a problem file's settings (.settings) load without the timing's
# modules, so that a bad file is refused at once
_EXPORTS = {
    "TIMINGS": ".settings",
    "MotionSettings": ".settings",
    "Motion": ".samples",
    "build_motion": ".samples",
    "check_motion": ".samples",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
