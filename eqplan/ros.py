"""A plan as a ROS 2 recording (ARM.md section 11): one MCAP file that ``ros2 bag play`` and Foxglove read.

:func:`write_mcap` writes, with ``mcap`` and ``mcap-ros2-support`` (no ROS
install needed; ``ros2msg`` schemas, CDR encoding):

* on :data:`TRAJECTORY_TOPIC`, one ``trajectory_msgs/msg/JointTrajectory``
  whose ``joint_names`` are the URDF's active joints (``s{i}_j1_pitch``,
  ``s{i}_j1_yaw``, as ``eqplan export-urdf`` names them: MoveIt and
  ros2_control drive those, the mimic joints follow), and one point per row
  of ``motion.csv``: ``positions`` [rad], ``velocities`` [rad/s],
  ``time_from_start`` (the row's time to the nanosecond);
* with ``cables=True``, on :data:`CABLE_TOPIC`, a second ``JointTrajectory``
  whose "joints" are the cables (``cable_{i}_{k}``): ``positions`` the cable
  displacements [m] (positive: paid out), ``velocities`` their speeds [m/s]
  and, where the arm has masses, ``effort`` the quasi-static tensions [N].

Both messages have a zero header stamp (ROS: start now) and frame
``base_link``, the URDF's root link.
"""

from __future__ import annotations

import time

import numpy as np

from .errors import EqplanError
from .result_folder import ResultFolder
from .statics import tension_names

TRAJECTORY_TOPIC = "/eqplan/joint_trajectory"
CABLE_TOPIC = "/eqplan/cable_trajectory"
DATATYPE = "trajectory_msgs/msg/JointTrajectory"
#: The message definition as rosbag2 stores it: the type, then each type it uses.
MSGDEF = """std_msgs/Header header
string[] joint_names
JointTrajectoryPoint[] points
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: trajectory_msgs/JointTrajectoryPoint
float64[] positions
float64[] velocities
float64[] accelerations
float64[] effort
builtin_interfaces/Duration time_from_start
================================================================================
MSG: builtin_interfaces/Duration
int32 sec
uint32 nanosec
"""
#: Longest motion a ROS Duration (int32 seconds) can hold [s].
MAX_TIME_S = 2**31 - 1


def duration(t: float) -> dict:
    """``builtin_interfaces/Duration`` of ``t`` >= 0 [s], to the nearest nanosecond."""
    ns = round(t * 1e9)
    sec, nanosec = divmod(ns, 1_000_000_000)
    return {"sec": int(sec), "nanosec": int(nanosec)}


def _message(names: list[str], t, positions, velocities, effort=None) -> dict:
    points = [
        {
            "positions": positions[k].tolist(),
            "velocities": velocities[k].tolist(),
            "accelerations": [],
            "effort": [] if effort is None else effort[k].tolist(),
            "time_from_start": duration(float(t[k])),
        }
        for k in range(len(t))
    ]
    header = {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "base_link"}
    return {"header": header, "joint_names": names, "points": points}


def trajectory_message(result: ResultFolder) -> dict:
    """The ``JointTrajectory`` of the folder's motion, as a dict of the message's fields."""
    from .urdf import active_joint_names

    m = _motion(result)
    rows = len(m.t)
    return _message(active_joint_names(result.problem.arm), m.t, m.active.reshape(rows, -1), m.rates.reshape(rows, -1))


def cable_message(result: ResultFolder) -> dict:
    """The cables' ``JointTrajectory``: displacements [m], speeds [m/s] and, with masses, tensions [N]."""
    problem, m = result.problem, _motion(result)
    if problem.cables is None:
        raise EqplanError(f"{result.folder}: --cables: the problem {problem.name!r} has no [cables] table")
    names = problem.cables.names(problem.arm.segments)
    cols = m.columns
    rates = [n.replace("cable_", "cable_rate_", 1) for n in names]
    need = names + rates
    missing = [n for n in need if n not in cols]
    if missing:
        raise EqplanError(f"{result.folder / 'motion.csv'}: column {missing[0]!r} missing; expected the cable columns")
    disp = np.column_stack([cols[n] for n in names])
    rate = np.column_stack([cols[n] for n in rates])
    tensions = tension_names(problem)  # [] without masses
    effort = np.column_stack([cols[n] for n in tensions]) if tensions and all(n in cols for n in tensions) else None
    return _message(names, m.t, disp, rate, effort)


def _motion(result: ResultFolder):
    if result.motion is None:
        raise EqplanError(f"{result.folder / 'motion.csv'}: not found; the ROS trajectory is the timed motion")
    if result.motion.t[-1] > MAX_TIME_S:
        raise EqplanError(
            f"{result.folder / 'motion.csv'}: a motion of {result.motion.t[-1]:.4g} s is longer than a "
            f"ROS Duration holds ({MAX_TIME_S} s)"
        )
    return result.motion


def write_mcap(result: ResultFolder, path, cables: bool = False) -> dict[str, int]:
    """Write the folder's motion as an MCAP file at ``path`` (a file name or a binary stream).

    Returns ``{topic: points}``.  Raises :class:`EqplanError` for a folder without a motion (or, with
    ``cables``, without cable columns).
    """
    from mcap_ros2.writer import Writer

    messages = {TRAJECTORY_TOPIC: trajectory_message(result)}
    if cables:
        messages[CABLE_TOPIC] = cable_message(result)
    stamp = time.time_ns()
    close = not hasattr(path, "write")
    stream = open(path, "wb") if close else path  # noqa: SIM115 (closed below)
    try:
        writer = Writer(stream)
        schema = writer.register_msgdef(DATATYPE, MSGDEF)
        for topic, msg in messages.items():
            writer.write_message(topic, schema, msg, log_time=stamp, publish_time=stamp)
        writer.finish()
    finally:
        if close:
            stream.close()
    return {topic: len(msg["points"]) for topic, msg in messages.items()}


__all__ = ["CABLE_TOPIC", "DATATYPE", "MSGDEF", "TRAJECTORY_TOPIC", "duration", "write_mcap"]
