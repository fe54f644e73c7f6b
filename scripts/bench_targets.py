#!/usr/bin/env python3
"""Random-target benchmark: reach tip poses of random configurations from the straight arm.

Draws ``--count`` configurations uniformly in the hardware box (seeded), takes
their tip positions and directions (on the 2Nn-axis chain) as targets, so
every target is reachable inside the box, and asks each planner to reach
each one from the straight arm.  Success: within 1e-12 m and 1e-10 deg
(measured on the chain) and inside the box.  Writes
``results/bench_targets.json`` and prints a table.
Usage: ``python scripts/bench_targets.py [--count 1000] [--planners rr,qp,nlp]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from benchlib import machine, table, write_json

import eqplan
from eqplan.problem import problem_from_dict

POS_TOL, DIR_TOL = 1e-12, 1e-10


def target_problem(arm_table: dict, p, a) -> eqplan.Problem:
    data = {
        "arm": arm_table,
        "start": {"active_deg": "straight"},
        "task": {"kind": "waypoints", "points": [list(p)], "directions": [list(a)], "node_time": 0.1},
    }
    return problem_from_dict(data, name="target")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--planners", default="rr,qp,nlp")
    ap.add_argument("--problem", help="problem file whose [arm] to use (default: the paper's)")
    args = ap.parse_args()
    base = eqplan.load_problem(args.problem)
    arm = base.arm
    arm_table = {
        "segments": arm.segments,
        "joints_per_segment": arm.joints_per_segment,
        "link_length": list(arm.link_lengths),
        "joint_limit_deg": float(np.degrees(arm.joint_limit)),
    }
    rng = np.random.default_rng(args.seed)
    configs = rng.uniform(-arm.joint_limit, arm.joint_limit, (args.count, arm.segments, 2))
    frames = arm.fk_chain(configs)
    problems = [target_problem(arm_table, f[:3, 3], f[:3, 2]) for f in frames]
    results = {"machine": machine(), "count": args.count, "seed": args.seed, "arm": arm.describe(), "planners": {}}
    rows = []
    for planner in args.planners.split(","):
        eqplan.solve(problems[0], planner)  # warm-up: build and compile
        times, ok, failures = [], 0, []
        t_all = time.perf_counter()
        for k, prob in enumerate(problems):
            traj = eqplan.solve(prob, planner)
            s = traj.summary
            times.append(traj.solve_time_s)
            success = (
                s["max_pos_err_m"] <= POS_TOL and s["max_dir_err_deg"] <= DIR_TOL and s["max_limit_violation_deg"] == 0
            )
            ok += success
            if not success:
                failures.append(
                    {
                        "target": k,
                        "status": s["status"],
                        "pos_err_m": s["max_pos_err_m"],
                        "dir_err_deg": s["max_dir_err_deg"],
                        "box_excess_deg": s["max_limit_violation_deg"],
                    }
                )
        wall = time.perf_counter() - t_all
        r = {
            "success": ok,
            "success_rate": ok / len(problems),
            "median_time_s": statistics.median(times),
            "p95_time_s": float(np.percentile(times, 95)),
            "max_time_s": max(times),
            "wall_time_s": wall,
            "failures": failures,
        }
        results["planners"][planner] = r
        worst = max((f["pos_err_m"] for f in failures), default=0.0)
        rows.append(
            [
                planner,
                f"{ok}/{len(problems)}",
                f"{100 * r['success_rate']:.1f} %",
                f"{r['median_time_s'] * 1e3:.2f}",
                f"{r['p95_time_s'] * 1e3:.2f}",
                f"{worst:.3g}" if failures else "-",
            ]
        )
        print(f"{planner}: {ok}/{len(problems)} in {wall:.1f} s", flush=True)
    path = write_json("bench_targets.json", results)
    print(f"{arm.describe()}; machine: {results['machine']['cpu']}, {results['machine']['cores']} cores")
    head = ["planner", "reached", "rate", "median [ms]", "p95 [ms]", "worst failure [m]"]
    print(table(head, rows))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
