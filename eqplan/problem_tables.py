"""The tables of a problem file (ARM.md sections 4 and 7-10) as pydantic models (:mod:`eqplan.schema`).

Each model is one TOML table: its fields are its keys, with their types,
ranges and defaults; a value of the wrong type or out of range, an unknown
key or table, or a missing required key is refused with a one-line message
naming the key.  The task kinds and the obstacle kinds are discriminated
unions on ``kind``: the obstacles' from the registry of
:mod:`eqplan.obstacles` (each kind's ``schema``).  What ties keys together is
checked by :mod:`eqplan.problem`, which builds the problem from a validated
:class:`Document`.
"""

from typing import Annotated, Any, Union

from pydantic import BeforeValidator, Discriminator, Field, PlainValidator, Tag, model_validator

from .kinematics.cables import ROUTINGS
from .motion.settings import TIMINGS
from .obstacles import KINDS
from .schema import (
    TAG,
    Flag,
    Table,
    check_number,
    check_vector,
    choice,
    fail,
    integer,
    number,
    numbers,
    vector,
    vectors,
)

#: Most nodes a task may have (a trajectory of a million nodes is already 100 MB of results).
MAX_NODES = 1_000_000
#: Largest arm a problem file may describe: segments and joints per segment (the links, N n, are
#: capped by :mod:`eqplan.problem`).  The models grow with the links; the caps come before any allocation.
MAX_SEGMENTS = 200
MAX_JOINTS_PER_SEGMENT = 200
#: Tension bounds: keys of ``[cables]``, refused in ``[arm]`` with a pointer.
TENSION_KEYS = ("min_tension", "max_tension")


class ArmTable(Table):
    """``[arm]``: the robot (ARM.md section 1), its link radius (section 7) and its masses (section 10)."""

    segments: integer(1, MAX_SEGMENTS)
    joints_per_segment: integer(1, MAX_JOINTS_PER_SEGMENT)
    link_length: numbers(minimum=0.0)
    """[m], one for all segments or one per segment."""
    joint_limit_deg: number(minimum=0.0, maximum=90.0)
    link_radius: number(minimum=0.0, strict=False) = 0.0
    link_mass: numbers(minimum=0.0, strict=False) = 0.0
    """[kg] per link, one for all segments or one per segment."""
    payload_mass: number(minimum=0.0, strict=False) = 0.0
    gravity: vector() | None = None
    """[m/s^2]; default ``(0, 0, -9.81)``."""

    @model_validator(mode="before")
    @classmethod
    def _no_tensions(cls, data):
        if isinstance(data, dict):
            for key in TENSION_KEYS:
                if key in data:
                    fail("a tension bound belongs in the [cables] table", f"arm.{key}")
        return data


def _active_deg(v):
    """``"straight"`` or a list of [pitch, yaw] pairs [deg] (their count is the problem's to check)."""
    if v == "straight":
        return v
    if not isinstance(v, list):
        fail(f'expected "straight" or a list of [pitch, yaw] pairs in degrees, found {v!r}')
    return tuple(check_vector(pair, length=2) for pair in v)  # their count is checked with the arm's


class StartTable(Table):
    """``[start]``: the configuration before the first node."""

    active_deg: Annotated[Any, PlainValidator(_active_deg)] = "straight"


def _angle_range(v):
    if not isinstance(v, list) or len(v) != 2:
        fail(f"expected [start, end] in degrees, found {v!r}")
    a0, a1 = (check_number(x) for x in v)
    if a0 == a1:
        fail(f"expected two different angles, found {v!r}")
    return a0, a1


class ArcTask(Table):
    """``kind = "arc"`` (paper eqs. 25-27)."""

    kind: str
    center: vector()
    radius_vector: vector(nonzero=True)
    normal: vector(nonzero=True)
    angle_deg: Annotated[tuple, PlainValidator(_angle_range)]
    nodes: integer(2, MAX_NODES)
    node_time: number(minimum=0.0)
    direction: vector(nonzero=True)


