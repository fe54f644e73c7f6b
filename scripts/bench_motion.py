#!/usr/bin/env python3
"""The cost of the timed motion against the cost of planning, on the paper's arc, in one run.

For each variant (task timing, fastest; without and with cables) the same
``qp`` plan is timed again by ``eqplan.retime`` (the motion alone), with
interleaved repeats: plan, motion, plan, motion, ...  Reports medians and
the ratio motion / planning, the motion's duration, and the largest measured
rates over their limits.  Writes ``results/bench_motion.json`` and prints a
table.  Usage: ``python scripts/bench_motion.py [--repeats K]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import time

import numpy as np
from benchlib import machine, table, write_json

import eqplan
from eqplan.kinematics.cables import Cables
from eqplan.problem import problem_from_dict

CABLES = Cables(3, 0.012, 0.008, 0.0, math.radians(24.0), "active", max_speed=0.02)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=21)
    args = ap.parse_args()
    paper = eqplan.load_problem()
    variants = {
        "task timing": (paper, {"timing": "task"}),
        "fastest": (paper, {"timing": "fastest"}),
        "task timing, cables": (dataclasses.replace(paper, cables=CABLES), {"timing": "task"}),
        "fastest, cables": (dataclasses.replace(paper, cables=CABLES), {"timing": "fastest"}),
    }
    plans = {name: eqplan.solve(p, "qp", motion=False) for name, (p, _) in variants.items()}
    for name, (_, keys) in variants.items():  # warm-up: models built and compiled
        eqplan.retime(plans[name], **keys)
    samples = {name: {"plan": [], "motion": []} for name in variants}
    last = {}
    for _ in range(args.repeats):
        for name, (p, keys) in variants.items():
            samples[name]["plan"].append(eqplan.solve(p, "qp", motion=False).solve_time_s)
            t0 = time.perf_counter()
            last[name] = eqplan.retime(plans[name], **keys)
            samples[name]["motion"].append(time.perf_counter() - t0)
    out = {"machine": machine(), "repeats": args.repeats, "problem": "paper_arc", "variants": {}}
    rows = []
    for name, s in samples.items():
        plan, motion = statistics.median(s["plan"]), statistics.median(s["motion"])
        ratios = [m / p for m, p in zip(s["motion"], s["plan"], strict=True)]
        info = last[name].motion.info
        out["variants"][name] = {
            "plan_time_s": plan,
            "motion_time_s": motion,
            "median_ratio_motion_to_plan": statistics.median(ratios),
            "motion_duration_s": info["duration_s"],
            "approach_duration_s": info["approach_duration_s"],
            "samples": info["samples"],
            "fd_velocity_ratio": info["fd_velocity_ratio"],
            "fd_acceleration_ratio": info["fd_acceleration_ratio"],
            "fd_cable_speed_ratio": info.get("fd_cable_speed_ratio"),
        }
        v = out["variants"][name]
        rows.append(
            [
                name,
                f"{plan * 1e3:.2f}",
                f"{motion * 1e3:.2f}",
                f"{v['median_ratio_motion_to_plan']:.2f}",
                f"{v['motion_duration_s']:.3f}",
                v["samples"],
                f"{v['fd_velocity_ratio']:.4f}",
                f"{v['fd_acceleration_ratio']:.4f}",
                "-" if v["fd_cable_speed_ratio"] is None else f"{v['fd_cable_speed_ratio']:.4f}",
            ]
        )
    # fastest against task timing on a waypoints problem (4 waypoints of a 3 x 3 arm, 0.5 s apart)
    arm = eqplan.Arm(3, 3, (0.1,) * 3, math.radians(15))
    configs = [
        [[5, -3], [4, 6], [-6, 2]],
        [[8, -1], [2, 9], [-4, 4]],
        [[11, 3], [-2, 10], [-1, 7]],
        [[9, 7], [-6, 8], [3, 9]],
    ]
    frames = arm.fk_chain(np.radians(configs))
    wp = problem_from_dict(
        {
            "arm": {"segments": 3, "joints_per_segment": 3, "link_length": 0.1, "joint_limit_deg": 15.0},
            "task": {
                "kind": "waypoints",
                "points": frames[:, :3, 3].tolist(),
                "directions": frames[:, :3, 2].tolist(),
                "node_time": 0.5,
            },
            "motion": {"max_velocity_deg_s": 20.0, "max_acceleration_deg_s2": 40.0},
        },
        name="waypoints_3x3",
    )
    traj = eqplan.solve(wp, "qp")
    fastest = eqplan.retime(traj, timing="fastest").motion
    out["waypoints_fastest_vs_task"] = {
        "task_duration_s": traj.motion.duration,
        "fastest_duration_s": fastest.duration,
        "task_part_task_timing_s": traj.motion.info["task_duration_s"],
        "task_part_fastest_s": fastest.info["task_duration_s"],
    }
    path = write_json("bench_motion.json", out)
    print(f"paper arc, qp plan and its motion, {args.repeats} interleaved repeats; machine: {out['machine']['cpu']}")
    head = [
        "variant",
        "plan [ms]",
        "motion [ms]",
        "motion/plan",
        "duration [s]",
        "samples",
        "v/vmax",
        "a/amax",
        "cable/max",
    ]
    print(table(head, rows))
    w = out["waypoints_fastest_vs_task"]
    print(
        f"waypoints (3 x 3 arm, 4 nodes 0.5 s apart): task timing {w['task_duration_s']:.3f} s, fastest "
        f"{w['fastest_duration_s']:.3f} s (task part {w['task_part_task_timing_s']:.3f} s against "
        f"{w['task_part_fastest_s']:.3f} s)"
    )
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
