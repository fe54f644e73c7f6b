"""Whole-task restarts: in a scene, the nodes marched again from random configurations when the smoothed
plan still needs its task timing slowed.

``qp`` marches its nodes forward from the start, each node converged from the one before it, and
``nlp`` starts from that march.  The first node's homotopy class (the branch of the inverse kinematics
that the march follows) is therefore the one nearest the start.  In clutter that class can fail the
task even though another class follows it at the task's own pace:

* it can end at an obstacle, and the search then finds the later nodes in another class (a jump);
  :func:`.qp._one_homotopy`'s backward pass cannot remove the jump when the later class does not reach
  back to node 0 either;
* it can have to move faster than the rate limits where it passes an obstacle, and the smoothing
  (:mod:`.smoothing`) moves the nodes within their class only.

When the smoothed plan still needs slowing, :func:`restart` tries up to :data:`MARCHES` other marches.
Each starts from a random configuration in the box that keeps the margin, reaches node 0 from there by
the node search, and converges each next node from the one before it.  A march is complete when:

* every node is reached (with the clearance rows, as in the plan);
* no step between nodes is a jump (the same limit as the backward pass);
* the first node has a quick approach from the start (:func:`.approach.plan_approach` without sampling).

When none of them is complete with no slowing, up to :data:`MARCHES` more are marched **backward**: the
last node by the node search from a random configuration, each node before it converged from the one
after it.  The class a march follows is decided where it starts: a backward march's at the last node,
which reaches classes that the forward marches, decided at node 0, do not (on
``tests/data/backward_path.toml`` every complete forward march needs 7.87x slowing or more, the backward
ones 1.24-2.1x).  Its first node is where the march ends, with
or without a quick approach: when the march chosen has none, one approach is sampled for it (OMPL, as
:func:`.approach.check_path` would), and without one the best march that has a quick approach is taken.

The complete march whose timing needs the least slowing is smoothed too, when it needs no more than the
smoothed plan already (a smoothing costs seconds on a long task, and nlp's two qp seeds each pay it).
It replaces the plan when it then needs less slowing than the plan, with every straight line between
its nodes certified (:func:`.approach.failing_lines`).  The restarts stop at the first complete march
that needs no slowing.  Everything after the smoothing is unchanged: the repair of the pieces between
nodes, and the certificate of the executed motion (:func:`.approach.check_path`).

Measured on the cluttered problems of ``scripts/bench_dense_motion.py --seed 313`` (other arms,
``control_period = 0.002``): a 4x5 detour that needed 12.7x slowing (qp) and 13.5x (nlp), a 3x6 path
that needed 6.0x (qp), and a 6x4 arc that needed 1.66x (qp, where nlp needed none) all need none after
the restarts; so does a 4x5 arc of ``--seed 211`` (29.4x for qp before, with a certified connection
between two nodes in different classes).  The forward marches alone left a 3x6 path of ``--seed 6002
--family path --per-arm 4`` at 10.1x for both planners (``tests/data/backward_path.toml``); a backward
march needs none.  Where no march does better, the restarts cost the marches, and a smoothing when the
best march needs less slowing than the plan: on a 5x6 arc of ``--seed 41`` (101 nodes, 1.27x after the
smoothing) the forward marches cost 0.9 s (the best needs 2.57x), and the best backward one (1.18x) is
smoothed to 1.34x and refused: three quarters of the restarts' time is that smoothing, and qp's
solve there takes 27 s against 13 s with the forward marches alone.  Smoothing such a march
as well (tried: whenever it needs no more than the plan did before its own smoothing) also took
``--seed 211``'s 3x6 path from 1.011x to none, but cost 8 s more for qp there and 29 s more for nlp.
A plan that needs no slowing after the smoothing never gets here: it is unchanged to the bit.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..problem import Targets
from .approach import failing_lines, plan_approach

log = logging.getLogger(__name__)

#: Random configurations drawn at most per way, each the start of one march when it keeps the margin.
MARCHES = 16

#: The ways marched, in turn: from node 0 to the last, then from the last node back to node 0.  The
#: backward marches run only when no forward march is complete with no slowing.
WAYS = ("forward", "backward")


def march(solver, targets, q: np.ndarray, opts, tol: dict, limit: float, rng) -> tuple[np.ndarray | None, int]:
    """The nodes of ``targets`` reached in turn from ``q``: node 0 by the node search from ``q`` (the
    plain iteration, the homotopy from the tip's pose at ``q``, the restarts; a random configuration is
    seldom within the plain iteration's steps of the target), each next node converged from the one
    before it, and searched for from there where that iteration stops short (as the plan's own march).
    None when a node is not reached or its step from the node before is more than ``limit`` [rad] in
    some angle.  Returns ``(nodes, the first node not reached)``."""
    bounds = (solver.limits.lb, solver.limits.ub)
    out = np.empty((targets.nodes, len(q)))
    for k in range(targets.nodes):
        p_t, a_t = targets.positions[k], targets.directions[k]
        if k == 0:
            q1, ok = solver.search(q, p_t, a_t, bounds, rng)[:2]
        else:
            q1, ok, _, ep, ed = solver.converge(q, p_t, a_t, bounds, posture=False, max_iter=opts.max_iter, **tol)
            if not ok:  # as the plan's own march: the search goes on from where the iteration ended
                q1, ok = solver.search(q, p_t, a_t, bounds, rng, (q1, ep, ed))[:2]
        if not ok or (k > 0 and np.abs(q1 - q).max() > limit):
            return None, k
        out[k] = q = q1
    return out, targets.nodes


def restart(
    problem,
    solver,
    slowdown: float,
    opts,
    tol: dict,
    limit: float,
    rng,
    smooth: Callable,
) -> tuple[tuple | None, dict]:
    """Marches from random configurations for a plan whose smoothed timing needs ``slowdown`` (> 1), as the
    module says: forward, then backward (:data:`WAYS`).

    tol: the node tolerances of the plan's own marches; limit: the largest step between nodes [rad];
    rng: the plan's random generator; smooth: ``smooth(nodes, approach) -> (nodes, info, approach)``,
    the plan's smoothing.  Returns ``(replacement, info)``: the replacement is
    ``(nodes, smoothing info, approach of the first node)``, or None when no march does better.
    """
    from ..motion.timing import time_task

    tg, body = problem.targets, solver.clear.body
    target = (tg.positions[0], tg.directions[0])
    info: dict = {"slowdown_before": slowdown, "marches": 0, "complete": 0}
    found: list[_March] = []
    for way in WAYS:
        if any(m.need <= 1.0 and m.approach is not None for m in found):
            break
        targets = tg if way == "forward" else _reversed(tg)
        for draw in range(MARCHES):
            q0 = rng.uniform(solver.limits.lb, solver.limits.ub)
            if not solver.clear.free(q0):
                continue
            info["marches"] += 1
            new, reached = march(solver, targets, q0, opts, tol, limit, rng)
            if new is None:
                log.debug("restart %d (%s): the march ends at its node %d", draw, way, reached)
                continue
            new = new if way == "forward" else new[::-1].copy()
            quick = plan_approach(problem, body, new[0], solver.limits, solver, target, sampling=False)
            if not quick.ok and way == "forward":
                continue
            info["complete"] += 1
            need = time_task(new, problem.node_time, problem.motion).slowdown
            log.debug("restart %d (%s): a complete march that needs %.3gx slowing", draw, way, need)
            found.append(_March(need, way, draw, new, quick if quick.ok else None))
            if need <= 1.0:
                break
    best = _with_approach(problem, solver, target, found, slowdown, info)
    if best is None:
        info["accepted"] = False
        return None, info
    out, smoothing, approach = smooth(best.nodes, best.approach)
    info["slowdown_after"] = smoothing["slowdown_after"]
    # the smoothing pushes the pieces between nodes off the obstacles; what it leaves is not taken
    info["accepted"] = smoothing["slowdown_after"] < slowdown and not failing_lines(body, out)
    if not info["accepted"]:
        return None, info
    log.info(
        "the nodes marched again (%s, restart %d): the timing needs %.3gx slowing, %.3gx before",
        best.way,
        best.draw,
        smoothing["slowdown_after"],
        slowdown,
    )
    return (out, smoothing, approach), info


def _reversed(targets: Targets) -> Targets:
    """The targets from the last node to the first (contiguous: the compiled model reads their rows)."""
    return Targets(
        np.ascontiguousarray(targets.positions[::-1]), np.ascontiguousarray(targets.directions[::-1]), targets.times
    )


@dataclass
class _March:
    """A complete march: the slowing its timing needs, how it was marched, its nodes, and the approach
    to its first node (None: a backward march whose first node has no quick approach)."""

    need: float
    way: str
    draw: int
    nodes: np.ndarray
    approach: object


def _with_approach(problem, solver, target, found: list[_March], slowdown: float, info: dict) -> _March | None:
    """The march to smooth: the one that needs the least slowing, when that is no more than ``slowdown``
    (a smoothing costs seconds on a long task, and nlp's two qp seeds each pay it).  A backward march's
    first node without a quick approach gets a sampled one (:func:`.approach.plan_approach`, once per
    restart: a failed search costs seconds); when none is found, the best march that has a quick approach
    is taken instead; target: node 0's ``(p, a)``, for the approach's retraction.  Records the choice in
    ``info``."""
    found = sorted(found, key=lambda m: m.need)  # stable: the first drawn of equal needs
    if not found:
        return None
    info.update(draw=found[0].draw, way=found[0].way, march_slowdown=found[0].need)
    if found[0].need > slowdown:
        return None
    best = found[0]
    if best.approach is None:
        sampled = plan_approach(problem, solver.clear.body, best.nodes[0], solver.limits, solver, target)
        info["sampled_approach"] = sampled.ok
        if sampled.ok:
            best.approach = sampled
        else:
            best = next((m for m in found if m.approach is not None and m.need <= slowdown), None)
            if best is not None:
                info.update(draw=best.draw, way=best.way, march_slowdown=best.need)
    return best
