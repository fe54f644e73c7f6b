"""Workspace and dexterity maps of an arm design: which tip poses it reaches, and from which directions.

A map is a grid of points (spacing ``step`` [m]) inside the ball of the
arm's length around the base, times a set of tip directions (``K`` spread
over the sphere by the Fibonacci lattice, or one given).  Every (point,
direction) is one single-target ``qp`` problem, refused at once where a
reachability bound excludes it (:mod:`eqplan.kinematics.reach`), and
*verified on the 2Nn-axis chain*: an entry is reached when the chain puts
the tip within the tolerance of the target with every angle inside the box.

Each problem is tried first from a *seed*: random configurations in the box
(``seeds`` of them, through the batched ``fk``, millions per second) are
binned by the grid cell of their tip and the map direction nearest to
theirs, and the configuration closest to the cell's centre and direction is
kept; ``qp`` then refines it onto the exact target in a few steps.  A
problem whose seed fails, or that has none, is tried from the problem's
start configuration (the homotopy and, with ``restarts``, random restarts,
within the search budget).

The map is a **lower bound**: a pose not reached may still be reachable
(from another start, with more restarts).  :func:`forward_check` checks it
from the other side: random configurations in the box give tip poses that
are reachable for sure; the map should have their cells reached.

Work is cut into chunks of problems, each described by plain data (the arm,
the targets, the options: no compiled objects), so that a chunk can run in
any process (:mod:`eqplan.parallel`); every problem's random restarts are
seeded by its own index, so the map is the same, bit for bit, however it is
cut and wherever it runs.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import InputError
from .kinematics.arm import Arm
from .kinematics.reach import ReachBounds

log = logging.getLogger(__name__)

#: Options of the qp planner that a map uses unless told otherwise: a smaller search than a
#: trajectory's (a map has tens of thousands of targets, most unreached ones are out of reach).
MAP_OPTIONS = {"restarts": 0, "search_budget": 100}
#: A target left closer than this [m, rad] gets :data:`NEAR_RESTARTS` random restarts (within
#: :data:`NEAR_BUDGET` steps): measured on the paper's arm, the targets a map missed but a long
#: search reached had been left 1e-11 to 1e-7 m short, stalled on the box.
NEAR_MISS = 1e-4
NEAR_RESTARTS = 8
NEAR_BUDGET = 600


def fibonacci_directions(k: int) -> np.ndarray:
    """(k, 3) unit vectors spread evenly over the sphere (the Fibonacci lattice); k = 1 gives +z."""
    if k < 1:
        raise InputError(f"k must be >= 1, got {k}")
    if k == 1:
        return np.array([[0.0, 0.0, 1.0]])
    i = np.arange(k) + 0.5
    z = 1 - 2 * i / k
    phi = math.pi * (1 + math.sqrt(5)) * i
    r = np.sqrt(1 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def grid_points(length: float, step: float) -> np.ndarray:
    """(M, 3) lattice points of spacing ``step`` [m] (the base at a lattice point) within ``length`` of it."""
    if not step > 0:
        raise InputError(f"step must be > 0, got {step}")
    n = int(math.floor(length / step + 1e-9))
    ax = np.arange(-n, n + 1) * step
    x, y, z = np.meshgrid(ax, ax, ax, indexing="ij")
    pts = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    return pts[np.linalg.norm(pts, axis=1) <= length + 1e-12]


def grid_count(length: float, step: float) -> int:
    """How many points :func:`grid_points` has, counted column by column (no lattice in memory)."""
    n = int(math.floor(length / step + 1e-9))
    i = np.arange(-n, n + 1) * step
    rest = (length + 1e-12) ** 2 - i[:, None] ** 2 - i[None, :] ** 2  # room left along z per (x, y) column
    inside = rest >= 0
    half = np.floor(np.sqrt(np.where(inside, rest, 0.0)) / step + 1e-9)
    k = np.minimum(half, n)
    return int(np.sum(np.where(inside, 2 * k + 1, 0)))


@dataclass(frozen=True)
class MapSpec:
    """What a map is of: plain data, sent to the workers as it is."""

    arm: dict
    """``Arm`` fields: segments, joints_per_segment, link_lengths, joint_limit [rad]."""
    start: list
    """(N, 2) start configuration [rad]."""
    step: float
    """Grid spacing [m]."""
    directions: list
    """(K, 3) unit tip directions."""
    options: dict = field(default_factory=dict)
    """qp options (over :data:`MAP_OPTIONS`)."""
    seeds: int = 2_000_000
    """Random configurations binned into seeds (0: every problem from the start)."""
    seed: int = 0
    """Seed of those configurations' generator."""

    @classmethod
    def of(
        cls,
        problem,
        step: float,
        directions: np.ndarray,
        options: dict | None = None,
        seeds: int = 2_000_000,
        seed: int = 0,
    ) -> MapSpec:
        a = problem.arm
        arm = {
            "segments": a.segments,
            "joints_per_segment": a.joints_per_segment,
            "link_lengths": list(a.link_lengths),
            "joint_limit": a.joint_limit,
        }
        opts = dict(MAP_OPTIONS, **(options or {}))
        dirs = np.asarray(directions, float).tolist()
        return cls(arm, problem.start.tolist(), float(step), dirs, opts, int(seeds), int(seed))

    def build_arm(self) -> Arm:
        return Arm(
            self.arm["segments"],
            self.arm["joints_per_segment"],
            tuple(self.arm["link_lengths"]),
            self.arm["joint_limit"],
        )

    def targets(self) -> tuple[np.ndarray, np.ndarray]:
        """(M K, 3) points and directions, point-major: entry ``i K + j`` is point i, direction j."""
        pts = grid_points(self.build_arm().length, self.step)
        dirs = np.asarray(self.directions, dtype=float)
        return np.repeat(pts, len(dirs), axis=0), np.tile(dirs, (len(pts), 1))


