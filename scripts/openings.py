"""A seeded generator of threading problems: a target behind a window, inside a box through its opening,
between two layers of pipes, or under a shelf.

Each problem is feasible by construction.  A random node configuration ``q*`` (in the box, with 2 cm
of clearance from itself) gives the target: its tip position and direction.  Its *insertion* is
the tip slid back along its own axis by :data:`SLIDE` m (damped least squares from ``q*``, 1 cm
steps, in the box); the approach is the straight joint-space line from the straight start to the
end of the slide, then the slide.  The obstacles are built around the body's sweep along that
approach (densely sampled), so that every sample keeps :data:`NODE_CLEARANCE` from every obstacle,
and the instance is drawn again if the finished scene breaks that anywhere.  ``sealed`` variants
close the box's opening (an unreachable target), and are drawn again when the closed box holds the
arm's base (a large box of an arm with a wide joint box can: the whole arm is then inside, and its
target may be reached).  ``generate(..., variant=True)`` varies the construction
beyond the default problems: the opening's plane tilted up to 25 deg from the tip's axis, other plate
thicknesses, slide lengths and depths, and random starts.

Used by ``scripts/bench_threading.py`` and the tests; ``python scripts/openings.py`` rewrites the
example problem files ``problems/{window,box_opening,pipes,shelf}.toml``.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchlib import obstacle  # noqa: E402

from eqplan.planners.base import tip_model  # noqa: E402
from eqplan.problem import problem_from_dict  # noqa: E402
from eqplan.scene import Obstacle, joint_centres, link_obstacle_distances  # noqa: E402

KINDS = ("window", "box_opening", "pipes", "shelf")
#: The arm of the problems: the paper's 5 x 6 prototype with link capsules.
ARM = {"segments": 5, "joints_per_segment": 6, "link_length": 0.1, "joint_limit_deg": 15.0, "link_radius": 0.015}
MARGIN = 0.01
#: Clearance [m] of every sample of the known approach and node from every obstacle (and the body
#: from itself at the node).
NODE_CLEARANCE = 0.02
#: How far the tip slides back along its axis at the end of the known approach [m].
SLIDE = 0.5
#: Plate thickness [m] of walls, boxes and shelves.
PLATE = 0.03


def _frame(a: np.ndarray) -> np.ndarray:
    """(3, 3) columns u, v, w with w = a."""
    w = a / np.linalg.norm(a)
    x = np.array([1.0, 0.0, 0.0]) if abs(w[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(x, w)
    u /= np.linalg.norm(u)
    return np.column_stack([u, np.cross(w, u), w])


def _rpy_deg(rot: np.ndarray) -> list[float]:
    """Roll, pitch, yaw [deg] with ``rot = Rz(yaw) Ry(pitch) Rx(roll)``."""
    pitch = math.asin(max(-1.0, min(1.0, -rot[2, 0])))
    roll = math.atan2(rot[2, 1], rot[2, 2])
    yaw = math.atan2(rot[1, 0], rot[0, 0])
    return [math.degrees(v) for v in (roll, pitch, yaw)]


def _box(origin, frame, lo, hi) -> dict:
    """A box obstacle spanning local coordinates ``lo..hi`` (3) of ``frame`` (columns) at ``origin``."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    centre = origin + frame @ (0.5 * (lo + hi))
    return {"kind": "box", "center": centre.tolist(), "size": (hi - lo).tolist(), "rpy_deg": _rpy_deg(frame)}


def _slide(arm, q_star, rng, length: float = SLIDE) -> np.ndarray | None:
    """(K, 2N) configurations from ``q_star`` with the tip slid back 0..``length`` [m] along its axis, or None."""
    model = tip_model(arm)
    lim = math.radians(ARM["joint_limit_deg"])
    s0 = model(q_star, np.zeros(3), np.zeros(3))
    p0, a0 = s0.p.copy(), s0.a.copy()
    out = [q_star]
    q = q_star.copy()
    for s in np.arange(0.01, length + 1e-9, 0.01):
        pt = p0 - s * a0
        for _ in range(50):
            st = model(q, pt, a0)
            if st.pos_err < 1e-9 and st.dir_err < 1e-9:
                break
            dq = -np.linalg.solve(st.jtj + 1e-6 * np.eye(len(q)), st.jtr)
            q = np.clip(q + dq, -lim, lim)
        else:
            return None
        out.append(q.copy())
    return np.array(out)


