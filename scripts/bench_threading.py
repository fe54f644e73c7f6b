#!/usr/bin/env python3
"""Threading openings: qp, nlp and pink on seeded problems of scripts/openings.py, side by side.

Problems: ``--count`` of each kind (window, box_opening, pipes, shelf), seeds
``--seed`` onwards, each feasible by construction (see ``scripts/openings.py``),
and ``--sealed`` sealed boxes (the opening closed: unreachable); ``--variant``: the
generator's variant (tilted openings, other plates, slides, depths and starts).  Each problem is
solved by ``qp`` and ``nlp`` (``eqplan.solve`` with its motion) and by pink, in
turn per problem (interleaved).

Solved: every node within 1e-12 m and 1e-10 deg on the 2Nn-axis chain, inside
the box, status ``ok``, and the clearance at least the margin at the node and
at every row of ``motion.csv`` (approach included), as ``summary.json`` reports
it (measured on the chain).

pink (``pip install ".[bench]"``): the Pinocchio model of eqplan's URDF export
(mimic joints), a ``FrameTask`` on the tip (rotation about its own axis free),
the box as a ``ConfigurationLimit``, and a ``SelfCollisionBarrier`` over every
link-obstacle pair and every link pair at least 3 apart (coal capsules,
spheres, boxes, halfspaces; ``d_min`` = the margin, gain 0.5), DAQP, ``dt``
0.1, at most 400 steps.  Its path is its sequence of iterates (joined by
straight lines); solved as above, with every line of that path certified by
eqplan's dense check.

Writes ``results/bench_threading.json`` and prints a table.
Usage: ``python scripts/bench_threading.py [--count 25] [--seed 0] [--sealed 5] [--variant] [--no-pink]
[--out NAME.json]``.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import openings
from benchlib import machine, solved, table, write_json

import eqplan
from eqplan.planners.approach import failing_lines
from eqplan.scene import clearance, joint_centres

POS_TOL, DIR_TOL_DEG = 1e-12, 1e-10


def reason(traj) -> str:
    s = traj.summary
    if traj.plan.status is not eqplan.Status.OK:
        msg = traj.plan.message
        if "approach" in msg:
            return f"{traj.plan.status.value}: approach"
        return traj.plan.status.value
    if s["min_clearance_m"] < traj.problem.scene.margin:
        return "motion below the margin"
    return "accuracy"


class Pink:
    """pink with coal collision barriers on one problem's arm and scene (see the module docstring)."""

    def __init__(self, problem):
        import coal
        import pink
        import pinocchio as pin
        from pink.barriers import SelfCollisionBarrier
        from pink.limits import ConfigurationLimit
        from pink.tasks import FrameTask

        from eqplan.urdf import active_joint_names, arm_urdf

        self.pin, self.pink, self.problem = pin, pink, problem
        arm, scene = problem.arm, problem.scene
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "arm.urdf"
            path.write_text(arm_urdf(arm))
            model = pin.buildModelFromUrdf(str(path), mimic=True)
        self.model = model
        self.idx = [model.joints[model.getJointId(n)].idx_q for n in active_joint_names(arm)]
        geom = pin.GeometryModel()
        links = []
        for i, length in enumerate(arm.link_lengths, start=1):
            for j in range(1, arm.joints_per_segment + 1):
                f = model.frames[model.getFrameId(f"s{i}_j{j}_link")]
                place = f.placement * pin.SE3(np.eye(3), np.array([0.0, 0.0, length / 2]))
                shape = coal.Capsule(scene.link_radius, length)
                links.append(
                    geom.addGeometryObject(pin.GeometryObject(f"link{len(links)}", f.parentJoint, place, shape))
                )
        obs = []
        for k, ob in enumerate(scene.obstacles):
            shape, place = self._shape(coal, pin, ob)
            obs.append(geom.addGeometryObject(pin.GeometryObject(f"ob{k}", 0, place, shape)))
        for a in links:
            for b in obs:
                geom.addCollisionPair(pin.CollisionPair(a, b))
        if scene.self_collision:
            for a in range(len(links)):
                for b in range(a + 3, len(links)):
                    geom.addCollisionPair(pin.CollisionPair(links[a], links[b]))
        self.geom = geom
        self.pairs = len(geom.collisionPairs)
        self.FrameTask, self.ConfigurationLimit, self.Barrier = FrameTask, ConfigurationLimit, SelfCollisionBarrier

    @staticmethod
    def _shape(coal, pin, ob):
        if ob.kind == "sphere":
            return coal.Sphere(ob.radius), pin.SE3(np.eye(3), np.asarray(ob.center, float))
        if ob.kind == "capsule":
            a, b = np.asarray(ob.a, float), np.asarray(ob.b, float)
            z = (b - a) / np.linalg.norm(b - a)
            x = np.cross(np.eye(3)[np.argmin(np.abs(z))], z)
            x /= np.linalg.norm(x)
            rot = np.column_stack([x, np.cross(z, x), z])
            return coal.Capsule(ob.radius, float(np.linalg.norm(b - a))), pin.SE3(rot, 0.5 * (a + b))
        if ob.kind == "box":
            return coal.Box(*ob.size), pin.SE3(np.asarray(ob.rotation, float), np.asarray(ob.center, float))
        n = np.asarray(ob.normal, float)
        return coal.Halfspace(n, float(n @ np.asarray(ob.center, float))), pin.SE3.Identity()

    def solve(self, max_steps: int = 400, dt: float = 0.1):
        pin, pink = self.pin, self.pink
        problem = self.problem
        model = self.model
        data = model.createData()
        gdata = pin.GeometryData(self.geom)
        q = np.zeros(model.nq)
        config = pink.Configuration(model, data, q, collision_model=self.geom, collision_data=gdata)
        task = self.FrameTask("tip", position_cost=1.0, orientation_cost=[1.0, 1.0, 0.0])
        p, a = problem.targets.positions[0], problem.targets.directions[0]
        z = a / np.linalg.norm(a)
        x = np.cross(np.eye(3)[np.argmin(np.abs(z))], z)
        x /= np.linalg.norm(x)
        task.set_target(pin.SE3(np.column_stack([x, np.cross(z, x), z]), np.asarray(p, float)))
        barrier = self.Barrier(self.pairs, gain=0.5, d_min=problem.scene.margin)
        limits = [self.ConfigurationLimit(model)]
        tip = model.getFrameId("tip")
        path = [config.q[self.idx].copy()]
        t0 = time.perf_counter()
        status = "steps"
        for _ in range(max_steps):
            t = config.data.oMf[tip]
            ep = float(np.linalg.norm(t.translation - p))
            e = t.rotation[:, 2]
            ed = float(np.degrees(np.arctan2(np.linalg.norm(np.cross(e, a)), e @ a)))
            if ep <= POS_TOL and ed <= DIR_TOL_DEG:
                status = "converged"
                break
            try:
                v = pink.solve_ik(config, [task], dt, solver="daqp", barriers=[barrier], limits=limits, damping=1e-12)
            except Exception as exc:  # pink raises when the QP is infeasible  # noqa: BLE001
                status = f"QP: {type(exc).__name__}"
                break
            config.integrate_inplace(v, dt)
            path.append(config.q[self.idx].copy())
        elapsed = time.perf_counter() - t0
        path = np.array(path)
        return elapsed, status, path