def seed_configurations(spec: MapSpec) -> np.ndarray:
    """(M K, N, 2) a seed configuration per problem [rad], NaN where no random configuration fell near.

    ``spec.seeds`` configurations uniform in the box; each goes to the grid
    point nearest its tip and the map direction nearest its tip direction;
    per (point, direction) the one with the least ``distance / step + angle``
    [rad] is kept.
    """
    arm = spec.build_arm()
    pts = grid_points(arm.length, spec.step)
    dirs = np.asarray(spec.directions, dtype=float)
    out = np.full((len(pts) * len(dirs), arm.segments, 2), np.nan)
    if spec.seeds == 0:
        return out
    rng = np.random.default_rng((spec.seed, 1))
    q = rng.uniform(-arm.joint_limit, arm.joint_limit, (spec.seeds, arm.segments, 2))
    frames = arm.fk(q)
    p, a = frames[:, :3, 3], frames[:, :3, 2]
    cos = np.clip(a @ dirs.T, -1.0, 1.0)
    j = cos.argmax(axis=1)
    angle = np.arccos(cos[np.arange(len(q)), j])
    n = int(math.floor(arm.length / spec.step + 1e-9))
    width = 2 * n + 1
    cells = np.round(p / spec.step).astype(np.int64) + n
    key_of = lambda c: (c[..., 0] * width + c[..., 1]) * width + c[..., 2]  # noqa: E731
    grid_keys = key_of(np.round(pts / spec.step).astype(np.int64) + n)
    order = np.argsort(grid_keys)
    pos = np.searchsorted(grid_keys[order], key_of(cells))
    pos = np.clip(pos, 0, len(order) - 1)
    inside = grid_keys[order][pos] == key_of(cells)
    point = order[pos]
    score = np.linalg.norm(p - pts[point], axis=1) / spec.step + angle
    problem = (point * len(dirs) + j)[inside]
    order = np.lexsort((score[inside], problem))  # by problem, best score first
    first = np.unique(problem[order], return_index=True)[1]
    best = np.flatnonzero(inside)[order[first]]
    out[problem[order[first]]] = q[best]
    return out


def chunks(spec: MapSpec, size: int) -> list[dict]:
    """The map's problems cut into chunks of ``size``:
    ``{"spec", "first", "count", "points", "directions", "seeds"}`` (the chunk's own targets and seeds)."""
    seeds = seed_configurations(spec)
    pts, dirs = spec.targets()
    desc = dataclasses.asdict(spec)
    return [
        {
            "spec": desc,
            "first": i,
            "count": min(size, len(seeds) - i),
            "points": pts[i : i + size],
            "directions": dirs[i : i + size],
            "seeds": seeds[i : i + size],
        }
        for i in range(0, len(seeds), size)
    ]


