#!/usr/bin/env python3
"""Cluttered paths and arcs of other arms, with a dense motion: does every row keep the margin, and
how much must the task's timing be slowed?

Three families of problems per arm (segments x joints), seeded:

* ``path``: a reference joint path (a straight line in the box between two random configurations,
  eased in and out in time, so that its timing needs no slowing: at most 0.75 of the 30 deg/s default
  and, at 41 nodes 0.1 s apart, well within 60 deg/s^2) gives 41 targets (tip position and direction),
  feasible by construction; three spheres (4-7 cm) are placed 2 cm into the body of the scene-blind
  ``qp`` plan at random nodes, kept only where they stay 2 cm clear of the reference path's bodies.
* ``arc``: built as ``problems/clutter_arc.toml`` is (:func:`make_arc`): an arc at a constant tip
  direction, and three 7 cm spheres centred on the scene-blind plan's body.  Not feasible by
  construction: ``nlp`` needing no slowing there is the reference.
* ``detour``: a random arc, feasible by construction (:func:`make_detour`): spheres 2 cm into the body
  of the scene-blind plan from the straight start, where a second blind plan (from a random start)
  stays 2 cm clear of them over its whole task motion and needs no slowing.

``qp`` and ``nlp`` then solve each with ``control_period = 0.002`` (every row of ``motion.csv``
measured on the chain).  Reports per problem and planner: the status, the slowdown factor of the
task timing, the least clearance over the nodes and over every motion row, and the nodes whose
executed curve is not certified.  Writes ``results/bench_dense_motion.json`` and prints a table.
Usage: ``python scripts/bench_dense_motion.py [--per-arm 2] [--seed 7] [--family path|arc|detour|all]``.
"""

from __future__ import annotations

import argparse

import numpy as np
from benchlib import machine, obstacle, table, write_json

import eqplan
from eqplan.problem import problem_from_dict
from eqplan.scene import Scene, clearance, joint_centres

ARMS = ((4, 5), (3, 6), (6, 4), (5, 6))
MARGIN = 0.01


def _arm(segments: int, joints: int) -> dict:
    """The ``[arm]`` table of a segments x joints arm: 10 cm links, 15 deg box, 1.5 cm link radius."""
    return {
        "segments": segments,
        "joints_per_segment": joints,
        "link_length": 0.1,
        "joint_limit_deg": 15.0,
        "link_radius": 0.015,
    }


