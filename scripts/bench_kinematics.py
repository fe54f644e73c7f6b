#!/usr/bin/env python3
"""Kinematics benchmark: the equivalent arm against the 2Nn-axis chain.

Same technology for all models: CasADi SX expressions, called from Python
through bound buffers (one configuration) or a compiled OpenMP map (batches).
Two chains are measured:

* ``chain``: eqplan's 2Nn-axis chain, whose coupled joints share one sine
  and cosine per segment angle (what ``Arm.fk_chain`` evaluates);
* ``chain-per-axis``: the chain as a URDF or DH tool sees it (paper eq. 2),
  every one of the 2Nn axes with its own angle, the coupling applied
  outside (mimic joints).

Writes ``results/bench_kinematics.json`` and prints a table.  Medians of
repeated runs, in one process.  Usage: ``python scripts/bench_kinematics.py``.
"""

from __future__ import annotations

import argparse

import casadi as ca
import numpy as np
from benchlib import machine, median_time, table, write_json

from eqplan import Arm
from eqplan.kinematics.arm import _frame
from eqplan.kinematics.chain import mat3mul
from eqplan.kinematics.evaluate import BatchFunction, FastFunction
from eqplan.kinematics.rotations import CASADI, rot_x, rot_y
from eqplan.planners.base import tip_model


def per_axis_chain(arm: Arm) -> ca.Function:
    """Tip frame of the chain with one input per revolute axis (2Nn), as in paper eq. 2."""
    th = ca.SX.sym("theta", arm.axes)
    r, p = [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]], (0.0, 0.0, 0.0)
    k = 0
    for length in arm.link_lengths:
        for j in range(1, arm.joints_per_segment + 1):
            pitch, yaw = th[k], th[k + 1]
            k += 2
            rx, ry = rot_x(pitch, CASADI), rot_y(yaw, CASADI)
            a, b = (rx, ry) if j % 2 else (ry, rx)
            r = mat3mul(mat3mul(r, a), b)
            p = tuple(p[m] + length * r[m][2] for m in range(3))
    return ca.Function("fk_per_axis", [th], [_frame(r, p)])


def expand(arm: Arm, q: np.ndarray) -> np.ndarray:
    """Coupled active angles (..., 2N) -> every axis angle (..., 2Nn), as mimic joints do."""
    pairs = q.reshape(*q.shape[:-1], arm.segments, 1, 2)
    return np.broadcast_to(pairs, (*q.shape[:-1], arm.segments, arm.joints_per_segment, 2)).reshape(*q.shape[:-1], -1)


def bench_arm(arm: Arm, batch: int, rng) -> dict:
    q1 = rng.uniform(-arm.joint_limit, arm.joint_limit, arm.dof)
    qb = rng.uniform(-arm.joint_limit, arm.joint_limit, (batch, arm.dof))
    per_axis = per_axis_chain(arm)
    models = {"equivalent": arm.fk_function, "chain": arm.chain_function, "chain-per-axis": per_axis}
    out = {}
    for name, f in models.items():
        one, many = FastFunction(f), BatchFunction(f)
        arg1 = expand(arm, q1) if name == "chain-per-axis" else q1
        if name == "chain-per-axis":
            run_batch = lambda many=many: many(expand(arm, qb))  # noqa: E731
        else:
            run_batch = lambda many=many: many(qb)  # noqa: E731
        run_batch()  # compile
        t1 = median_time(lambda one=one, arg1=arg1: one(arg1), repeats=7, number=20000)
        tb = median_time(run_batch, repeats=5)
        out[name] = {
            "instructions": f.n_instructions(),
            "single_us": t1 * 1e6,
            "batch_poses_per_s": batch / tb,
        }
    # agreement of the three on the batch (a benchmark of wrong answers is worthless)
    e = BatchFunction(arm.fk_function)(qb)
    c = BatchFunction(per_axis)(expand(arm, qb))
    out["max_abs_difference_equivalent_vs_per_axis"] = float(np.abs(e - c).max())
    # tip frame plus Jacobian, one configuration
    model = tip_model(arm)
    p_t, a_t = np.zeros(3), np.array([0.0, 0.0, 1.0])
    out["tip_and_jacobian_us"] = {
        "planner_task_compiled": median_time(lambda: model(q1, p_t, a_t), repeats=7, number=20000) * 1e6,
        "arm.tip_jacobian": median_time(lambda: arm.tip_jacobian(q1.reshape(-1, 2)), repeats=7, number=5000) * 1e6,
    }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=100_000, help="configurations per batch (default 100000)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    arms = {
        "paper 5x6": Arm(5, 6, (0.1,) * 5, np.radians(15)),
        "5x20": Arm(5, 20, (0.03,) * 5, np.radians(15)),
    }
    results = {"machine": machine(), "batch": args.batch, "arms": {}}
    rows = []
    for label, arm in arms.items():
        r = bench_arm(arm, args.batch, rng)
        results["arms"][label] = r
        for name in ("equivalent", "chain", "chain-per-axis"):
            m = r[name]
            rows.append(
                [
                    label,
                    name,
                    m["instructions"],
                    f"{m['single_us']:.2f}",
                    f"{m['batch_poses_per_s'] / 1e6:.2f}",
                    f"{r['equivalent']['batch_poses_per_s'] / m['batch_poses_per_s']:.2f}x",
                ]
            )
    path = write_json("bench_kinematics.json", results)
    print(f"machine: {results['machine']['cpu']}, {results['machine']['cores']} cores")
    head = ["arm", "model", "SX instr.", "1 frame [us]", "batch [M poses/s]", "equivalent's speed-up"]
    print(table(head, rows))
    for label in arms:
        r = results["arms"][label]
        print(
            f"{label}: tip frame + Jacobian, one configuration: "
            f"{r['tip_and_jacobian_us']['planner_task_compiled']:.2f} us (planner's compiled task), "
            f"{r['tip_and_jacobian_us']['arm.tip_jacobian']:.2f} us (Arm.tip_jacobian); "
            f"equivalent vs per-axis chain differ by {r['max_abs_difference_equivalent_vs_per_axis']:.1e}"
        )
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
