#!/usr/bin/env python3
"""Cluttered paths of other arms, with a dense motion: does every row keep the margin, and how much
must the task's timing be slowed?

For each arm (segments x joints) and seed: a reference joint path (a straight line in the box between
two random configurations, eased in and out in time, so that its timing needs no slowing: at most
0.75 of the 30 deg/s default and, at 41 nodes 0.1 s apart, well within 60 deg/s^2) gives 41 targets
(tip position and direction), feasible by construction;
three spheres (4-7 cm) are placed 2 cm into the body of the scene-blind ``qp`` plan at random nodes,
kept only where they stay 2 cm clear of the reference path's bodies.  ``qp`` and ``nlp`` then solve it
with ``control_period = 0.002`` (every row of ``motion.csv`` measured on the chain).

Reports per problem and planner: the status, the slowdown factor of the task timing, the least
clearance over the nodes and over every motion row, and the nodes whose executed curve is not
certified.  Writes ``results/bench_dense_motion.json`` and prints a table.
Usage: ``python scripts/bench_dense_motion.py [--per-arm 2] [--seed 7]``.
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


def make(rng, segments: int, joints: int):
    arm_t = {
        "segments": segments,
        "joints_per_segment": joints,
        "link_length": 0.1,
        "joint_limit_deg": 15.0,
        "link_radius": 0.015,
    }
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
        k = int(rng.integers(5, 36))
        body = joint_centres(arm, blind.active[k])
        j = int(rng.integers(len(body) // 3, len(body)))
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        radius = float(rng.uniform(0.04, 0.07))
        ob = {"kind": "sphere", "center": (body[j] + (radius - 0.02) * u).tolist(), "radius": radius}
        scene = Scene((obstacle(ob),), 0.0, False, 0.015)
        if min(clearance(scene, b).clearance for b in ref_bodies) >= 0.02:
            obstacles.append(ob)
    if not obstacles:
        return None
    data = {
        "arm": arm_t,
        "task": task,
        "motion": {"control_period": 0.002},
        "scene": {"margin": MARGIN, "obstacles": obstacles},
    }
    try:
        return problem_from_dict(data, name=f"{segments}x{joints}")
    except eqplan.ProblemError:
        return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-arm", type=int, default=2)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    rows, out = [], {"machine": machine(), "problems": []}
    for segments, joints in ARMS:
        made = 0
        while made < args.per_arm:
            problem = make(rng, segments, joints)
            if problem is None:
                continue
            made += 1
            for planner in ("qp", "nlp"):
                traj = eqplan.solve(problem, planner)
                s = traj.summary
                rec = {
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
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