def solve_chunk(chunk: dict) -> dict[str, Any]:
    """Plan and verify the problems ``first .. first + count - 1`` of a map.

    Runs in any process: the models are built (and compiled) once per
    process from the arm's parameters.  Returns plain arrays.
    """
    from .planners.node_solver import NodeSolver
    from .planners.qp import QPOptions
    from .problem import problem_from_dict
    from .verify import direction_angle

    spec = MapSpec(**chunk["spec"])
    arm = spec.build_arm()
    first, count = chunk["first"], chunk["count"]
    pts, dirs = np.asarray(chunk["points"], dtype=float), np.asarray(chunk["directions"], dtype=float)
    opts = QPOptions(**spec.options)
    start = np.asarray(spec.start, dtype=float)
    problem = problem_from_dict(
        {
            "arm": {
                "segments": arm.segments,
                "joints_per_segment": arm.joints_per_segment,
                "link_length": list(arm.link_lengths),
                "joint_limit_deg": math.degrees(arm.joint_limit),
            },
            "start": {"active_deg": np.degrees(start).tolist()},
            "task": {"kind": "waypoints", "points": [[0.0, 0.0, arm.length]], "direction": [0, 0, 1], "node_time": 1},
        },
        name="workspace",
    )
    solver = NodeSolver(problem, opts)
    solver.compiled = solver.box_loop()  # each target's iteration and search in one C call (None: in Python)
    lb, ub = solver.limits.lb, solver.limits.ub
    q0 = start.reshape(-1)
    refused = ReachBounds.of(arm).refusals(pts, dirs, opts.pos_tol, solver.dir_tol)
    tol = dict(pos_tol=opts.pos_tol * 0.5, dir_tol=solver.dir_tol * 0.5)
    active = np.tile(q0, (count, 1))
    iterations = np.zeros(count, dtype=np.int64)
    seeds = np.asarray(chunk["seeds"], dtype=float).reshape(count, -1)
    for k in range(count):
        if k in refused:
            continue
        # from the seed when there is one (its tip is near: the homotopy from it is short),
        # else from the start; the search (homotopy, restarts) within the budget
        origin = seeds[k] if np.isfinite(seeds[k]).all() else q0
        q1, ok, it, ep, ed = solver.converge(
            origin, pts[k], dirs[k], (lb, ub), posture=False, max_iter=opts.max_iter, **tol
        )
        if not ok:
            rng = np.random.default_rng((opts.seed, first + k))  # the problem's own stream
            q1, ok, it2, ep, ed = solver.search(origin, pts[k], dirs[k], (lb, ub), rng, (q1, ep, ed))
            it += it2
        if not ok and ep < NEAR_MISS and ed < NEAR_MISS:
            # nearly there but stalled (on the box, near a singular pose): seeded random restarts,
            # which the long searches that reached such targets needed
            rng = np.random.default_rng((opts.seed, first + k, 1))
            near = dataclasses.replace(opts, restarts=max(opts.restarts, NEAR_RESTARTS), search_budget=NEAR_BUDGET)
            q2, ok, it3, ep2, ed2 = solver.search(q1, pts[k], dirs[k], (lb, ub), rng, (q1, ep, ed), opts=near)
            it += it3
            if ok or ep2 < ep:
                q1, ep, ed = q2, ep2, ed2
        active[k], iterations[k] = q1, it
    # verified on the 2Nn-axis chain
    frames = arm.fk_chain(active.reshape(count, -1, 2))
    pos_err = np.linalg.norm(frames[:, :3, 3] - pts, axis=1)
    dir_err = np.degrees(direction_angle(frames[:, :3, 2], dirs))
    inside = np.abs(active).max(axis=1) <= arm.joint_limit + 1e-12
    reached = (pos_err <= opts.pos_tol) & (dir_err <= opts.dir_tol_deg) & inside
    return {
        "first": first,
        "reached": reached,
        "pos_err_m": pos_err,
        "dir_err_deg": dir_err,
        "iterations": iterations,
        "active": active.reshape(count, -1, 2),
    }