def _samples(arm, start, slide) -> np.ndarray:
    """(S, K + 1, 3) joint centres along the known approach: the line start -> slide end, then the slide."""
    line = start + np.linspace(0.0, 1.0, 400)[:, None] * (slide[-1] - start)
    fine = []
    for k in range(len(slide) - 1, 0, -1):
        fine.append(slide[k] + np.linspace(0.0, 1.0, 5)[:-1, None] * (slide[k - 1] - slide[k]))
    q = np.vstack([line, *fine, slide[:1]])
    return joint_centres(arm, q.reshape(len(q), -1, 2))


def _line(arm, start, q) -> np.ndarray:
    """(S, K + 1, 3) joint centres along the straight line from ``start`` to ``q``."""
    line = start + np.linspace(0.0, 1.0, 400)[:, None] * (q - start)
    return joint_centres(arm, line.reshape(len(line), -1, 2))


def _clearance(scene_obs: list[dict], centres: np.ndarray, r: float) -> float:
    """The least clearance of bodies (S, K+1, 3) from the obstacles (problem-file tables)."""
    a, b = centres[:, :-1].reshape(-1, 3), centres[:, 1:].reshape(-1, 3)
    best = np.inf
    for t in scene_obs:
        ob: Obstacle = obstacle(t)
        best = min(best, float((link_obstacle_distances(a, b, ob) - r).min()))
    return best


def _local(centres: np.ndarray, origin, frame) -> np.ndarray:
    """Link segments' points (dense along each link) in the frame's coordinates (M, 3)."""
    a, b = centres[:, :-1].reshape(-1, 3), centres[:, 1:].reshape(-1, 3)
    t = np.linspace(0.0, 1.0, 6)
    pts = (a[:, None] + t[None, :, None] * (b - a)[:, None]).reshape(-1, 3)
    return (pts - origin) @ frame


def _hole(loc, lo_w, hi_w, grow):
    """The (u, v) rectangle of the points with lo_w <= w <= hi_w, grown by ``grow``; None when none."""
    sel = loc[(loc[:, 2] >= lo_w) & (loc[:, 2] <= hi_w)]
    if not len(sel):
        return None
    return sel[:, 0].min() - grow, sel[:, 0].max() + grow, sel[:, 1].min() - grow, sel[:, 1].max() + grow


def _plate_with_hole(origin, frame, hole, extent, w0, w1) -> list[dict]:
    """Four boxes: the plate ``|u|, |v| <= extent`` between w0 and w1, less the hole rectangle."""
    u0, u1, v0, v1 = hole
    e = max(extent, abs(u0) + 0.1, abs(u1) + 0.1, abs(v0) + 0.1, abs(v1) + 0.1)
    return [
        _box(origin, frame, (-e, -e, w0), (u0, e, w1)),
        _box(origin, frame, (u1, -e, w0), (e, e, w1)),
        _box(origin, frame, (u0, -e, w0), (u1, v0, w1)),
        _box(origin, frame, (u0, v1, w0), (u1, e, w1)),
    ]


