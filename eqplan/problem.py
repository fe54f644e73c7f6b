"""Problem files: ``problems/*.toml`` (ARM.md section 4) -> :class:`Problem`.

A problem is an arm, a start configuration and a task.  The task is turned
into targets here, once: a tip position [m] and a unit tip direction (the tip
frame's z axis) for every node, and the node times [s].

Task kinds and their keys (all lengths in m, angles in deg, times in s):

``arc`` (paper eqs. 25-27)
    ``center`` (3), ``radius_vector`` (3, not parallel to ``normal``),
    ``normal`` (3, non-zero, normalised), ``angle_deg`` ([start, end]),
    ``nodes`` (>= 2, equally spaced in angle), ``node_time`` (> 0),
    ``direction`` (3, non-zero, normalised): ``P(eta) = center + exp(eta [n]x) radius_vector``.
``waypoints``
    ``points`` (list of >= 1 points, one node each), ``direction`` (one for
    all) or ``directions`` (one per point), ``node_time`` (> 0).

Optional: ``[arm] link_radius`` [m] and the ``[scene]`` table with its
``[[scene.obstacles]]`` (ARM.md section 7; an obstacle's key is named as
``scene.obstacles[i].key`` in errors; a start in collision is an error naming
the obstacle or the pair of links); ``[motion]`` (ARM.md section 8: ``max_velocity_deg_s``,
``max_acceleration_deg_s2``, ``control_period`` [s], ``timing`` ``"task"`` or
``"fastest"``) and ``[cables]`` (section 9: ``per_segment``, ``radius`` [m],
``disk_offset`` [m], ``first_angle_deg``, ``stagger_deg`` (default
``360 / (per_segment N)``), ``routing`` ``"active"`` or ``"segment"``,
``max_speed`` [m/s], optional; ``min_tension`` [N], default 0, and
``max_tension`` [N], optional: ARM.md section 10, for an arm with masses).
``[arm] link_mass`` [kg] (per link: one number, or one per segment),
``payload_mass`` [kg] (at the tip, default 0) and ``gravity`` [m/s^2] (3
numbers, default ``(0, 0, -9.81)``) give the arm its masses: with ``[cables]``
every node and motion row gets the cable tensions that hold it.

Every key is checked; an unknown table or key is an error (a typo must not
become a silent default).  Errors are :class:`ProblemError`, whose message
names the file, the key, what was found and what was expected.
"""

from __future__ import annotations

import math
import stat
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .errors import EqplanError
from .kinematics.arm import Arm
from .kinematics.cables import ROUTINGS, Cables
from .kinematics.directions import unit_vector
from .motion.settings import TIMINGS, MotionSettings
from .obstacles import KINDS, Obstacle
from .scene import Scene, chain_joint_centres, checks_anything, clearance
from .statics import STANDARD_GRAVITY, Masses

#: Largest magnitude of any number in a problem file: far beyond any arm (lengths in m,
#: angles in deg), small enough that no sum or product of them overflows to inf.
MAX_MAGNITUDE = 1e9
#: Most nodes a task may have (a trajectory of a million nodes is already 100 MB of results).
MAX_NODES = 1_000_000
#: Shortest time from node to node [s] (the control period's own floor).
MIN_NODE_TIME = 1e-6
#: Largest arm a problem file may describe: segments, joints per segment, and links (N n) in all.  The
#: models grow with the links (a 30-link arm builds in seconds); the caps are checked before anything
#: is allocated.
MAX_SEGMENTS = 200
MAX_JOINTS_PER_SEGMENT = 200
MAX_LINKS = 2000
#: Largest problem file read [bytes] (a million waypoints with directions is about 100 MB of TOML).
MAX_FILE_BYTES = 256 * 2**20


class ProblemError(EqplanError, ValueError):
    """A problem file that cannot be used; the message says where and why.

    Attributes: ``path`` (the file, or None), ``key`` (dotted key, or None).
    """

    def __init__(self, path, key: str | None, message: str):
        self.path = None if path is None else str(path)
        self.key = key
        where = self.path or "<problem>"
        if key:
            where += f": {key}"
        super().__init__(f"{where}: {message}")


