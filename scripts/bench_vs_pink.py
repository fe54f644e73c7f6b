#!/usr/bin/env python3
"""eqplan's ``qp`` against pink (differential IK on Pinocchio) on the same arc, in one run.

pink is set up as a competent user would: the Pinocchio model of eqplan's
URDF export with the passive joints as mimic joints (10 coordinates), a
``FrameTask`` on the tip with the rotation about the tip's own z axis free
(``orientation_cost = [1, 1, 0]``: only the direction counts, as in the
paper's task), the box as a ``ConfigurationLimit``, full Gauss-Newton steps
(``dt = 1``, gain 1, damping 1e-12), and the fastest qpsolvers back-end here,
DAQP.  Each node is iterated until it is within the same tolerance as
eqplan's (1e-12 m and 1e-10 deg, measured by Pinocchio) or 50 steps.

Both planners track all nodes from the same configuration at the first node
(eqplan's), so that the comparison is of tracking alone; whether pink reaches
the first node from the straight arm is reported separately.  Writes
``results/bench_vs_pink.json`` and prints a table.
Usage: ``pip install ".[bench]" && python scripts/bench_vs_pink.py [PROBLEM]``.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from benchlib import machine, table, write_json

import eqplan
from eqplan.problem import problem_from_dict
from eqplan.urdf import active_joint_names, arm_urdf

try:
    import pink
    import pinocchio as pin
    from pink.limits import ConfigurationLimit
    from pink.tasks import FrameTask
except ImportError as exc:  # say how to get it, do not fail later
    raise SystemExit(f"bench_vs_pink needs pink and Pinocchio: pip install '.[bench]' ({exc})") from None

POS_TOL, DIR_TOL_DEG = 1e-12, 1e-10


def target_pose(p, a) -> pin.SE3:
    """A pose with translation ``p`` and z axis ``a`` (the rotation about z is free in the task)."""
    z = a / np.linalg.norm(a)
    helper = np.eye(3)[np.argmin(np.abs(z))]
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return pin.SE3(np.column_stack([x, np.cross(z, x), z]), np.asarray(p, dtype=float))


def errors(data, tip, p, a) -> tuple[float, float]:
    t = data.oMf[tip]
    e = t.rotation[:, 2]
    return float(np.linalg.norm(t.translation - p)), float(
        np.degrees(np.arctan2(np.linalg.norm(np.cross(e, a)), e @ a))
    )


def run_pink(model, q0, targets, max_steps, solver="daqp"):
    """Track the targets from ``q0``; returns per-node steps, errors, step times and q."""
    data = model.createData()
    config = pink.Configuration(model, data, q0.copy())
    task = FrameTask("tip", position_cost=1.0, orientation_cost=[1.0, 1.0, 0.0])
    limits = [ConfigurationLimit(model)]
    tip = model.getFrameId("tip")
    steps, errs, step_times, qs = [], [], [], []
    t_all = time.perf_counter()
    for p, a in zip(targets.positions, targets.directions, strict=True):
        task.set_target(target_pose(p, a))
        n = 0
        ep, ed = errors(config.data, tip, p, a)
        while (ep > POS_TOL or ed > DIR_TOL_DEG) and n < max_steps:
            t0 = time.perf_counter()
            v = pink.solve_ik(config, [task], 1.0, solver=solver, limits=limits, damping=1e-12)
            config.integrate_inplace(v, 1.0)
            step_times.append(time.perf_counter() - t0)
            n += 1
            ep, ed = errors(config.data, tip, p, a)
        steps.append(n)
        errs.append((ep, ed))
        qs.append(config.q.copy())
    return {
        "time_s": time.perf_counter() - t_all,
        "steps": steps,
        "errors": np.array(errs),
        "step_times": step_times,
        "q": np.array(qs),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problem", nargs="?", help="problem file (default: the paper's arc)")
    ap.add_argument("--repeats", type=int, default=11)
    args = ap.parse_args()
    problem = eqplan.load_problem(args.problem)
    arm = problem.arm

    # --- the same arm in Pinocchio, through eqplan's URDF export
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "arm.urdf"
        path.write_text(arm_urdf(arm))
        model = pin.buildModelFromUrdf(str(path), mimic=True)
    idx = [model.joints[model.getJointId(n)].idx_q for n in active_joint_names(arm)]

    # --- eqplan from the straight arm, then both from eqplan's first node
    first = eqplan.solve(problem, "qp")
    q_first = first.active[0]
    data = problem_from_dict(
        {
            "arm": {
                "segments": arm.segments,
                "joints_per_segment": arm.joints_per_segment,
                "link_length": list(arm.link_lengths),
                "joint_limit_deg": float(np.degrees(arm.joint_limit)),
            },
            "start": {"active_deg": np.degrees(q_first).tolist()},
            "task": problem.task,
        },
        name=problem.name,
    )
    q0 = np.zeros(model.nq)
    q0[idx] = q_first.reshape(-1)
    eqplan.solve(data, "qp")  # warm-ups
    run_pink(model, q0, problem.targets, 50)
    # interleaved repeats: load that shifts during the run falls on both sides alike
    eqplan.solve(data, "qp", compiled_loop=False)
    eq_runs, py_runs, pk_runs = [], [], []
    for _ in range(args.repeats):
        eq_runs.append(eqplan.solve(data, "qp"))
        py_runs.append(eqplan.solve(data, "qp", compiled_loop=False))  # the pure-Python path
        pk_runs.append(run_pink(model, q0, problem.targets, 50))
    eq, pk = eq_runs[-1], pk_runs[-1]
    pk_q = pk["q"][:, idx].reshape(len(pk["q"]), arm.segments, 2)
    pk_box = max(0.0, float(np.degrees(np.abs(pk_q).max() - arm.joint_limit)))
    pk_measured = eqplan.verify.measure(arm, pk_q, problem.targets)  # pink's angles on eqplan's chain

    # --- pink from the straight arm to the first node
    straight = run_pink(
        model,
        np.zeros(model.nq),
        type(problem.targets)(problem.targets.positions[:1], problem.targets.directions[:1], problem.targets.times[:1]),
        200,
    )

    eq_time = statistics.median(t.solve_time_s for t in eq_runs)
    py_time, py = statistics.median(t.solve_time_s for t in py_runs), py_runs[-1]
    pk_time = statistics.median(r["time_s"] for r in pk_runs)
    ratios = [r["time_s"] / t.solve_time_s for t, r in zip(eq_runs, pk_runs, strict=True)]
    eq_steps = eq.plan.iterations
    pk_steps = int(sum(pk["steps"]))
    results = {
        "machine": machine(),
        "problem": str(problem.path),
        "tolerance": {"pos_m": POS_TOL, "dir_deg": DIR_TOL_DEG},
        "eqplan_qp": {
            "arc_time_s": eq_time,
            "qp_steps": eq_steps,
            "steps_per_node": eq_steps / problem.targets.nodes,
            "time_per_step_us": eq_time / eq_steps * 1e6,  # whole arc / steps, as for pink
            "max_pos_err_m": eq.summary["max_pos_err_m"],
            "max_dir_err_deg": eq.summary["max_dir_err_deg"],
            "box_excess_deg": eq.summary["max_limit_violation_deg"],
        },
        "eqplan_qp_python_loop": {
            "arc_time_s": py_time,
            "qp_steps": py.plan.iterations,
            "steps_per_node": py.plan.iterations / problem.targets.nodes,
            "time_per_step_us": py_time / py.plan.iterations * 1e6,
            "max_pos_err_m": py.summary["max_pos_err_m"],
            "max_dir_err_deg": py.summary["max_dir_err_deg"],
            "box_excess_deg": py.summary["max_limit_violation_deg"],
        },
        "pink": {
            "arc_time_s": pk_time,
            "steps": pk_steps,
            "steps_per_node": float(np.mean(pk["steps"])),
            "time_per_step_us": pk_time / pk_steps * 1e6,  # whole arc / steps, as for eqplan
            "median_step_us": statistics.median(pk["step_times"]) * 1e6,  # the solve_ik call alone
            "nodes_within_tolerance": int(
                np.sum((pk["errors"][:, 0] <= POS_TOL) & (pk["errors"][:, 1] <= DIR_TOL_DEG))
            ),
            "max_pos_err_m": float(pk_measured.pos_err_m.max()),
            "max_dir_err_deg": float(pk_measured.dir_err_deg.max()),
            "box_excess_deg": pk_box,
            "from_straight_to_first_node": {
                "steps": int(straight["steps"][0]),
                "pos_err_m": float(straight["errors"][0, 0]),
                "dir_err_deg": float(straight["errors"][0, 1]),
            },
        },
        "eqplan_qp_from_straight": {
            "arc_time_s": first.solve_time_s,
            "first_node_qp_steps": int(first.plan.node_iterations[0]),
        },
        "speedup_eqplan_vs_pink": pk_time / eq_time,
        "speedup_python_loop_vs_pink": pk_time / py_time,
        "repeats": args.repeats,
        "interleaved": True,
        "median_of_per_repeat_ratios": statistics.median(ratios),
    }
    path = write_json("bench_vs_pink.json", results)
    e, p = results["eqplan_qp"], results["pink"]
    rows = [
        [
            name,
            f"{r['arc_time_s'] * 1e3:.1f}",
            f"{r['steps_per_node']:.2f}",
            f"{r['time_per_step_us']:.0f}",
            f"{problem.targets.nodes}/{problem.targets.nodes}",
            f"{r['max_pos_err_m']:.2e}",
            f"{r['max_dir_err_deg']:.2e}",
            f"{r['box_excess_deg']:.3g}",
        ]
        for name, r in (("eqplan qp", e), ("eqplan qp, Python loop", results["eqplan_qp_python_loop"]))
    ]
    rows += [
        [
            "pink (DAQP)",
            f"{p['arc_time_s'] * 1e3:.1f}",
            f"{p['steps_per_node']:.2f}",
            f"{p['time_per_step_us']:.0f}",
            f"{p['nodes_within_tolerance']}/{problem.targets.nodes}",
            f"{p['max_pos_err_m']:.2e}",
            f"{p['max_dir_err_deg']:.2e}",
            f"{p['box_excess_deg']:.3g}",
        ],
    ]
    print(f"{problem.name}: tracking from the first node's configuration; machine: {results['machine']['cpu']}")
    head = [
        "planner",
        "arc [ms]",
        "steps/node",
        "per step [us]",
        "nodes in tol.",
        "pos err [m]",
        "dir err [deg]",
        "box excess [deg]",
    ]
    print(table(head, rows))
    print(
        f"eqplan qp is {results['speedup_eqplan_vs_pink']:.1f}x faster than pink on the whole arc "
        f"(medians of {args.repeats} interleaved repeats; median of the per-repeat ratios "
        f"{results['median_of_per_repeat_ratios']:.1f}x); its Python loop "
        f"{results['speedup_python_loop_vs_pink']:.1f}x"
    )
    s = p["from_straight_to_first_node"]
    print(
        f"pink from the straight arm to the first node: {s['steps']} steps, {s['pos_err_m']:.3g} m and "
        f"{s['dir_err_deg']:.3g} deg short; eqplan qp: {results['eqplan_qp_from_straight']['first_node_qp_steps']} "
        f"QP steps to within tolerance"
    )
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