def _build(kind: str, loc, node_loc, origin, frame, depth, rng, sealed: bool, plate: float = PLATE):
    """The obstacle tables of one kind around the sweep ``loc`` (frame coordinates), with plates ``plate`` [m]
    thick; None if impossible."""
    R = ARM["link_radius"] + NODE_CLEARANCE
    extra = lambda: float(rng.uniform(0.003, 0.02))  # noqa: E731
    if kind == "window":
        hole = _hole(loc, -plate / 2 - R, plate / 2 + R, R + extra())
        if hole is None:
            return None
        return _plate_with_hole(origin, frame, hole, float(rng.uniform(0.5, 0.8)), -plate / 2, plate / 2)
    if kind == "box_opening":
        hole = _hole(loc, -plate / 2 - R, plate / 2 + R, R + extra())
        inside = node_loc[node_loc[:, 2] > 0]
        if hole is None or not len(inside):
            return None
        inner = loc[loc[:, 2] > plate / 2]
        g = R + extra()
        u0, u1 = min(inner[:, 0].min() - g, hole[0] - 0.03), max(inner[:, 0].max() + g, hole[1] + 0.03)
        v0, v1 = min(inner[:, 1].min() - g, hole[2] - 0.03), max(inner[:, 1].max() + g, hole[3] + 0.03)
        back = inner[:, 2].max() + R + extra()
        e = max(abs(u0), abs(u1), abs(v0), abs(v1)) + plate
        t = plate
        walls = [
            _box(origin, frame, (u0 - t, v0 - t, back), (u1 + t, v1 + t, back + t)),  # back
            _box(origin, frame, (u0 - t, v0 - t, plate / 2), (u0, v1 + t, back)),  # sides
            _box(origin, frame, (u1, v0 - t, plate / 2), (u1 + t, v1 + t, back)),
            _box(origin, frame, (u0, v0 - t, plate / 2), (u1, v0, back)),
            _box(origin, frame, (u0, v1, plate / 2), (u1, v1 + t, back)),
        ]
        if sealed:
            base = -origin @ frame  # the arm's base in the frame's coordinates
            if u0 - t <= base[0] <= u1 + t and v0 - t <= base[1] <= v1 + t and -plate / 2 <= base[2] <= back + t:
                return None  # a closed box around the base holds the whole arm: its target may be reached
            front = [_box(origin, frame, (u0 - t, v0 - t, -plate / 2), (u1 + t, v1 + t, plate / 2))]
        else:
            front = _plate_with_hole(origin, frame, hole, e, -plate / 2, plate / 2)
            # the front plate no wider than the box
            front = [_clip_plate(f, origin, frame, (u0 - t, u1 + t, v0 - t, v1 + t)) for f in front]
            front = [f for f in front if f is not None]
        return walls + front
    if kind == "pipes":
        out = []
        rp = float(rng.uniform(0.02, 0.04))
        gap = float(rng.uniform(0.06, 0.12))
        for layer, (w, axis) in enumerate(((0.0, 0), (min(depth - 0.05, 0.09), 1))):
            if layer == 1 and w < 0.05:
                break
            across = 1 - axis  # pipes along `axis`, spaced along `across`
            sel = loc[np.abs(loc[:, 2] - w) <= rp + R]
            if not len(sel):
                return None
            lo, hi = sel[:, across].min() - rp - R - extra(), sel[:, across].max() + rp + R + extra()
            half = 0.6
            for side, first in ((1, hi), (-1, lo)):
                for k in range(3):
                    c = first + side * k * (2 * rp + gap)
                    a, b = np.zeros(3), np.zeros(3)
                    a[across] = b[across] = c
                    a[axis], b[axis] = -half, half
                    a[2] = b[2] = w
                    out.append(
                        {
                            "kind": "capsule",
                            "a": (origin + frame @ a).tolist(),
                            "b": (origin + frame @ b).tolist(),
                            "radius": rp,
                        }
                    )
        return out
    if kind == "shelf":
        inner = loc[loc[:, 2] > 0]
        if not len(inner):
            return None
        lo, hi = inner[:, 1].min() - R - extra(), inner[:, 1].max() + R + extra()
        back = inner[:, 2].max() + R + extra()
        u0, u1 = inner[:, 0].min() - 0.3, inner[:, 0].max() + 0.3
        return [
            _box(origin, frame, (u0, hi, 0.0), (u1, hi + plate, back + plate)),  # the shelf above
            _box(origin, frame, (u0, lo - plate, 0.0), (u1, lo, back + plate)),  # the one below
            _box(origin, frame, (u0, lo, back), (u1, hi, back + plate)),  # the back wall
        ]
    raise ValueError(kind)