@dataclass(frozen=True)
class Targets:
    """What the tip must do at each node."""

    positions: np.ndarray
    """(nodes, 3) tip positions in [m], base frame."""
    directions: np.ndarray
    """(nodes, 3) unit tip directions (the tip frame's z axis)."""
    times: np.ndarray
    """(nodes,) node times in [s], starting at 0."""

    @property
    def nodes(self) -> int:
        return len(self.times)


@dataclass(frozen=True)
class Problem:
    """An arm, where it starts, and the targets it must follow."""

    name: str
    """Short name (the file's stem), used for result folders."""
    arm: Arm
    start: np.ndarray
    """(N, 2) active angles at t = 0 before the first node, in [rad]."""
    task: dict[str, Any]
    """The task table as given (kind and keys), for reports."""
    targets: Targets
    path: Path | None = None
    """The file it was read from, if any."""
    node_time: float = field(default=0.1)
    """Time from node to node in [s]."""
    motion: MotionSettings = field(default_factory=MotionSettings)
    """The ``[motion]`` table: rate limits and sampling of the timed motion."""
    cables: Cables | None = None
    """The ``[cables]`` table, or None when the arm has none."""
    scene: Scene | None = None
    """``[arm] link_radius`` and the ``[scene]`` table (ARM.md section 7), or None when neither is given."""
    masses: Masses | None = None
    """``[arm] link_mass``, ``payload_mass`` and ``gravity`` (ARM.md section 10), or None when no mass is given."""


PAPER_ARC = "paper_arc"


def packaged_problem(name: str = PAPER_ARC) -> Path:
    """Path of a problem file shipped inside eqplan (default: the paper's arc)."""
    return Path(str(resources.files("eqplan") / "data" / f"{name}.toml"))


# ------------------------------------------------------------------ checks
class _Reader:
    """Typed access to one table, with errors that name the file and key."""

    def __init__(self, path, table: dict, prefix: str, allowed: set[str], dotted: bool = False):
        self.path, self.table, self.prefix, self.dotted = path, table, prefix, dotted
        unknown = sorted(set(table) - allowed)
        if unknown:
            raise ProblemError(
                path,
                f"{prefix}.{unknown[0]}" if prefix else unknown[0],
                f"unknown key; expected one of: {', '.join(sorted(allowed))}",
            )

    def key(self, name: str) -> str:
        if self.dotted:  # an entry of an array of tables: scene.obstacles[2].radius
            return f"{self.prefix}.{name}"
        return f"[{self.prefix}] {name}" if self.prefix else name

    def fail(self, name: str, message: str):
        raise ProblemError(self.path, self.key(name), message)

    def get(self, name: str, default=None, required: bool = True):
        if name not in self.table:
            if required and default is None:
                self.fail(name, "missing; it is required")
            return default
        return self.table[name]

    def number(self, name, value=None, *, minimum=None, maximum=None, strict=True, default=None):
        v = self.get(name, default) if value is None else value
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(name, f"expected a number, found {v!r}")
        v = float(v)
        if not math.isfinite(v):
            self.fail(name, f"expected a finite number, found {v!r}")
        if abs(v) > MAX_MAGNITUDE:
            self.fail(name, f"expected a number of magnitude at most {MAX_MAGNITUDE:g}, found {v:g}")
        if minimum is not None and (v <= minimum if strict else v < minimum):
            self.fail(name, f"expected a number {'>' if strict else '>='} {minimum:g}, found {v:g}")
        if maximum is not None and (v >= maximum if strict else v > maximum):
            self.fail(name, f"expected a number {'<' if strict else '<='} {maximum:g}, found {v:g}")
        return v

    def integer(self, name, *, minimum: int, maximum: int | None = None):
        v = self.get(name)
        expected = f"an integer >= {minimum}" + ("" if maximum is None else f" and <= {maximum}")
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(name, f"expected {expected}, found {v!r}")
        if v < minimum or (maximum is not None and v > maximum):
            self.fail(name, f"expected {expected}, found {v}")
        return v

    def choice(self, name, options, default=None):
        """One of the strings ``options`` (a list or a table is refused like any other wrong value)."""
        v = self.get(name, default)
        return _choice(self.path, self.key(name), v, options)

    def vector(self, name, value=None, *, nonzero=False, length=3):
        v = self.get(name) if value is None else value
        if not isinstance(v, list) or len(v) != length:
            self.fail(name, f"expected a list of {length} numbers, found {v!r}")
        out = np.array([self.number(name, x) for x in v])
        if nonzero and not np.abs(out).max() > 0:
            self.fail(name, f"expected a non-zero vector, found {v!r}")
        return out


