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
become a silent default).  The tables, keys, value types and ranges are a
pydantic schema (:mod:`eqplan.problem_tables` on :mod:`eqplan.schema`); this
module checks what ties keys together and builds the targets.  Errors are
:class:`ProblemError`, whose message names the file, the key, what was found
and what was expected.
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
from pydantic import ValidationError

from .errors import EqplanError
from .kinematics.arm import Arm
from .kinematics.cables import Cables
from .kinematics.directions import unit_vector
from .motion.settings import MotionSettings
from .obstacles import KINDS, Obstacle
from .problem_tables import (  # noqa: F401  (the caps: re-exported)
    MAX_JOINTS_PER_SEGMENT,
    MAX_NODES,
    MAX_SEGMENTS,
    TENSION_KEYS,
    ArcTask,
    ArmTable,
    CablesTable,
    Document,
    MotionTable,
    SceneTable,
    StartTable,
    WaypointsTask,
)
from .scene import Scene, chain_joint_centres, checks_anything, clearance
from .schema import MAX_MAGNITUDE, check_vector, first_error  # noqa: F401  (MAX_MAGNITUDE: re-exported)
from .statics import STANDARD_GRAVITY, Masses

#: Shortest time from node to node [s] (the control period's own floor).
MIN_NODE_TIME = 1e-6
#: Most links (N n) a problem file may describe (the models grow with the links: a 30-link arm builds
#: in seconds); checked before anything is allocated.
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
def _validated(model, data, path, where: tuple = ()):
    """``model`` validated from ``data`` (:mod:`eqplan.schema`), or a :class:`ProblemError` naming the key
    (``where``: the location of ``data`` in the file, for a table validated on its own)."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        loc_key, message = first_error(exc, where)
        raise ProblemError(path, loc_key, message) from None


def _per_segment(path, key: str, value, n_seg: int, what: str) -> tuple[float, ...]:
    """One value for every segment, or the list of one per segment (a list of another length is refused)."""
    if not isinstance(value, tuple):
        return (value,) * n_seg
    if len(value) != n_seg:
        raise ProblemError(
            path, key, f"expected a list of exactly {n_seg} {what} (one per segment), found {len(value)}"
        )
    return value


def _arm(path, t: ArmTable) -> Arm:
    n_seg, n_joint = t.segments, t.joints_per_segment
    if n_seg * n_joint > MAX_LINKS:
        raise ProblemError(
            path,
            "[arm] joints_per_segment",
            f"expected segments x joints_per_segment <= {MAX_LINKS} links, found {n_seg * n_joint}",
        )
    lengths = _per_segment(path, "[arm] link_length", t.link_length, n_seg, "lengths")
    if not 1e-12 < min(lengths):  # a positive length far below any link: the arm would be a point
        raise ProblemError(path, "[arm] link_length", f"expected lengths > 1e-12 m, found {min(lengths):g}")
    try:
        return Arm(n_seg, n_joint, lengths, float(np.radians(t.joint_limit_deg)))
    except ValueError as exc:
        raise ProblemError(path, "[arm]", str(exc)) from exc


def _masses(path, t: ArmTable, arm: Arm) -> Masses | None:
    """``[arm] link_mass`` (a number, or one per segment), ``payload_mass``, ``gravity``, or None."""
    if not any(t.given(k) for k in ("link_mass", "payload_mass", "gravity")):
        return None
    link = _per_segment(path, "[arm] link_mass", t.link_mass, arm.segments, "masses")
    gravity = t.gravity if t.gravity is not None else tuple(STANDARD_GRAVITY)
    return Masses(link, t.payload_mass, tuple(float(g) for g in gravity))


def _start(path, t: StartTable, arm: Arm) -> np.ndarray:
    v = t.active_deg
    if v == "straight":
        return np.zeros((arm.segments, 2))
    key = "[start] active_deg"
    if len(v) != arm.segments:
        expected = f'"straight" or a list of {arm.segments} [pitch, yaw] pairs in degrees'
        raise ProblemError(path, key, f"expected {expected}, found {[list(p) for p in v]!r}")
    pairs = np.array(v)
    rad = np.radians(pairs)
    if np.abs(rad).max() > arm.joint_limit:  # the same conversion as the limit's: a corner is inside
        i, k = np.unravel_index(np.abs(rad).argmax(), rad.shape)
        raise ProblemError(
            path,
            key,
            f"segment {i + 1} {'pitch' if k == 0 else 'yaw'} is {pairs[i, k]:g} deg, "
            f"outside the box +/-{math.degrees(arm.joint_limit):g} deg ([arm] joint_limit_deg)",
        )
    return rad


def _arc(path, t: ArcTask) -> tuple[np.ndarray, np.ndarray, int]:
    center, radius = np.array(t.center), np.array(t.radius_vector)
    normal = unit_vector(np.array(t.normal))
    if np.linalg.norm(np.cross(normal, unit_vector(radius))) < 1e-9:
        raise ProblemError(
            path, "[task] radius_vector", f"must not be parallel to normal {list(normal)}, found {list(radius)}"
        )
    a0, a1 = t.angle_deg
    eta = np.radians(np.linspace(a0, a1, t.nodes))
    k = np.array([[0, -normal[2], normal[1]], [normal[2], 0, -normal[0]], [-normal[1], normal[0], 0]])
    # Rodrigues, paper eq. 26:  exp(eta [n]x) = I + sin(eta) [n]x + (1 - cos(eta)) [n]x^2
    kr, kkr = k @ radius, k @ (k @ radius)
    pos = center + radius + np.sin(eta)[:, None] * kr + (1 - np.cos(eta))[:, None] * kkr
    direction = unit_vector(np.array(t.direction))
    return pos, np.tile(direction, (t.nodes, 1)), t.nodes


def _waypoints(path, t: WaypointsTask) -> tuple[np.ndarray, np.ndarray, int]:
    pos = np.array(t.points)
    nodes = len(pos)
    if (t.direction is None) == (t.directions is None):
        raise ProblemError(
            path, "[task] direction", "give exactly one of `direction` (for all points) or `directions` (one per point)"
        )
    if t.direction is not None:
        d = np.tile(unit_vector(np.array(t.direction)), (nodes, 1))
    else:
        if len(t.directions) != nodes:
            raise ProblemError(
                path,
                "[task] directions",
                f"expected a list of {nodes} directions (one per point), found {len(t.directions)}",
            )
        d = np.array([unit_vector(np.array(x)) for x in t.directions])
    return pos, d, nodes


def _task(path, t) -> tuple[Targets, float]:
    pos, dirs, nodes = (_arc if isinstance(t, ArcTask) else _waypoints)(path, t)
    dt = t.node_time
    if dt < MIN_NODE_TIME:  # below it the rates it implies (and their squares) overflow
        message = f"expected a node time of at least {MIN_NODE_TIME:g} s, found {dt:g}"
        raise ProblemError(path, "[task] node_time", message)
    return Targets(pos, dirs, dt * np.arange(nodes)), dt


def motion_settings(table: dict, base: MotionSettings | None = None, path=None) -> MotionSettings:
    """:class:`MotionSettings` from ``[motion]`` keys over ``base`` (default: ARM.md's defaults).

    Raises :class:`ProblemError` naming the key for a bad value.
    """
    return _motion_of(path, _validated(MotionTable, table, path, ("motion",)), base)


def _motion_of(path, t: MotionTable, base: MotionSettings | None = None) -> MotionSettings:
    d = base or MotionSettings()
    vel = math.degrees(d.max_velocity) if t.max_velocity_deg_s is None else t.max_velocity_deg_s
    acc = math.degrees(d.max_acceleration) if t.max_acceleration_deg_s2 is None else t.max_acceleration_deg_s2
    period = d.control_period if t.control_period is None else t.control_period
    if period < 1e-6:
        raise ProblemError(path, "[motion] control_period", f"expected a period of at least 1e-06 s, found {period:g}")
    timing = d.timing if t.timing is None else t.timing
    return MotionSettings(math.radians(vel), math.radians(acc), period, timing)


def _cables(path, t: CablesTable | None, arm: Arm) -> Cables | None:
    if t is None:
        return None
    m = t.per_segment
    stagger = 360.0 / (m * arm.segments) if t.stagger_deg is None else t.stagger_deg
    if t.max_tension is not None and t.min_tension > t.max_tension:
        raise ProblemError(
            path,
            "[cables] min_tension",
            f"expected at most [cables] max_tension = {t.max_tension:g} N, found {t.min_tension:g} N",
        )
    return Cables(
        m,
        t.radius,
        t.disk_offset,
        math.radians(t.first_angle_deg),
        math.radians(stagger),
        t.routing,
        t.max_speed,
        t.min_tension,
        t.max_tension,
    )


def obstacle_from_table(table: dict, name: str = "scene.obstacles[0]", path=None) -> Obstacle:
    """One ``[[scene.obstacles]]`` table (a dict as TOML gives it) as an :class:`Obstacle`, by its kind."""
    t = _validated(SceneTable, {"obstacles": [table]}, path, ("scene",)).obstacles[0]
    return KINDS[t.kind].build(t, name)


def _scene(path, doc: Document) -> Scene | None:
    radius = doc.arm.link_radius
    t = doc.scene
    if t is None:
        return Scene(link_radius=radius) if radius > 0 else None
    obstacles = tuple(KINDS[o.kind].build(o, f"scene.obstacles[{i}]") for i, o in enumerate(t.obstacles))
    return Scene(obstacles, t.margin, t.self_collision, radius)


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
    """Build a :class:`Problem` from an already parsed TOML document: validated by the schema
    (:class:`eqplan.problem_tables.Document`), then what ties its keys together."""
    if not isinstance(data, dict):
        raise ProblemError(path, None, f"expected a TOML document (a table), found {data!r}")
    doc = _validated(Document, data, path)
    arm = _arm(path, doc.arm)
    start = _start(path, doc.start, arm)
    targets, dt = _task(path, doc.task)
    task = dict(data["task"])
    motion = MotionSettings() if doc.motion is None else _motion_of(path, doc.motion)
    cables = _cables(path, doc.cables, arm)
    masses = _masses(path, doc.arm, arm)
    if masses is None and doc.cables is not None:
        given = [k for k in TENSION_KEYS if doc.cables.given(k)]
        if given:
            raise ProblemError(
                path,
                f"[cables] {given[0]}",
                "tensions are those that hold an arm with masses: give [arm] link_mass or payload_mass too",
            )
    scene = _scene(path, doc)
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
