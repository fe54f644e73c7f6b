#!/usr/bin/env python3
"""qp and nlp in clutter: the clutter arc against the free arc, and random cluttered single targets.

(a) ``problems/clutter_arc.toml`` and the paper's free arc, each planner,
    interleaved repeats, medians of ``solve_time_s``.
(b) ``--count`` seeded random single-target problems, feasible by
    construction: a random configuration in the box, its tip pose as the
    target, 2 to 6 obstacles (spheres, capsules, boxes) placed near the body
    of the scene-blind ``qp`` plan (so that the blind plan collides) but clear
    of the target configuration's own body, and of the straight line in active
    angles from the start to it, by 2 to 5 cm.  Success: within 1e-12 m and
    1e-10 deg, inside the box, and the clearance at least the margin at the
    node and at every sample of its motion (the approach), all on the chain.

Writes ``results/bench_clutter.json`` and prints tables.
Usage: ``python scripts/bench_clutter.py [--count 200] [--seed 2026]``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
from benchlib import machine, obstacle, solved, table, write_json

import eqplan
from eqplan.problem import problem_from_dict
from eqplan.scene import Scene, clearance, joint_centres

ROOT = Path(__file__).resolve().parent.parent
ARM = {"segments": 5, "joints_per_segment": 6, "link_length": 0.1, "joint_limit_deg": 15.0, "link_radius": 0.015}
MARGIN = 0.01


def obstacle_near(rng, x, gap):
    """An obstacle table whose surface is ``gap`` from the point ``x`` on the blind body (in a random direction)."""
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    kind = rng.choice(["sphere", "capsule", "box"])
    size = rng.uniform(0.03, 0.08)
    if kind == "sphere":
        return {"kind": "sphere", "center": (x + (size - gap) * u).tolist(), "radius": float(size)}
    if kind == "capsule":
        w = np.cross(u, rng.normal(size=3))
        w /= np.linalg.norm(w)
        c = x + (size - gap) * u
        return {"kind": "capsule", "a": (c - 0.15 * w).tolist(), "b": (c + 0.15 * w).tolist(), "radius": float(size)}
    return {
        "kind": "box",
        "center": (x + (size - gap) * u).tolist(),
        "size": [2 * float(size)] * 3,
        "rpy_deg": rng.uniform(-180, 180, 3).tolist(),
    }


def random_problem(rng, arm):
    """A cluttered single target, feasible by construction (see the module docstring); None if a draw failed."""
    q = rng.uniform(-arm.joint_limit, arm.joint_limit, (arm.segments, 2))
    f = arm.fk_chain(q)
    task = {"kind": "waypoints", "points": [f[:3, 3].tolist()], "direction": f[:3, 2].tolist(), "node_time": 1.0}
    blind = eqplan.solve(problem_from_dict({"arm": ARM, "task": task}), "qp", motion=False)
    body = joint_centres(arm, blind.active[0])
    line = np.linspace(0, 1, 60)[:, None, None] * q[None]  # the straight line from the straight start to q
    obstacles = []
    for _ in range(int(rng.integers(2, 7))):
        k = int(rng.integers(3, len(body)))
        ob = obstacle_near(rng, body[k], -0.02)  # 2 cm into the blind body
        o = obstacle(ob)
        scene = Scene((o,), 0.0, False, ARM["link_radius"])
        # clear of the target configuration and of the approach line to it by 2-5 cm
        clear = min(clearance(scene, joint_centres(arm, c)).clearance for c in line)
        if clear >= MARGIN + rng.uniform(0.01, 0.04):
            obstacles.append(ob)
    if not obstacles:
        return None
    try:
        return problem_from_dict({"arm": ARM, "task": task, "scene": {"margin": MARGIN, "obstacles": obstacles}})
    except eqplan.ProblemError:
        return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=200)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    clutter, free = eqplan.load_problem(ROOT / "problems" / "clutter_arc.toml"), eqplan.load_problem()
    out = {"machine": machine(), "arc": {}, "random": {}}
    for planner in ("qp", "nlp"):
        for p in (clutter, free):
            eqplan.solve(p, planner, motion=False)
        times = {"clutter": [], "free": []}
        for _ in range(args.repeats):  # interleaved
            times["clutter"].append(eqplan.solve(clutter, planner, motion=False).solve_time_s)
            times["free"].append(eqplan.solve(free, planner, motion=False).solve_time_s)
        full = eqplan.solve(clutter, planner)
        s = full.summary
        blind = eqplan.solve(clutter, planner, scene=False)
        out["arc"][planner] = {
            "blind_min_clearance_m": blind.summary["min_clearance_m"],
            "blind_status": blind.summary["status"],
            "approach": s.get("approach", {}).get("method"),
            "clutter_time_s": statistics.median(times["clutter"]),
            "free_time_s": statistics.median(times["free"]),
            "ratio": statistics.median(times["clutter"]) / statistics.median(times["free"]),
            "status": s["status"],
            "max_pos_err_m": s["max_pos_err_m"],
            "min_clearance_nodes_m": s["min_clearance_nodes_m"],
            "min_clearance_motion_m": s.get("min_clearance_motion_m"),
        }
    rng = np.random.default_rng(args.seed)
    arm = clutter.arm
    problems = []
    while len(problems) < args.count:
        p = random_problem(rng, arm)
        if p is not None:
            problems.append(p)
    for planner in ("qp", "nlp"):
        t, wall, ok, why, approach = [], [], 0, {}, {}
        for p in problems:
            t0 = time.perf_counter()
            traj = eqplan.solve(p, planner)
            wall.append(time.perf_counter() - t0)
            t.append(traj.solve_time_s)
            method = traj.summary.get("approach", {}).get("method", "none")
            approach[method] = approach.get(method, 0) + 1
            if solved(traj):
                ok += 1
            else:
                s = traj.summary
                key = (
                    traj.plan.status.value
                    if traj.plan.status is not eqplan.Status.OK
                    else (
                        "approach below the margin"
                        if s.get("min_clearance_nodes_m", 1) >= MARGIN
                        else "node below margin"
                    )
                )
                why[key] = why.get(key, 0) + 1
        out["random"][planner] = {
            "count": len(problems),
            "solved": ok,
            "median_time_s": statistics.median(t),
            "p95_time_s": float(np.percentile(t, 95)),
            "median_wall_s": statistics.median(wall),
            "approach": approach,
            "failures": why,
        }
    path = write_json("bench_clutter.json", out)
    rows = [
        [
            k,
            f"{v['clutter_time_s'] * 1e3:.1f}",
            f"{v['free_time_s'] * 1e3:.1f}",
            f"{v['ratio']:.1f}",
            v["status"],
            f"{v['min_clearance_nodes_m']:.4f}",
            f"{v['min_clearance_motion_m']:.4f}",
            f"{v['blind_min_clearance_m']:.4f} ({v['blind_status']})",
        ]
        for k, v in out["arc"].items()
    ]
    head = ["planner", "clutter [ms]", "free [ms]", "ratio", "status", "min clear. nodes", "motion", "blind"]
    print(table(head, rows))
    rows = [
        [
            k,
            f"{v['solved']}/{v['count']}",
            f"{v['median_time_s'] * 1e3:.1f}",
            f"{v['p95_time_s'] * 1e3:.1f}",
            f"{v['median_wall_s'] * 1e3:.1f}",
            str(v["approach"]),
            str(v["failures"]),
        ]
        for k, v in out["random"].items()
    ]
    head = ["planner", "solved", "median [ms]", "p95 [ms]", "with motion [ms]", "approach", "failures"]
    print(table(head, rows))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