def pink_solved(problem, clear, status: str, path: np.ndarray) -> tuple[bool, str]:
    """Whether pink's path is a solution by the same measure as eqplan's (see the module docstring)."""
    if status != "converged":
        return False, status
    q = path[-1].reshape(-1, 2)
    lim = problem.arm.joint_limit
    if np.abs(q).max() > lim + 1e-12:
        return False, "box"
    m = eqplan.verify.measure(
        problem.arm,
        q[None],
        type(problem.targets)(problem.targets.positions[:1], problem.targets.directions[:1], problem.targets.times[:1]),
    )
    if m.pos_err_m.max() > POS_TOL or m.dir_err_deg.max() > DIR_TOL_DEG:
        return False, "accuracy"
    near = clearance(problem.scene, joint_centres(problem.arm, q))
    if near.clearance < problem.scene.margin:
        return False, "node below the margin"
    if failing_lines(clear, path):
        return False, "path below the margin"
    return True, ""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=25, help="problems per kind")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sealed", type=int, default=5)
    ap.add_argument("--variant", action="store_true", help="the generator's variant (openings.generate)")
    ap.add_argument("--no-pink", action="store_true")
    ap.add_argument("--out", default="bench_threading.json", help="file name in results/")
    args = ap.parse_args()
    problems = []
    for kind in openings.KINDS:
        for s in range(args.seed, args.seed + args.count):
            made = openings.generate(kind, s, variant=args.variant)
            problems.append((kind, s, openings.problem(made, name=f"{kind}_{s}")))
    planners = ["qp", "nlp"] + ([] if args.no_pink else ["pink"])
    rows = {pl: {k: {"solved": 0, "count": 0, "times": [], "failures": {}} for k in openings.KINDS} for pl in planners}
    approach_methods: dict = {}
    eqplan.solve(problems[0][2], "qp")  # warm-up: the compiled models
    for n, (kind, seed, problem) in enumerate(problems):
        for pl in planners:
            r = rows[pl][kind]
            r["count"] += 1
            if pl == "pink":
                from eqplan.constraints.clearance import BodyClearance

                elapsed, status, path = Pink(problem).solve()
                ok, why = pink_solved(problem, BodyClearance(problem), status, path)
            else:
                traj = eqplan.solve(problem, pl)
                elapsed, ok = traj.solve_time_s, solved(traj)
                why = "" if ok else reason(traj)
                m = traj.summary.get("approach", {}).get("method", "none")
                approach_methods.setdefault(pl, {}).setdefault(m, 0)
                approach_methods[pl][m] += 1
            r["times"].append(elapsed)
            if ok:
                r["solved"] += 1
            else:
                r["failures"][why] = r["failures"].get(why, 0) + 1
        print(
            f"{n + 1}/{len(problems)} {kind} {seed}: "
            + ", ".join(f"{pl} {rows[pl][kind]['solved']}/{rows[pl][kind]['count']}" for pl in planners),
            flush=True,
        )
    sealed = []
    for s in range(args.sealed):
        closed = openings.generate("box_opening", 1000 + s, sealed=True, variant=args.variant)
        problem = openings.problem(closed, name=f"sealed_{s}")
        for pl in ("qp", "nlp"):
            traj = eqplan.solve(problem, pl, motion=False)
            sealed.append(
                {
                    "seed": 1000 + s,
                    "planner": pl,
                    "status": traj.plan.status.value,
                    "solve_time_s": traj.solve_time_s,
                    "message": traj.plan.message,
                }
            )
    out = {
        "machine": machine(),
        "count_per_kind": args.count,
        "seed": args.seed,
        "variant": args.variant,
        "planners": {},
        "sealed": sealed,
        "approach_methods": approach_methods,
    }
    head = ["planner", "kind", "solved", "median [s]", "p95 [s]", "failures"]
    lines = []
    for pl in planners:
        every = [t for k in openings.KINDS for t in rows[pl][k]["times"]]
        total = sum(rows[pl][k]["solved"] for k in openings.KINDS)
        out["planners"][pl] = {
            "solved": total,
            "count": len(problems),
            "median_time_s": statistics.median(every),
            "p95_time_s": float(np.percentile(every, 95)),
            "kinds": {
                k: {
                    "solved": v["solved"],
                    "count": v["count"],
                    "median_time_s": statistics.median(v["times"]),
                    "p95_time_s": float(np.percentile(v["times"], 95)),
                    "failures": v["failures"],
                }
                for k, v in rows[pl].items()
            },
        }
        for k, v in out["planners"][pl]["kinds"].items():
            lines.append(
                [
                    pl,
                    k,
                    f"{v['solved']}/{v['count']}",
                    f"{v['median_time_s']:.2f}",
                    f"{v['p95_time_s']:.2f}",
                    str(v["failures"]),
                ]
            )
        o = out["planners"][pl]
        lines.append(
            [pl, "all", f"{o['solved']}/{o['count']}", f"{o['median_time_s']:.2f}", f"{o['p95_time_s']:.2f}", ""]
        )
    path = write_json(args.out, out)
    print(table(head, lines))
    print(
        table(
            ["planner", "sealed seed", "status", "planning [s]"],
            [[s["planner"], s["seed"], s["status"], f"{s['solve_time_s']:.2f}"] for s in sealed],
        )
    )
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
