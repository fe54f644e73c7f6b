#!/usr/bin/env python3
"""``qp`` against the code before the hardening work, refusals of targets out of reach, and threads.

1. **qp on the paper's arc, old against new, interleaved.**  One persistent
   worker process per variant (the old code from a git worktree of
   ``--baseline``, this code with the old ``linear`` predictor, this code as
   it is), each warmed up, then asked in turn for one plan at a time, so that
   load that shifts during the run falls on every variant alike.  Medians,
   the per-round ratios, and whether the plans are bit for bit equal to the
   old code's.  A per-step breakdown of the new code follows (model call,
   DAQP, the rest), from the same process.
2. **Refusals**: the paper's arc moved 5 m away, and 1,500 random waypoints
   beyond the arm's reach: the wall time of ``eqplan.solve`` (verification
   included) once the arm's models are built.
3. **Threads**: ``eqplan.solve`` from 8 threads on 64 reachable targets.

Writes ``results/bench_hardening.json`` and prints tables.
Usage: ``python scripts/bench_hardening.py [--baseline REV] [--repeats K]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from benchlib import machine, table, write_json

import eqplan
from eqplan.problem import problem_from_dict

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "problems" / "paper_arc.toml"
#: The last commit before the hardening work (issue 9): "today's code" of the issue.
BASELINE = "48033d8"

WORKER = r"""
import json, sys
sys.path.insert(0, sys.argv[1])
import eqplan
assert eqplan.__file__.startswith(sys.argv[1]), eqplan.__file__
problem = eqplan.load_problem(sys.argv[2])
options = json.loads(sys.argv[3])
for _ in range(3):
    eqplan.solve(problem, "qp", **options)
print("ready", flush=True)
for _ in sys.stdin:
    t = eqplan.solve(problem, "qp", **options)
    print(json.dumps({"time": t.solve_time_s, "steps": t.plan.iterations, "status": t.status.value,
                      "active": t.active.reshape(-1).tolist()}), flush=True)