def _choice(path, key: str, value, options):
    """``value`` when it is one of the strings ``options``, else a :class:`ProblemError` naming ``key``."""
    if not isinstance(value, str) or value not in options:
        raise ProblemError(path, key, f"expected one of {', '.join(map(repr, options))}, found {value!r}")
    return value


_ARM_KEYS = {"segments", "joints_per_segment", "link_length", "joint_limit_deg", "link_radius"}
_MASS_KEYS = {"link_mass", "payload_mass", "gravity"}
_TENSION_KEYS = {"min_tension", "max_tension"}


def _masses(path, data, arm: Arm) -> Masses | None:
    """``[arm] link_mass`` (a number, or one per segment), ``payload_mass``, ``gravity``, or None."""
    t = data["arm"]
    if not t.keys() & _MASS_KEYS:
        return None
    r = _Reader(path, {k: t[k] for k in t.keys() & _MASS_KEYS}, "arm", _MASS_KEYS)
    m = r.get("link_mass", 0.0)
    if isinstance(m, list):
        if len(m) != arm.segments:
            r.fail("link_mass", f"expected a list of exactly {arm.segments} masses (one per segment), found {len(m)}")
        link = tuple(r.number("link_mass", x, minimum=0.0, strict=False) for x in m)
    else:
        link = (r.number("link_mass", m, minimum=0.0, strict=False),) * arm.segments
    payload = r.number("payload_mass", minimum=0.0, strict=False, default=0.0)
    gravity = r.vector("gravity") if "gravity" in t else np.array(STANDARD_GRAVITY)
    return Masses(link, payload, tuple(float(g) for g in gravity))


def _arm(path, data) -> Arm:
    t = data.get("arm")
    if not isinstance(t, dict):
        raise ProblemError(path, "[arm]", "missing table; it is required")
    if t.keys() & _TENSION_KEYS:
        key = sorted(t.keys() & _TENSION_KEYS)[0]
        raise ProblemError(path, f"arm.{key}", "a tension bound belongs in the [cables] table")
    r = _Reader(path, t, "arm", _ARM_KEYS | _MASS_KEYS)
    n_seg = r.integer("segments", minimum=1, maximum=MAX_SEGMENTS)
    n_joint = r.integer("joints_per_segment", minimum=1, maximum=MAX_JOINTS_PER_SEGMENT)
    if n_seg * n_joint > MAX_LINKS:
        r.fail(
            "joints_per_segment",
            f"expected segments x joints_per_segment <= {MAX_LINKS} links, found {n_seg * n_joint}",
        )
    ll = r.get("link_length")
    if isinstance(ll, list):
        if len(ll) != n_seg:
            r.fail(
                "link_length",
                f"expected a list of exactly {n_seg} lengths (one per segment), found {len(ll)}",
            )
        lengths = tuple(r.number("link_length", x, minimum=0.0) for x in ll)
    else:
        lengths = (r.number("link_length", ll, minimum=0.0),) * n_seg
    limit = r.number("joint_limit_deg", minimum=0.0, maximum=90.0)
    if not 1e-12 < min(lengths):  # a positive length far below any link: the arm would be a point
        r.fail("link_length", f"expected lengths > 1e-12 m, found {min(lengths):g}")
    return Arm(n_seg, n_joint, lengths, float(np.radians(limit)))