def _clip_plate(box: dict, origin, frame, rect):
    """A plate box (frame-aligned) clipped to the (u, v) rectangle, or None when nothing is left."""
    centre = (np.asarray(box["center"]) - origin) @ frame
    half = 0.5 * np.asarray(box["size"])
    lo, hi = centre - half, centre + half
    lo[0], hi[0] = max(lo[0], rect[0]), min(hi[0], rect[1])
    lo[1], hi[1] = max(lo[1], rect[2]), min(hi[1], rect[3])
    if np.any(hi[:2] - lo[:2] <= 1e-4):
        return None
    return _box(origin, frame, lo, hi)


def _shelf_frame(a: np.ndarray) -> np.ndarray:
    """Columns u, v, w with w = a and v as close to world z as w allows (horizontal shelves)."""
    w = a / np.linalg.norm(a)
    z = np.array([0.0, 0.0, 1.0])
    v = z - (z @ w) * w
    if np.linalg.norm(v) < 0.3:
        return _frame(a)
    v /= np.linalg.norm(v)
    return np.column_stack([np.cross(v, w), v, w])


def generate(kind: str, seed: int, *, sealed: bool = False, tries: int = 200, variant: bool = False) -> dict:
    """One problem (a problem-file table) of ``kind``, seeded; with its known node under ``known``.

    ``variant``: the construction varied beyond the default problems (the same seed gives another problem):
    the opening's plane tilted 0-25 deg from the tip's axis, plates 2-7 cm thick, a slide of 0.3-0.6 m,
    depths of 8-40 cm, and in half the draws a random start (within half the box) instead of the straight
    one; a sealed variant keeps the whole start body in front of the closed box's front face."""
    from eqplan.kinematics.arm import Arm  # noqa: F401 (the arm comes from the problem itself)

    rng = np.random.default_rng([KINDS.index(kind), seed] + ([1] if variant else []))
    lim = math.radians(ARM["joint_limit_deg"])
    base = _table([], None, None)
    arm = problem_from_dict(base).arm
    start = np.zeros(arm.dof)
    model = tip_model(arm)
    plate, length = PLATE, SLIDE
    for _ in range(tries):
        if variant:
            plate, length = float(rng.uniform(0.02, 0.07)), float(rng.uniform(0.3, 0.6))
            start = rng.uniform(-0.5 * lim, 0.5 * lim, arm.dof) if rng.uniform() < 0.5 else np.zeros(arm.dof)
        q_star = rng.uniform(-lim, lim, arm.dof)
        c_node = joint_centres(arm, q_star.reshape(-1, 2))
        if _self_clearance(c_node, ARM["link_radius"]) < NODE_CLEARANCE:
            continue
        slide = _slide(arm, q_star, rng, length)
        if slide is None:
            continue
        st = model(q_star, np.zeros(3), np.zeros(3))
        p, a = st.p.copy(), st.a.copy()
        if p[2] < 0.4:  # keep the opening away from the base
            continue
        depth = float(rng.uniform(0.08, 0.4) if variant else rng.uniform(0.12, 0.3))
        origin = p - depth * a
        normal = _tilted(a, rng) if variant else a
        frame = _shelf_frame(normal) if kind == "shelf" else _frame(normal)
        cen = _samples(arm, start, slide)
        loc = _local(cen, origin, frame)
        node_loc = _local(c_node[None], origin, frame)
        if sealed and variant and _local(cen[:1], origin, frame)[:, 2].max() > -plate / 2:
            continue  # some of the start body is behind the front face: the closed box might hold it too
        obstacles = _build(kind, loc, node_loc, origin, frame, depth, rng, sealed, plate)
        if not obstacles:
            continue
        if not sealed and _clearance(obstacles, _line(arm, start, q_star), ARM["link_radius"]) >= MARGIN:
            continue  # the straight line from the start to the known node is clear: not a threading problem
        # every sample of the known approach (sealed: the start only) keeps the clearance
        check = cen[:1] if sealed else cen
        if _clearance(obstacles, check, ARM["link_radius"]) < NODE_CLEARANCE - 1e-9:
            continue
        table = _table(obstacles, p, a)
        if variant:
            table["start"] = {"active_deg": np.degrees(start).reshape(-1, 2).round(12).tolist()}
        table["known"] = {"node_deg": np.degrees(q_star).reshape(-1, 2).round(12).tolist(), "slide_m": length}
        return table
    raise RuntimeError(f"no {kind} instance in {tries} draws (seed {seed})")