"""


def start_worker(root: Path, options: dict) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-c", WORKER, str(root), str(PAPER), json.dumps(options)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        cwd=root,
    )
    line = proc.stdout.readline()
    if line.strip() != "ready":
        raise SystemExit(f"worker in {root} did not start: {line!r}")
    return proc


def ask(proc: subprocess.Popen) -> dict:
    proc.stdin.write("go\n")
    proc.stdin.flush()
    return json.loads(proc.stdout.readline())


def old_against_new(baseline: str, repeats: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="eqplan-baseline-") as tmp:
        tree = Path(tmp) / "tree"
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), baseline],
            check=True,
            capture_output=True,
        )
        try:
            variants = {
                "old code": (tree, {}),
                "new code, linear predictor": (ROOT, {"predictor": "linear"}),
                "new code (cubic predictor)": (ROOT, {}),
            }
            workers = {name: start_worker(root, opts) for name, (root, opts) in variants.items()}
            runs = {name: [] for name in variants}
            for _ in range(repeats):
                for name, proc in workers.items():
                    runs[name].append(ask(proc))
            for proc in workers.values():
                proc.stdin.close()
                proc.wait()
        finally:
            subprocess.run(
                ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], check=False, capture_output=True
            )
    old = runs["old code"]
    out = {}
    for name, rs in runs.items():
        times = [r["time"] for r in rs]
        ratios = [r["time"] / o["time"] for r, o in zip(rs, old, strict=True)]
        a, b = np.array(rs[-1]["active"]), np.array(old[-1]["active"])
        out[name] = {
            "median_time_s": statistics.median(times),
            "min_time_s": min(times),
            "max_time_s": max(times),
            "median_ratio_to_old": statistics.median(ratios),
            "qp_steps": rs[-1]["steps"],
            "status": rs[-1]["status"],
            "identical_to_old": bool(np.array_equal(a, b)),
            "max_angle_difference_to_old_rad": float(np.abs(a - b).max()),
        }
    return out


def step_breakdown(problem, repeats: int = 200) -> dict:
    """Median cost of the parts of one Gauss-Newton step at a node of the arc [us]."""
    from eqplan.planners.base import tip_model
    from eqplan.planners.node_solver import NodeSolver, QPBackend
    from eqplan.planners.qp import QPOptions

    traj = eqplan.solve(problem, "qp")
    q = traj.active[50].reshape(-1) + 1e-4
    p_t, a_t = problem.targets.positions[50], problem.targets.directions[50]
    model = tip_model(problem.arm)
    backend = QPBackend("daqp", problem.arm.dof)
    lb, ub = problem.arm.box.bounds(problem.arm.segments)
    s = model(q, p_t, a_t)
    h = s.jtj + 1e-9 * np.eye(problem.arm.dof)
    dlb, dub = np.maximum(lb - q, -0.2), np.minimum(ub - q, 0.2)

    def timed(fn) -> float:
        samples = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            samples.append(time.perf_counter() - t0)
        return statistics.median(samples) * 1e6

    solver = NodeSolver(problem, QPOptions())
    tol = {"pos_tol": 5e-13, "dir_tol": 1e-12}
    total = timed(lambda: solver.converge(q, p_t, a_t, (lb, ub), posture=False, max_iter=1, **tol))
    parts = {
        "model_call_us": timed(lambda: model(q, p_t, a_t)),
        "daqp_us": timed(lambda: backend(h, s.jtr, dlb, dub)),
        "one_step_us": total,
    }
    # a one-step converge evaluates the model twice (before and after the step)
    parts["rest_us"] = total - 2 * parts["model_call_us"] - parts["daqp_us"]
    traj_steps = traj.plan.iterations
    parts["arc_steps"] = traj_steps
    parts["floor_ms"] = traj_steps * (parts["model_call_us"] + parts["daqp_us"]) / 1e3
    return parts


def refusals() -> dict:
    arm = {"segments": 5, "joints_per_segment": 6, "link_length": 0.1, "joint_limit_deg": 15.0}
    task = eqplan.load_problem(PAPER).task | {"center": [5.35, -0.05, 1.45]}
    arc = problem_from_dict({"arm": arm, "task": task}, name="arc_5m_away")
    rng = np.random.default_rng(2026)
    pts = rng.normal(size=(1500, 3))
    pts *= rng.uniform(3.2, 6.0, (1500, 1)) / np.linalg.norm(pts, axis=1, keepdims=True)
    wp = problem_from_dict(
        {"arm": arm, "task": {"kind": "waypoints", "points": pts.tolist(), "direction": [1, 0, 0], "node_time": 0.1}},
        name="waypoints_1500_out_of_reach",
    )
    out = {}
    paper = eqplan.load_problem(PAPER)
    for planner in ("qp", "nlp", "rr"):
        eqplan.solve(paper, planner)  # the arm's models, built once per process (setup_time_s)
        for p in (arc, wp):
            t0 = time.perf_counter()
            t = eqplan.solve(p, planner)
            out[f"{planner} {p.name}"] = {
                "wall_time_s": time.perf_counter() - t0,
                "solve_time_s": t.solve_time_s,
                "status": t.status.value,
                "unreachable": len(t.plan.unreachable_nodes),
                "nodes": p.targets.nodes,
            }
    return out


def threads() -> dict:
    problem = eqplan.load_problem(PAPER)
    arm = problem.arm
    rng = np.random.default_rng(2026)
    frames = arm.fk_chain(rng.uniform(-arm.joint_limit, arm.joint_limit, (64, arm.segments, 2)))
    problems = []
    for f in frames:
        task = {"kind": "waypoints", "points": [f[:3, 3].tolist()], "direction": f[:3, 2].tolist(), "node_time": 0.1}
        problems.append(
            problem_from_dict(
                {
                    "arm": {"segments": 5, "joints_per_segment": 6, "link_length": 0.1, "joint_limit_deg": 15.0},
                    "task": task,
                }
            )
        )
    one = [eqplan.solve(p, "qp") for p in problems]
    with ThreadPoolExecutor(8) as pool:
        many = list(pool.map(lambda p: eqplan.solve(p, "qp"), problems))
    return {
        "targets": len(problems),
        "threads": 8,
        "reached_one_thread": sum(t.status is eqplan.Status.OK for t in one),
        "reached_eight_threads": sum(t.status is eqplan.Status.OK for t in many),
        "identical": all(np.array_equal(a.active, b.active) for a, b in zip(one, many, strict=True)),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default=BASELINE, help=f"git revision of the old code (default {BASELINE})")
    ap.add_argument("--repeats", type=int, default=21)
    args = ap.parse_args()
    results = {"machine": machine(), "baseline": args.baseline, "repeats": args.repeats}
    results["qp_arc"] = old_against_new(args.baseline, args.repeats)
    results["step_breakdown"] = step_breakdown(eqplan.load_problem(PAPER))
    results["refusals"] = refusals()
    results["threads"] = threads()
    path = write_json("bench_hardening.json", results)

    print(f"qp on the paper's arc, {args.repeats} interleaved rounds; machine: {results['machine']['cpu']}")
    rows = [
        [
            name,
            f"{r['median_time_s'] * 1e3:.2f}",
            f"{r['median_ratio_to_old']:.2f}",
            r["qp_steps"],
            "yes" if r["identical_to_old"] else f"no ({r['max_angle_difference_to_old_rad']:.1e} rad)",
        ]
        for name, r in results["qp_arc"].items()
    ]
    print(table(["variant", "median [ms]", "ratio to old", "QP steps", "plans identical to old"], rows))
    b = results["step_breakdown"]
    print(
        f"one step: {b['one_step_us']:.1f} us = 2 x model {b['model_call_us']:.1f} us + DAQP {b['daqp_us']:.1f} us "
        f"+ rest {b['rest_us']:.1f} us; floor for {b['arc_steps']} steps: {b['floor_ms']:.2f} ms"
    )
    rows = [
        [k, f"{r['wall_time_s']:.3f}", r["status"], f"{r['unreachable']}/{r['nodes']}"]
        for k, r in results["refusals"].items()
    ]
    print(table(["planner, problem", "wall time [s]", "status", "unreachable"], rows))
    t = results["threads"]
    print(
        f"threads: {t['reached_eight_threads']}/{t['targets']} reached from {t['threads']} threads "
        f"({t['reached_one_thread']} in one), identical: {t['identical']}"
    )
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