def _start(path, data, arm: Arm) -> np.ndarray:
    t = data.get("start", {"active_deg": "straight"})
    if not isinstance(t, dict):
        raise ProblemError(path, "[start]", f"expected a table, found {t!r}")
    r = _Reader(path, t, "start", {"active_deg"})
    v = r.get("active_deg", "straight")
    if v == "straight":
        return np.zeros((arm.segments, 2))
    expected = f'"straight" or a list of {arm.segments} [pitch, yaw] pairs in degrees'
    if not isinstance(v, list) or len(v) != arm.segments:
        r.fail("active_deg", f"expected {expected}, found {v!r}")
    pairs = np.array([r.vector("active_deg", pair, length=2) for pair in v])
    rad = np.radians(pairs)
    if np.abs(rad).max() > arm.joint_limit:  # the same conversion as the limit's: a corner is inside
        i, k = np.unravel_index(np.abs(rad).argmax(), rad.shape)
        r.fail(
            "active_deg",
            f"segment {i + 1} {'pitch' if k == 0 else 'yaw'} is {pairs[i, k]:g} deg, "
            f"outside the box +/-{math.degrees(arm.joint_limit):g} deg ([arm] joint_limit_deg)",
        )
    return rad


def _arc(r: _Reader) -> tuple[np.ndarray, np.ndarray, int]:
    center = r.vector("center")
    radius = r.vector("radius_vector", nonzero=True)
    normal = unit_vector(r.vector("normal", nonzero=True))
    if np.linalg.norm(np.cross(normal, unit_vector(radius))) < 1e-9:
        r.fail("radius_vector", f"must not be parallel to normal {list(normal)}, found {list(radius)}")
    ang = r.get("angle_deg")
    if not isinstance(ang, list) or len(ang) != 2:
        r.fail("angle_deg", f"expected [start, end] in degrees, found {ang!r}")
    a0, a1 = (r.number("angle_deg", x) for x in ang)
    if a0 == a1:
        r.fail("angle_deg", f"expected two different angles, found {ang!r}")
    nodes = r.integer("nodes", minimum=2, maximum=MAX_NODES)
    eta = np.radians(np.linspace(a0, a1, nodes))
    k = np.array([[0, -normal[2], normal[1]], [normal[2], 0, -normal[0]], [-normal[1], normal[0], 0]])
    # Rodrigues, paper eq. 26:  exp(eta [n]x) = I + sin(eta) [n]x + (1 - cos(eta)) [n]x^2
    kr, kkr = k @ radius, k @ (k @ radius)
    pos = center + radius + np.sin(eta)[:, None] * kr + (1 - np.cos(eta))[:, None] * kkr
    direction = unit_vector(r.vector("direction", nonzero=True))
    return pos, np.tile(direction, (nodes, 1)), nodes


def _waypoints(r: _Reader) -> tuple[np.ndarray, np.ndarray, int]:
    pts = r.get("points")
    if not isinstance(pts, list) or not pts:
        r.fail("points", f"expected a non-empty list of [x, y, z] points in m, found {pts!r}")
    if len(pts) > MAX_NODES:
        r.fail("points", f"expected at most {MAX_NODES} points, found {len(pts)}")
    pos = np.array([r.vector("points", p) for p in pts])
    nodes = len(pos)
    has_one, has_many = "direction" in r.table, "directions" in r.table
    if has_one == has_many:
        r.fail("direction", "give exactly one of `direction` (for all points) or `directions` (one per point)")
    if has_one:
        d = np.tile(unit_vector(r.vector("direction", nonzero=True)), (nodes, 1))
    else:
        ds = r.get("directions")
        if not isinstance(ds, list) or len(ds) != nodes:
            r.fail("directions", f"expected a list of {nodes} directions (one per point), found {ds!r}")
        d = np.array([unit_vector(r.vector("directions", x, nonzero=True)) for x in ds])
    return pos, d, nodes


_TASKS = {
    "arc": (
        {"kind", "center", "radius_vector", "normal", "angle_deg", "nodes", "node_time", "direction"},
        _arc,
    ),
    "waypoints": ({"kind", "points", "direction", "directions", "node_time"}, _waypoints),
}