def _sphere_into(rng, body: np.ndarray) -> dict:
    """A sphere of 4-7 cm whose surface is 2 cm into one of the joint centres ``body`` (drawn from its last
    two thirds), in a random direction from it."""
    j = int(rng.integers(len(body) // 3, len(body)))
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    radius = float(rng.uniform(0.04, 0.07))
    return {"kind": "sphere", "center": (body[j] + (radius - 0.02) * u).tolist(), "radius": radius}


def _clear_of(ob: dict, bodies) -> bool:
    """Whether the sphere ``ob`` stays 2 cm clear of every body in ``bodies`` (links of 1.5 cm radius)."""
    scene = Scene((obstacle(ob),), 0.0, False, 0.015)
    return min(clearance(scene, b).clearance for b in bodies) >= 0.02


def _cluttered(arm_t: dict, task: dict, obstacles: list, name: str, self_collision: bool = False):
    """The problem of ``task`` among ``obstacles`` with a dense motion (``control_period = 0.002``), or None
    when the problem file would be refused (a sphere over the straight start, say)."""
    scene = {"margin": MARGIN, "obstacles": obstacles} | ({"self_collision": True} if self_collision else {})
    data = {"arm": arm_t, "task": task, "motion": {"control_period": 0.002}, "scene": scene}
    try:
        return problem_from_dict(data, name=name)
    except eqplan.ProblemError:
        return None


def make(rng, segments: int, joints: int):
    arm_t = _arm(segments, joints)
    lim = np.radians(15.0)
    base = problem_from_dict(
        {"arm": arm_t, "task": {"kind": "waypoints", "points": [[0, 0, 1.0]], "direction": [0, 0, 1], "node_time": 0.1}}
    )
    arm = base.arm
    qa, qb = rng.uniform(-lim, lim, (2, arm.dof))
    u = np.linspace(0, 1, 41)
    ref = qa + (3 * u**2 - 2 * u**3)[:, None] * (qb - qa)  # eased in and out: the task can start and end at rest
    f = arm.fk_chain(ref.reshape(41, -1, 2))
    task = {"kind": "waypoints", "points": f[:, :3, 3].tolist(), "directions": f[:, :3, 2].tolist(), "node_time": 0.1}
    blind = eqplan.solve(problem_from_dict({"arm": arm_t, "task": task}), "qp", motion=False)
    ref_bodies = [joint_centres(arm, r.reshape(-1, 2)) for r in ref]
    obstacles = []
    for _ in range(12):
        if len(obstacles) == 3:
            break
        ob = _sphere_into(rng, joint_centres(arm, blind.active[int(rng.integers(5, 36))]))
        if _clear_of(ob, ref_bodies):
            obstacles.append(ob)
    return _cluttered(arm_t, task, obstacles, f"{segments}x{joints}") if obstacles else None


def make_arc(rng, segments: int, joints: int):
    """A cluttered arc built as ``problems/clutter_arc.toml`` is: an arc of the tip at a constant
    direction near a random pose of the arm (101 nodes 0.1 s apart), planned blind to the scene by
    ``qp`` (kept only when that plan needs no slowing), then three spheres of 7 cm centred on joint
    centres of the blind plan's body at random nodes, so that a plan blind to them runs its links
    through them; spheres within 5 cm of a tip target (a target inside one is not reachable) or that
    leave the start in collision are drawn again."""
    arm_t = _arm(segments, joints)
    for _ in range(20):
        task = _arc_task(rng, segments * joints * 0.1)
        try:
            bare = problem_from_dict({"arm": arm_t, "task": task})
        except eqplan.ProblemError:
            continue
        blind = eqplan.solve(bare, "qp")
        if blind.summary["status"] != "ok":
            continue
        obstacles = []
        for k in rng.permutation(np.arange(10, 95)):
            if len(obstacles) == 3:
                break
            body = joint_centres(bare.arm, blind.active[k])
            j = int(rng.integers(len(body) // 3, len(body) - 2))
            if np.linalg.norm(bare.targets.positions - body[j], axis=1).min() < 0.07 + 0.05:
                continue
            obstacles.append({"kind": "sphere", "center": body[j].tolist(), "radius": 0.07})
        problem = _cluttered(arm_t, task, obstacles, f"{segments}x{joints} arc", self_collision=True)
        if problem is not None:
            return problem
    return None


def _arc_task(rng, length: float) -> dict:
    """A random arc of the tip at a constant direction near the arm (101 nodes 0.1 s apart)."""
    normal = rng.normal(size=3)
    normal /= np.linalg.norm(normal)
    radius_vector = np.cross(normal, rng.normal(size=3))
    radius_vector *= rng.uniform(0.1, 0.3) * length / 3 / np.linalg.norm(radius_vector)
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    centre = np.array([0, 0, 0.55 * length]) + rng.uniform(-0.25, 0.25, 3) * length
    return {
        "kind": "arc",
        "center": centre.tolist(),
        "radius_vector": radius_vector.tolist(),
        "normal": normal.tolist(),
        "angle_deg": [0.0, float(rng.uniform(60, 120))],
        "nodes": 101,
        "node_time": 0.1,
        "direction": direction.tolist(),
    }


def make_detour(rng, segments: int, joints: int):
    """A cluttered arc feasible by construction, the arc analogue of ``path``: a random arc
    (:func:`_arc_task`) is planned blind to the scene twice, from the straight start (``B``) and from
    a random start in the box (``S``); both must need no slowing.  Spheres (4-7 cm) are placed 2 cm
    into ``B``'s body at random nodes, kept only where every task sample of ``S``'s motion and the
    straight joint line from the straight start to ``S``'s first node stay 2 cm clear.  The problem
    starts straight: a plan that follows ``B`` runs into the spheres, and ``S`` (that line, then ``S``'s
    nodes) is a clear motion that needs no slowing."""
    arm_t = _arm(segments, joints)
    lim = 15.0
    for _ in range(20):
        task = _arc_task(rng, segments * joints * 0.1)
        start = rng.uniform(-lim, lim, (segments, 2)).tolist()
        try:
            bare = problem_from_dict({"arm": arm_t, "task": task})
            other = problem_from_dict({"arm": arm_t, "task": task, "start": {"active_deg": start}})
        except eqplan.ProblemError:
            continue
        blind, known = eqplan.solve(bare, "qp"), eqplan.solve(other, "qp")
        if blind.summary["status"] != "ok" or known.summary["status"] != "ok":
            continue
        arm = bare.arm
        line = np.linspace(0.0, 1.0, 101)[:, None] * known.active[0].reshape(-1)
        task_rows = known.motion.active[known.motion.phase == "task"]
        known_bodies = [joint_centres(arm, q.reshape(-1, 2)) for q in (*task_rows, *line)]
        obstacles = []
        for k in rng.permutation(np.arange(10, 95)):
            if len(obstacles) == 3:
                break
            ob = _sphere_into(rng, joint_centres(arm, blind.active[k]))
            if np.linalg.norm(bare.targets.positions - np.asarray(ob["center"]), axis=1).min() < ob["radius"] + 0.05:
                continue  # the tip itself would have to pass within 5 cm of the sphere's surface
            if _clear_of(ob, known_bodies):
                obstacles.append(ob)
        problem = _cluttered(arm_t, task, obstacles, f"{segments}x{joints} detour") if obstacles else None
        if problem is not None:
            return problem
    return None


FAMILIES = {"path": make, "arc": make_arc, "detour": make_detour}


def summary(records: list[dict]) -> dict:
    """Per family and planner: problems, ``ok`` plans, plans with a collision (status ``collision``, or
    ``ok`` with a motion row below the margin), the largest slowdown, and
    the plans needing at most 1.2x where ``nlp``'s plan of the same problem needs none (of how many)."""
    out = {}
    nlp_free = {
        (r["family"], r["arm"], i): r["slowdown"] <= 1.0 + 1e-9 for i, r in enumerate(records) if r["planner"] == "nlp"
    }
    for i, r in enumerate(records):
        empty = {"problems": 0, "ok": 0, "collision": 0, "max_slowdown": 1.0, "of": 0, "n": 0}
        v = out.setdefault(f"{r['family']}/{r['planner']}", empty)
        v["problems"] += 1
        v["ok"] += r["status"] == "ok"
        # a plan that reached every node and still has a motion row below the margin (an unreachable
        # plan's rows are not a motion to run)
        v["collision"] += r["status"] == "collision" or (r["status"] == "ok" and r["min_clearance_motion_m"] < MARGIN)
        v["max_slowdown"] = max(v["max_slowdown"], r["slowdown"])
        j = i + 1 if r["planner"] == "qp" else i  # the nlp record of the same problem follows qp's
        if nlp_free.get((r["family"], r["arm"], j)):
            v["of"] += 1
            v["n"] += r["slowdown"] <= 1.2
    for v in out.values():
        v["within_1.2_where_nlp_1"] = f"{v.pop('n')}/{v.pop('of')}"
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-arm", type=int, default=2)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--family", choices=[*FAMILIES, "all"], default="all")
    args = ap.parse_args()
    families = list(FAMILIES) if args.family == "all" else [args.family]
    rng = np.random.default_rng(args.seed)
    rows, out = [], {"machine": machine(), "problems": []}
    for (segments, joints), family in ((arm, f) for f in families for arm in ARMS):
        made = 0
        while made < args.per_arm:
            problem = FAMILIES[family](rng, segments, joints)
            if problem is None:
                continue
            made += 1
            for planner in ("qp", "nlp"):
                traj = eqplan.solve(problem, planner)
                s = traj.summary
                rec = {
                    "family": family,
                    "arm": problem.name,
                    "planner": planner,
                    "status": s["status"],
                    "slowdown": traj.motion.slowdown,
                    "solve_time_s": traj.solve_time_s,
                    "min_clearance_nodes_m": s.get("min_clearance_nodes_m"),
                    "min_clearance_motion_m": s.get("min_clearance_motion_m"),
                    "rows": len(traj.motion.t),
                    "uncertified_pieces": traj.plan.info.get("node_lines_below_margin"),
                    "obstacles": len(problem.scene.obstacles),
                }
                out["problems"].append(rec)
                rows.append(
                    [
                        rec["arm"],
                        planner,
                        rec["status"],
                        f"{rec['slowdown']:.3f}",
                        f"{rec['min_clearance_nodes_m']:.4f}",
                        f"{rec['min_clearance_motion_m']:.4f}",
                        rec["rows"],
                        str(rec["uncertified_pieces"]),
                        f"{rec['solve_time_s']:.2f}",
                    ]
                )
                print(*rows[-1], flush=True)
    out["summary"] = summary(out["problems"])
    path = write_json("bench_dense_motion.json", out)
    print(
        table(
            [
                "arm",
                "planner",
                "status",
                "slowdown",
                "min clear. nodes",
                "motion rows",
                "rows",
                "uncertified",
                "planning [s]",
            ],
            rows,
        )
    )
    print()
    print(
        table(
            ["family", "planner", "problems", "ok", "collision", "max slowdown", "<= 1.2x where nlp needs none"],
            [
                [f, p, v["problems"], v["ok"], v["collision"], f"{v['max_slowdown']:.3f}", v["within_1.2_where_nlp_1"]]
                for (f, p), v in ((tuple(k.split("/")), v) for k, v in out["summary"].items())
            ],
        )
    )
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