class WaypointsTask(Table):
    """``kind = "waypoints"``: one node per point, one direction for all or one per point."""

    kind: str
    points: vectors(most=MAX_NODES)
    direction: vector(nonzero=True) | None = None
    directions: vectors(nonzero=True, what="directions") | None = None
    node_time: number(minimum=0.0)


#: The task kinds.
TASKS = {"arc": ArcTask, "waypoints": WaypointsTask}


class _BadKind(Table):
    """Stands for a table whose ``kind`` is not a known one: refused at its ``kind``, naming the kinds."""

    @model_validator(mode="before")
    @classmethod
    def _known_keys(cls, data):  # the kind is wrong: its keys cannot be told
        return {"kind": data.get("kind")} if isinstance(data, dict) else data


def _kinds_union(kinds: dict):
    """A discriminated union of the tables ``kinds`` (name: model) on their ``kind`` key."""
    names = tuple(kinds)

    def tag(v):
        k = v.get("kind") if isinstance(v, dict) else None
        return TAG.format(k) if isinstance(k, str) and k in kinds else TAG.format("?")

    def refuse(v):
        fail(f"expected one of {', '.join(map(repr, names))}, found {v!r}")

    class Bad(_BadKind):
        kind: Annotated[Any, PlainValidator(refuse)] = Field(default=None, validate_default=True)

    members = [Annotated[m, Tag(TAG.format(n))] for n, m in kinds.items()]
    members.append(Annotated[Bad, Tag(TAG.format("?"))])
    return Annotated[Union[tuple(members)], Discriminator(tag)]  # noqa: UP007 (a tuple of members)


class MotionTable(Table):
    """``[motion]`` (ARM.md section 8); keys not given keep the defaults the caller gives."""

    max_velocity_deg_s: number(minimum=0.0) | None = None
    max_acceleration_deg_s2: number(minimum=0.0) | None = None
    control_period: number(minimum=0.0, maximum=10.0) | None = None
    timing: choice(TIMINGS) | None = None


class CablesTable(Table):
    """``[cables]`` (ARM.md sections 9 and 10)."""

    per_segment: integer(1, 64)
    radius: number(minimum=0.0)
    disk_offset: number(minimum=0.0, strict=False)
    first_angle_deg: number() = 0.0
    stagger_deg: number() | None = None
    """Default ``360 / (per_segment N)``."""
    routing: choice(ROUTINGS) = "active"
    max_speed: number(minimum=0.0) | None = None
    min_tension: number(minimum=0.0, strict=False) = 0.0
    max_tension: number(minimum=0.0) | None = None


def _obstacles(v):
    if not isinstance(v, list):
        fail(f"expected an array of tables [[scene.obstacles]], found {v!r}")
    return v


class SceneTable(Table):
    """``[scene]`` (ARM.md section 7): the margin, self-collision and the obstacles of :data:`KINDS`."""

    margin: number(minimum=0.0, strict=False) = 0.0
    self_collision: Flag = True
    obstacles: Annotated[list[_kinds_union({k: v.schema for k, v in KINDS.items()})], BeforeValidator(_obstacles)] = []


#: The tables of a problem file.
TABLES = ("arm", "start", "task", "motion", "cables", "scene")


class Document(Table):
    """A whole problem file."""

    arm: ArmTable
    start: StartTable = StartTable()
    task: _kinds_union(TASKS)
    motion: MotionTable | None = None
    cables: CablesTable | None = None
    scene: SceneTable | None = None

    @model_validator(mode="before")
    @classmethod
    def _known_keys(cls, data):  # the tables of a file: named as tables
        if isinstance(data, dict):
            unknown = sorted(set(data) - set(TABLES))
            if unknown:
                names = ", ".join(f"[{t}]" for t in TABLES[:-1]) + f" and [{TABLES[-1]}]"
                fail(f"unknown table; expected {names}", f"[{unknown[0]}]")
        return data