def _task(path, data) -> tuple[dict, Targets, float]:
    t = data.get("task")
    if not isinstance(t, dict):
        raise ProblemError(path, "[task]", "missing table; it is required")
    kind = _choice(path, "[task] kind", t.get("kind"), _TASKS)
    allowed, build = _TASKS[kind]
    r = _Reader(path, t, "task", allowed)
    pos, dirs, nodes = build(r)
    dt = r.number("node_time", minimum=0.0)
    if dt < MIN_NODE_TIME:  # below it the rates it implies (and their squares) overflow
        r.fail("node_time", f"expected a node time of at least {MIN_NODE_TIME:g} s, found {dt:g}")
    return dict(t), Targets(pos, dirs, dt * np.arange(nodes)), dt


def _table(path, data, name: str) -> dict | None:
    t = data.get(name)
    if t is not None and not isinstance(t, dict):
        raise ProblemError(path, f"[{name}]", f"expected a table, found {t!r}")
    return t


def motion_settings(table: dict, base: MotionSettings | None = None, path=None) -> MotionSettings:
    """:class:`MotionSettings` from ``[motion]`` keys over ``base`` (default: ARM.md's defaults).

    Raises :class:`ProblemError` naming the key for a bad value.
    """
    keys = {"max_velocity_deg_s", "max_acceleration_deg_s2", "control_period", "timing"}
    r = _Reader(path, table, "motion", keys)
    d = base or MotionSettings()
    vel = r.number("max_velocity_deg_s", minimum=0.0, default=math.degrees(d.max_velocity))
    acc = r.number("max_acceleration_deg_s2", minimum=0.0, default=math.degrees(d.max_acceleration))
    period = r.number("control_period", minimum=0.0, maximum=10.0, default=d.control_period)
    if period < 1e-6:
        r.fail("control_period", f"expected a period of at least 1e-06 s, found {period:g}")
    timing = r.choice("timing", TIMINGS, d.timing)
    return MotionSettings(math.radians(vel), math.radians(acc), period, timing)


def _motion(path, data) -> MotionSettings:
    t = _table(path, data, "motion")
    return MotionSettings() if t is None else motion_settings(t, path=path)


def _cables(path, data, arm: Arm) -> Cables | None:
    t = _table(path, data, "cables")
    if t is None:
        return None
    keys = {"per_segment", "radius", "disk_offset", "first_angle_deg", "stagger_deg", "routing", "max_speed"}
    keys |= _TENSION_KEYS
    r = _Reader(path, t, "cables", keys)
    m = r.integer("per_segment", minimum=1, maximum=64)
    radius = r.number("radius", minimum=0.0)
    offset = r.number("disk_offset", minimum=0.0, strict=False)
    first = r.number("first_angle_deg", default=0.0)
    stagger = r.number("stagger_deg", default=360.0 / (m * arm.segments))
    routing = r.choice("routing", ROUTINGS, "active")
    speed = r.number("max_speed", minimum=0.0) if "max_speed" in t else None
    low = r.number("min_tension", minimum=0.0, strict=False, default=0.0)
    high = r.number("max_tension", minimum=0.0) if "max_tension" in t else None
    if high is not None and low > high:
        r.fail("min_tension", f"expected at most [cables] max_tension = {high:g} N, found {low:g} N")
    return Cables(m, radius, offset, math.radians(first), math.radians(stagger), routing, speed, low, high)


def _obstacle(path, t, i: int) -> Obstacle:
    """One ``[[scene.obstacles]]`` table, parsed by its kind (:data:`eqplan.obstacles.KINDS`)."""
    name = f"scene.obstacles[{i}]"
    if not isinstance(t, dict):
        raise ProblemError(path, name, f"expected a table with a kind, found {t!r}")
    kind = KINDS[_choice(path, f"{name}.kind", t.get("kind"), tuple(KINDS))]
    return kind.parse(_Reader(path, t, name, {"kind"} | kind.keys, dotted=True), name)