def _tilted(a: np.ndarray, rng) -> np.ndarray:
    """The unit vector ``a`` turned by 0-25 deg about a random axis normal to it."""
    axis = np.cross(a, rng.normal(size=3))
    axis /= np.linalg.norm(axis)
    angle = math.radians(float(rng.uniform(0.0, 25.0)))
    return math.cos(angle) * a + math.sin(angle) * np.cross(axis, a)


def _self_clearance(c: np.ndarray, r: float) -> float:
    from eqplan.scene import segment_segment, self_pairs

    a, b = c[:-1], c[1:]
    pairs = self_pairs(len(a))
    return float((segment_segment(a[pairs[:, 0]], b[pairs[:, 0]], a[pairs[:, 1]], b[pairs[:, 1]]) - 2 * r).min())


def _table(obstacles, p, a) -> dict:
    arm = {k: v for k, v in ARM.items()}
    t = {
        "arm": arm,
        "start": {"active_deg": "straight"},
        "task": {
            "kind": "waypoints",
            "points": [[0.0, 0.0, 3.0]] if p is None else [np.round(p, 12).tolist()],
            "direction": [0.0, 0.0, 1.0] if a is None else np.round(a, 12).tolist(),
            "node_time": 0.1,
        },
    }
    if obstacles:
        t["scene"] = {"margin": MARGIN, "self_collision": True, "obstacles": obstacles}
    return t


def problem(table: dict, name: str = "generated"):
    """The :class:`eqplan.problem.Problem` of a generated table (without its ``known`` key)."""
    data = {k: v for k, v in table.items() if k != "known"}
    return problem_from_dict(data, name=name)


def toml_text(table: dict, title: str) -> str:
    """The table as a problem file (the ``known`` node as a comment)."""
    lines = [f"# {title}", "# Generated by scripts/openings.py (feasible by construction)."]
    known = table.get("known")
    if known:
        lines.append(
            "# A node configuration with >= 2 cm clearance [deg]: " + str(np.round(known["node_deg"], 3).tolist())
        )
    for section in ("arm", "start", "task"):
        lines.append("")
        lines.append(f"[{section}]")
        for k, v in table[section].items():
            lines.append(f"{k} = {_value(v)}")
    scene = table.get("scene")
    if scene:
        lines += [
            "",
            "[scene]",
            f"margin = {scene['margin']}",
            f"self_collision = {'true' if scene['self_collision'] else 'false'}",
        ]
        for ob in scene["obstacles"]:
            lines += ["", "[[scene.obstacles]]"] + [f"{k} = {_value(v)}" for k, v in ob.items()]
    return "\n".join(lines) + "\n"


def _value(v) -> str:
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, float):
        return repr(round(v, 9))
    return repr(v)


EXAMPLES = {
    "window": "A target behind a window in a wall: the tip goes through the opening.",
    "box_opening": "A target inside a box, reached through an opening in its front face.",
    "pipes": "A target beyond two crossed layers of pipes: the body threads between them.",
    "shelf": "A target under a shelf, between it and the shelf below, in front of a back wall.",
}


if __name__ == "__main__":
    for kind, title in EXAMPLES.items():
        text = toml_text(generate(kind, 0), title)
        (ROOT / "problems" / f"{kind}.toml").write_text(text)
        print(f"problems/{kind}.toml")