@dataclass
class WorkspaceMap:
    """A solved map; arrays have one row per (point, direction), point-major."""

    spec: MapSpec
    points: np.ndarray
    directions: np.ndarray
    reached: np.ndarray
    pos_err_m: np.ndarray
    dir_err_deg: np.ndarray
    iterations: np.ndarray
    active: np.ndarray
    info: dict = field(default_factory=dict)
    holdable: np.ndarray | None = None
    """(M K,) whether the cables hold each reached configuration within ``[min_tension, max_tension]``
    (:meth:`with_statics`), or None."""
    clearance_m: np.ndarray | None = None
    """(M K,) the clearance of each reached configuration from the problem's scene and from itself (ARM.md
    section 7, on the chain; NaN where not reached), or None without a scene (:meth:`with_scene`)."""
    margin_m: float | None = None
    """The scene's margin, with :attr:`clearance_m`."""

    def with_statics(self, problem) -> WorkspaceMap:
        """The map with :attr:`holdable` for a problem with masses, ``[cables]`` and ``max_tension``
        (ARM.md section 10); unchanged otherwise."""
        from .statics import statics_model

        model = statics_model(problem)
        if model is None or problem.cables.max_tension is None:
            return self
        held = np.zeros(len(self.reached), dtype=bool)
        rows = np.flatnonzero(self.reached)
        if len(rows):
            held[rows] = model.distribute(self.active[rows].reshape(len(rows), -1)).feasible
        return dataclasses.replace(self, holdable=held)

    def with_scene(self, problem) -> WorkspaceMap:
        """The map with :attr:`clearance_m` for a problem whose scene checks anything (unchanged
        otherwise): every reached configuration measured on the chain, all in one batched call."""
        from .scene import checks_anything
        from .verify import body_clearances

        if not checks_anything(problem.scene, problem.arm):
            return self
        clear = np.full(len(self.reached), np.nan)
        rows = np.flatnonzero(self.reached)
        if len(rows):
            clear[rows] = [n.clearance for n in body_clearances(problem.arm, problem.scene, self.active[rows])]
        return dataclasses.replace(self, clearance_m=clear, margin_m=problem.scene.margin)

    @property
    def clear(self) -> np.ndarray | None:
        """(M K,) reached with a configuration that keeps the scene's margin, or None without a scene."""
        if self.clearance_m is None:
            return None
        return self.reached & (np.nan_to_num(self.clearance_m, nan=-np.inf) >= self.margin_m)

    @classmethod
    def assemble(cls, spec: MapSpec, parts: list[dict], info: dict | None = None) -> WorkspaceMap:
        parts = sorted(parts, key=lambda p: p["first"])
        pts, dirs = spec.targets()
        cat = {
            k: np.concatenate([p[k] for p in parts])
            for k in ("reached", "pos_err_m", "dir_err_deg", "iterations", "active")
        }
        if len(cat["reached"]) != len(pts):
            raise RuntimeError(f"the map has {len(cat['reached'])} results for {len(pts)} problems")
        return cls(spec, pts, dirs, **cat, info=dict(info or {}))

    @property
    def per_point(self) -> np.ndarray:
        """(M, K) reached, point by direction."""
        return self.reached.reshape(-1, len(self.spec.directions))

    def summary(self) -> dict[str, Any]:
        k = len(self.spec.directions)
        grid = self.per_point
        cell = self.spec.step**3
        arm = self.spec.build_arm()
        return {
            "arm": arm.describe(),
            "step_m": self.spec.step,
            "directions": self.spec.directions,
            "points": int(len(grid)),
            "problems": int(len(self.reached)),
            "reached": int(self.reached.sum()),
            "reachable_volume_m3": float(grid.any(axis=1).sum() * cell),
            "dexterous_volume_m3": float(grid.all(axis=1).sum() * cell),
            "ball_volume_m3": float(4 / 3 * math.pi * arm.length**3),
            "coverage_per_direction": [float(grid[:, j].mean()) for j in range(k)],
            **(
                {}
                if self.holdable is None
                else {
                    "holdable_volume_m3": float(self.holdable.reshape(-1, k).any(axis=1).sum() * cell),
                    "holdable_dexterous_volume_m3": float(self.holdable.reshape(-1, k).all(axis=1).sum() * cell),
                    "holdable_note": "each reached pose's one configuration found by the map, held or not "
                    "within [min_tension, max_tension]; another configuration of the same pose may be held",
                }
            ),
            **(
                {}
                if self.clearance_m is None
                else {
                    "clear_reached": int(self.clear.sum()),
                    "clear_volume_m3": float(self.clear.reshape(-1, k).any(axis=1).sum() * cell),
                    "clear_dexterous_volume_m3": float(self.clear.reshape(-1, k).all(axis=1).sum() * cell),
                    "margin_m": self.margin_m,
                    "clear_note": "each reached pose's one configuration found by the map (planned blind to the "
                    "scene), clear of the scene by the margin or not; another configuration of the same pose "
                    "may be clear",
                }
            ),
            "lower_bound": "a (point, direction) not reached may still be reachable from another start or with "
            "more restarts: the volumes are lower bounds",
            "options": self.spec.options,
            **self.info,
        }


