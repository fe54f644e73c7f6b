#!/usr/bin/env python3
"""Planner benchmark on one problem (default: the paper's arc): every planner, one process.

Each configuration is run three times to warm up (building and compiling
models), then ``--repeats`` times (3 for the slow ones); the table gives the median planning time, the
ratio to the default ``qp``, and the worst errors measured on the 2Nn-axis
chain.  Writes ``results/bench_planners.json``.
Usage: ``python scripts/bench_planners.py [PROBLEM] [--repeats 7]``.
"""

from __future__ import annotations

import argparse
import statistics

from benchlib import machine, table, write_json

import eqplan

CONFIGS = [
    ("qp", {"solver": "daqp"}),
    ("qp", {"solver": "daqp", "compiled_loop": False}),  # the pure-Python path (machines without a compiler)
    ("qp", {"solver": "osqp"}),
    ("nlp", {"init": "qp"}),
    ("nlp", {"init": "start"}),
    ("rr", {}),
]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problem", nargs="?", help="problem file (default: the paper's arc)")
    ap.add_argument("--repeats", type=int, default=11)
    args = ap.parse_args()
    problem = eqplan.load_problem(args.problem)
    runs = []
    for planner, opts in CONFIGS:
        for _ in range(3):  # warm-up: build and compile, fill caches
            eqplan.solve(problem, planner, **opts)
        reps = 3 if planner == "rr" or opts.get("solver") == "osqp" else args.repeats
        trajs = [eqplan.solve(problem, planner, **opts) for _ in range(reps)]
        s = trajs[-1].summary
        runs.append(
            {
                "planner": planner,
                "options": opts,
                "status": s["status"],
                "median_solve_time_s": statistics.median(t.solve_time_s for t in trajs),
                "min_solve_time_s": min(t.solve_time_s for t in trajs),
                "repeats": reps,
                "iterations": s["iterations"],
                "max_pos_err_m": s["max_pos_err_m"],
                "max_dir_err_deg": s["max_dir_err_deg"],
                "max_limit_violation_deg": s["max_limit_violation_deg"],
            }
        )
    base = runs[0]["median_solve_time_s"]
    for r in runs:
        r["time_vs_qp_daqp"] = r["median_solve_time_s"] / base
    data = {"machine": machine(), "problem": str(problem.path), "nodes": problem.targets.nodes, "runs": runs}
    path = write_json("bench_planners.json", data)
    rows = [
        [
            r["planner"],
            ",".join(f"{k}={v}" for k, v in r["options"].items()) or "-",
            r["status"],
            f"{r['median_solve_time_s'] * 1e3:.1f}",
            f"{r['time_vs_qp_daqp']:.1f}x",
            r["iterations"],
            f"{r['max_pos_err_m']:.2e}",
            f"{r['max_dir_err_deg']:.2e}",
            f"{r['max_limit_violation_deg']:.3g}",
        ]
        for r in runs
    ]
    print(
        f"{problem.name}, {problem.targets.nodes} nodes; "
        f"machine: {data['machine']['cpu']}, {data['machine']['cores']} cores"
    )
    head = [
        "planner",
        "options",
        "status",
        "time [ms]",
        "vs qp",
        "iters",
        "pos err [m]",
        "dir err [deg]",
        "box excess [deg]",
    ]
    print(table(head, rows))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