def _scene(path, data, arm: Arm) -> Scene | None:
    radius = 0.0
    arm_table = data.get("arm", {})
    if "link_radius" in arm_table:
        radius = _Reader(path, arm_table, "arm", set(arm_table)).number("link_radius", minimum=0.0, strict=False)
    t = _table(path, data, "scene")
    if t is None:
        return Scene(link_radius=radius) if radius > 0 else None
    r = _Reader(path, t, "scene", {"margin", "self_collision", "obstacles"})
    margin = r.number("margin", minimum=0.0, strict=False, default=0.0) if "margin" in t else 0.0
    self_collision = t.get("self_collision", True)
    if not isinstance(self_collision, bool):
        r.fail("self_collision", f"expected true or false, found {self_collision!r}")
    obstacles = t.get("obstacles", [])
    if not isinstance(obstacles, list):
        raise ProblemError(
            path, "scene.obstacles", f"expected an array of tables [[scene.obstacles]], found {obstacles!r}"
        )
    return Scene(tuple(_obstacle(path, o, i) for i, o in enumerate(obstacles)), margin, self_collision, radius)


def _check_start_clear(path, scene: Scene | None, arm: Arm, start: np.ndarray) -> None:
    """A start configuration in collision is bad input (ARM.md section 7), measured on the chain."""
    if not checks_anything(scene, arm):
        return
    near = clearance(scene, chain_joint_centres(arm, start))
    if near is not None and near.clearance < scene.margin:
        raise ProblemError(
            path,
            "[start] active_deg",
            f"the start configuration is in collision: link {near.link} is {near.clearance:.4g} m from "
            f"{near.other}, expected a clearance of at least the margin, {scene.margin:g} m",
        )


def problem_from_dict(data: dict, path=None, name: str | None = None) -> Problem:
    """Build a :class:`Problem` from an already parsed TOML document."""
    unknown = sorted(set(data) - {"arm", "start", "task", "motion", "cables", "scene"})
    if unknown:
        raise ProblemError(
            path, f"[{unknown[0]}]", "unknown table; expected [arm], [start], [task], [motion], [cables] and [scene]"
        )
    try:
        arm = _arm(path, data)
    except ValueError as exc:
        if isinstance(exc, ProblemError):
            raise
        raise ProblemError(path, "[arm]", str(exc)) from exc
    start = _start(path, data, arm)
    task, targets, dt = _task(path, data)
    motion = _motion(path, data)
    cables = _cables(path, data, arm)
    masses = _masses(path, data, arm)
    if masses is None and cables is not None:
        given = sorted(data["cables"].keys() & _TENSION_KEYS)
        if given:
            raise ProblemError(
                path,
                f"[cables] {given[0]}",
                "tensions are those that hold an arm with masses: give [arm] link_mass or payload_mass too",
            )
    scene = _scene(path, data, arm)
    _check_start_clear(path, scene, arm, start)
    if name is None:
        name = Path(path).stem if path is not None else "problem"
    file = None if path is None else Path(path)
    return Problem(name, arm, start, task, targets, file, dt, motion, cables, scene, masses)


def load_problem(path=None) -> Problem:
    """Read and check a problem file (ARM.md section 4); no path: the paper's arc.

    Raises :class:`ProblemError` for a missing, unreadable or invalid file.
    """
    path = packaged_problem() if path is None else Path(path)
    try:
        info = path.stat()  # before opening: opening a FIFO would wait for a writer
        if not stat.S_ISREG(info.st_mode):
            raise ProblemError(path, None, "not a regular file (a directory, device or pipe); expected a TOML file")
        if info.st_size > MAX_FILE_BYTES:
            raise ProblemError(path, None, f"{info.st_size} bytes; expected a file of at most {MAX_FILE_BYTES} bytes")
        with open(path, "rb") as fh:
            text = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ProblemError(path, None, f"cannot read the file ({exc.strerror or exc})") from exc
    if len(text) > MAX_FILE_BYTES:  # it grew while being read
        raise ProblemError(path, None, f"expected a file of at most {MAX_FILE_BYTES} bytes")
    try:
        data = tomllib.loads(text.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ProblemError(path, None, f"not UTF-8 text ({exc})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ProblemError(path, None, f"not valid TOML ({exc})") from exc
    return problem_from_dict(data, path)