def forward_check(
    wmap: WorkspaceMap, samples: int, seed: int = 1, max_angle_deg: float = 5.0, max_distance: float | None = None
) -> dict:
    """Tip poses of random configurations in the box, reachable for sure, against the map.

    Each sample goes to the grid point nearest its tip and to the map
    direction nearest its tip direction; it counts when it is within
    ``max_distance`` [m] (default: a quarter of the step) of the point and
    ``max_angle_deg`` of the direction, i.e. when the map's target is that
    close to a pose the arm takes.  Returns how many of the distinct
    (point, direction) pairs so hit the map has reached.  Use another
    ``seed`` than the map's own seeds.
    """
    if max_distance is None:
        max_distance = 0.25 * wmap.spec.step
    arm = wmap.spec.build_arm()
    dirs = np.asarray(wmap.spec.directions, dtype=float)
    rng = np.random.default_rng((seed, 2))
    q = rng.uniform(-arm.joint_limit, arm.joint_limit, (samples, arm.segments, 2))
    frames = arm.fk(q)
    p, a = frames[:, :3, 3], frames[:, :3, 2]
    cos = a @ dirs.T
    j = cos.argmax(axis=1)
    close = np.degrees(np.arccos(np.clip(cos[np.arange(samples), j], -1, 1))) <= max_angle_deg
    step = wmap.spec.step
    cell = np.round(p / step).astype(np.int64)
    close &= np.linalg.norm(p - cell * step, axis=1) <= max_distance
    grid_index = {tuple(c): i for i, c in enumerate(np.round(wmap.points[:: len(dirs)] / step).astype(np.int64))}
    pairs = set()
    for c, jj in zip(cell[close], j[close], strict=True):
        i = grid_index.get(tuple(c))
        if i is not None:
            pairs.add((i, int(jj)))
    hit = np.array(sorted(pairs), dtype=np.int64).reshape(-1, 2)
    reached = wmap.per_point[hit[:, 0], hit[:, 1]] if len(hit) else np.zeros(0, bool)
    return {
        "samples": samples,
        "seed": seed,
        "max_angle_deg": max_angle_deg,
        "max_distance_m": max_distance,
        "samples_used": int(close.sum()),
        "cells_hit": int(len(hit)),
        "cells_reached": int(reached.sum()),
        "fraction_reached": float(reached.mean()) if len(hit) else float("nan"),
        "unreached_cells": hit[~reached].tolist()[:20],
    }


def workspace_files(wmap: WorkspaceMap, out_dir, summary: dict) -> dict:
    """``{path: bytes or text}`` of ``workspace.npz``, ``workspace.csv`` and ``summary.json``."""
    import io
    from pathlib import Path

    from .results import to_json

    out = Path(out_dir)
    buf = io.BytesIO()
    np.savez_compressed(
        buf,
        points=wmap.points,
        directions=wmap.directions,
        reached=wmap.reached,
        pos_err_m=wmap.pos_err_m,
        dir_err_deg=wmap.dir_err_deg,
        iterations=wmap.iterations,
        active=wmap.active,
        **({} if wmap.holdable is None else {"holdable": wmap.holdable}),
        **({} if wmap.clearance_m is None else {"clearance_m": wmap.clearance_m}),
    )
    n = wmap.active.shape[1]
    head = ["px", "py", "pz", "ax", "ay", "az", "reached", "pos_err_m", "dir_err_deg", "iterations"]
    head += [f"pitch_{i}" for i in range(1, n + 1)] + [f"yaw_{i}" for i in range(1, n + 1)]
    if wmap.clearance_m is not None:
        head.append("clearance_m")
    lines = [",".join(head)]
    for k in range(len(wmap.reached)):
        row = [*wmap.points[k], *wmap.directions[k]]
        vals = [repr(float(v)) for v in row] + [str(int(wmap.reached[k]))]
        vals += [repr(float(wmap.pos_err_m[k])), repr(float(wmap.dir_err_deg[k])), str(int(wmap.iterations[k]))]
        vals += [repr(float(v)) for v in wmap.active[k, :, 0]] + [repr(float(v)) for v in wmap.active[k, :, 1]]
        if wmap.clearance_m is not None:
            vals.append(repr(float(wmap.clearance_m[k])))
        lines.append(",".join(vals))
    return {
        out / "workspace.npz": buf.getvalue(),
        out / "workspace.csv": "\n".join(lines) + "\n",
        out / "summary.json": to_json(summary),
    }
