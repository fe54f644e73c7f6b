"""The original arm as URDF: every one of the 2Nn revolute axes a joint.

Per universal joint ``J(i, j)`` two revolute joints meet at one point, with
a small massless link between them (URDF has no two-axis joint):
``s{i}_j{j}_pitch`` (axis x) and ``s{i}_j{j}_yaw`` (axis y), in the order of
ARM.md section 1 (odd ``j``: pitch then yaw; even ``j``: yaw then pitch),
then the rigid link ``s{i}_j{j}_link`` of length ``L_i`` along z, drawn as a
cylinder.  The passive joints are ``<mimic>`` joints of their segment's
first joint (``s{i}_j1_pitch`` and ``s{i}_j1_yaw``, multiplier 1); every
joint carries the hardware box as its limit.  A fixed joint puts the link
``tip`` at the end of the last link, with the tip frame of :meth:`Arm.fk_chain`.

Effort and velocity limits are required by URDF but are not modelled by
eqplan: they are written as the placeholders :data:`EFFORT` and :data:`VELOCITY`.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

from .kinematics.arm import Arm

EFFORT = 1.0  # [N m], placeholder
VELOCITY = 1.0  # [rad/s], placeholder


def active_joint_names(arm: Arm) -> list[str]:
    """Names of the 2N actuated URDF joints, in the order of the flat active vector."""
    return [f"s{i}_j1_{axis}" for i in range(1, arm.segments + 1) for axis in ("pitch", "yaw")]


def arm_urdf(arm: Arm, name: str = "eqplan_arm", radius: float | None = None) -> str:
    """URDF text of ``arm``.  radius: of the link cylinders in [m] (default: 15 % of the longest link)."""
    r = radius if radius is not None else 0.15 * max(arm.link_lengths)
    robot = ET.Element("robot", name=name)
    ET.SubElement(robot, "link", name="base_link")
    parent, offset = "base_link", 0.0
    limit = f"{arm.joint_limit:.17g}"
    for i, length in enumerate(arm.link_lengths, start=1):
        for j in range(1, arm.joints_per_segment + 1):
            axes = ("pitch", "yaw") if j % 2 == 1 else ("yaw", "pitch")
            for k, axis in enumerate(axes):
                jname = f"s{i}_j{j}_{axis}"
                child = f"s{i}_j{j}_cross" if k == 0 else f"s{i}_j{j}_link"
                joint = ET.SubElement(robot, "joint", name=jname, type="revolute")
                ET.SubElement(joint, "parent", link=parent)
                ET.SubElement(joint, "child", link=child)
                z = offset if k == 0 else 0.0
                ET.SubElement(joint, "origin", xyz=f"0 0 {z:.17g}", rpy="0 0 0")
                ET.SubElement(joint, "axis", xyz="1 0 0" if axis == "pitch" else "0 1 0")
                ET.SubElement(
                    joint, "limit", lower=f"-{limit}", upper=limit, effort=f"{EFFORT:g}", velocity=f"{VELOCITY:g}"
                )
                if j > 1:
                    ET.SubElement(joint, "mimic", joint=f"s{i}_j1_{axis}", multiplier="1", offset="0")
                link = ET.SubElement(robot, "link", name=child)
                if k == 1:
                    _cylinder(link, length, r)
                parent = child
            offset = length
    tip = ET.SubElement(robot, "joint", name="tip_joint", type="fixed")
    ET.SubElement(tip, "parent", link=parent)
    ET.SubElement(tip, "child", link="tip")
    ET.SubElement(tip, "origin", xyz=f"0 0 {offset:.17g}", rpy="0 0 0")
    ET.SubElement(robot, "link", name="tip")
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


def _cylinder(link, length: float, radius: float) -> None:
    for tag in ("visual", "collision"):
        el = ET.SubElement(link, tag)
        ET.SubElement(el, "origin", xyz=f"0 0 {length / 2:.17g}", rpy="0 0 0")
        geom = ET.SubElement(el, "geometry")
        ET.SubElement(geom, "cylinder", radius=f"{radius:.17g}", length=f"{length:.17g}")
