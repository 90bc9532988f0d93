"""A UR5e URDF generated from the official DH parameters (no meshes).

Frames (all in the generated file):

- ``base`` -- the **root** link: the UR controller base frame (SPEC section 1), the
  frame ``ur_rtde`` poses and :func:`s2r.robot.kinematics.fk` use. Pinocchio's
  ``universe`` and MuJoCo's model origin coincide with it.
- ``base_link`` -- the ROS ``base_link`` frame, a fixed child of ``base`` yawed by pi
  (``T_base_base_link = Rz(pi)``). Kept for tools that expect ROS names.
- ``shoulder_link`` .. ``wrist_3_link`` -- one link per joint. Link ``i`` has its
  z axis on joint ``i``; joint ``i``'s origin is ``Tx(a_{i-1}) Rx(alpha_{i-1}) Tz(d_i)``
  in link ``i - 1`` (standard DH split so each URDF joint rotates about its own z).
  These link frames follow the DH table, not the official ROS meshes' frames.
- ``tool0`` -- the flange (last DH frame), a fixed child of ``wrist_3_link`` at identity.
- ``pusher`` -- the pusher tip, a fixed child of ``tool0`` at tool z = ``tcp_offset_m``.
  The pusher is a cylinder of radius 15 mm from just above the flange to the tip.

Joints: revolute, limits +-2 pi (elbow +-pi), 180 deg/s (pi rad/s). Geometry:
cylinders only, visual = collision, slim enough that non-adjacent links do not touch
in ordinary poses. Inertials: the UR5e link masses from Universal Robots, with the
inertia of the link's cylinders. A ``<mujoco><compiler fusestatic="false"/></mujoco>``
element keeps ``base``, ``base_link``, ``tool0`` and ``pusher`` as MuJoCo bodies (the
MuJoCo URDF importer would otherwise merge fixed links into their parent); Pinocchio
ignores the element.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from s2r.core.atomic import write_text_atomic
from s2r.defaults import FIXTURES, TCP_OFFSET_M
from s2r.robot.dh import JOINT_NAMES, Q_LOWER, Q_UPPER, QD_MAX, UR5E_A, UR5E_ALPHA, UR5E_D

#: The generated fixture (``default_urdf_path``).
URDF_FIXTURE = FIXTURES / "ur5e_s2r.urdf"
#: Pusher cylinder radius (m): the Push-L agent radius at 1 mm per sim unit.
PUSHER_RADIUS_M = 0.015
#: Gap between flange face and pusher cylinder (m), so the two never touch exactly.
PUSHER_GAP_M = 0.002
#: Link names, root first, moving links in joint order.
LINK_NAMES = ("shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link")
#: UR5e link masses (kg), Universal Robots' published dynamics parameters.
LINK_MASSES = (3.761, 8.058, 2.846, 1.37, 1.3, 0.365)
BASE_MASS = 4.0
PUSHER_MASS = 0.1
EFFORT = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)

_HALF_PI = math.pi / 2


@dataclass(frozen=True)
class _Cyl:
    """A cylinder in a link frame: axis along ``axis`` ('x', 'y' or 'z'), centred at ``center``."""

    radius: float
    length: float
    center: tuple[float, float, float]
    axis: str = "z"

    @property
    def rpy(self) -> tuple[float, float, float]:
        return {"z": (0.0, 0.0, 0.0), "x": (0.0, _HALF_PI, 0.0), "y": (_HALF_PI, 0.0, 0.0)}[self.axis]

    @property
    def volume(self) -> float:
        return math.pi * self.radius**2 * self.length


def _link_geometry(tcp_offset_m: float) -> dict[str, list[_Cyl]]:
    d1, _, _, d4, d5, d6 = UR5E_D
    a2, a3 = UR5E_A[1], UR5E_A[2]
    L = tcp_offset_m - PUSHER_GAP_M
    return {
        "base": [_Cyl(0.075, 0.09, (0.0, 0.0, 0.045))],
        "shoulder_link": [_Cyl(0.06, 0.13, (0.0, 0.0, 0.0))],
        "upper_arm_link": [_Cyl(0.06, 0.12, (0.0, 0.0, 0.0)), _Cyl(0.05, abs(a2) - 0.06, (a2 / 2, 0.0, 0.0), "x")],
        "forearm_link": [_Cyl(0.05, 0.10, (0.0, 0.0, 0.0)), _Cyl(0.04, abs(a3) - 0.05, (a3 / 2, 0.0, 0.0), "x")],
        "wrist_1_link": [_Cyl(0.04, 0.145, (0.0, 0.0, -0.0275))],
        "wrist_2_link": [_Cyl(0.04, 0.105, (0.0, 0.0, -0.0075))],
        "wrist_3_link": [_Cyl(0.0375, 0.055, (0.0, 0.0, -0.0275))],
        "pusher": [_Cyl(PUSHER_RADIUS_M, L, (0.0, 0.0, -L / 2))],
    }


def _rot(axis: str) -> NDArray[np.float64]:
    if axis == "z":
        return np.eye(3)
    if axis == "x":  # Ry(pi/2): z -> x
        return np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    return np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # Rx(pi/2): z -> -y


def _inertial(cyls: list[_Cyl], mass: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Centre of mass and inertia tensor about it (link frame) of solid cylinders of total ``mass``."""
    vol = sum(c.volume for c in cyls)
    com = sum(c.volume * np.array(c.center) for c in cyls) / vol
    I = np.zeros((3, 3))
    for c in cyls:
        m = mass * c.volume / vol
        r, h = c.radius, c.length
        Ic = np.diag([m * (3 * r * r + h * h) / 12, m * (3 * r * r + h * h) / 12, m * r * r / 2])
        R = _rot(c.axis)
        dv = np.array(c.center) - com
        I += R @ Ic @ R.T + m * (dv @ dv * np.eye(3) - np.outer(dv, dv))
    return com, I


def _f(x: float) -> str:
    return repr(float(0.0 if abs(x) < 1e-15 else x))


def _v(v: tuple[float, ...] | NDArray[np.float64]) -> str:
    return " ".join(_f(x) for x in v)


def _inertial_xml(com: NDArray[np.float64], I: NDArray[np.float64], mass: float) -> str:
    return (
        f'    <inertial>\n      <origin xyz="{_v(com)}" rpy="0 0 0"/>\n      <mass value="{_f(mass)}"/>\n'
        f'      <inertia ixx="{_f(I[0, 0])}" ixy="{_f(I[0, 1])}" ixz="{_f(I[0, 2])}" '
        f'iyy="{_f(I[1, 1])}" iyz="{_f(I[1, 2])}" izz="{_f(I[2, 2])}"/>\n    </inertial>\n'
    )


def _link_xml(name: str, cyls: list[_Cyl], mass: float, material: str) -> str:
    out = [f'  <link name="{name}">\n']
    if cyls:
        com, I = _inertial(cyls, mass)
        out.append(_inertial_xml(com, I, mass))
    else:  # frame-only link: a tiny inertial keeps every simulator happy
        out.append(_inertial_xml(np.zeros(3), np.eye(3) * 1e-6, 1e-3))
    for c in cyls:
        geom = f'<cylinder radius="{_f(c.radius)}" length="{_f(c.length)}"/>'
        origin = f'<origin xyz="{_v(c.center)}" rpy="{_v(c.rpy)}"/>'
        out.append(
            f"    <visual>\n      {origin}\n      <geometry>{geom}</geometry>\n"
            f'      <material name="{material}"/>\n    </visual>\n'
        )
        out.append(f"    <collision>\n      {origin}\n      <geometry>{geom}</geometry>\n    </collision>\n")
    out.append("  </link>\n")
    return "".join(out)


def _fixed_joint(name: str, parent: str, child: str, xyz: tuple[float, ...], rpy: tuple[float, ...]) -> str:
    return (
        f'  <joint name="{name}" type="fixed">\n    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
        f'    <origin xyz="{_v(xyz)}" rpy="{_v(rpy)}"/>\n  </joint>\n'
    )


def ur5e_urdf(tcp_offset_m: float = TCP_OFFSET_M) -> str:
    """The URDF text of the UR5e with a pusher whose tip is ``tcp_offset_m`` (m) along tool0 z."""
    if not (math.isfinite(tcp_offset_m) and 0.01 <= tcp_offset_m <= 0.5):
        raise ValueError(f"tcp_offset_m must be in [0.01, 0.5] m, got {tcp_offset_m}")
    geom = _link_geometry(tcp_offset_m)
    parts = [
        '<?xml version="1.0"?>\n',
        "<!-- Generated by s2r.robot.urdf from the UR5e DH parameters; do not edit. -->\n",
        '<robot name="ur5e_s2r">\n',
        '  <mujoco>\n    <compiler fusestatic="false" discardvisual="true" balanceinertia="true"/>\n  </mujoco>\n',
        '  <material name="ur_grey"><color rgba="0.7 0.7 0.72 1"/></material>\n',
        '  <material name="ur_blue"><color rgba="0.3 0.5 0.75 1"/></material>\n',
        '  <material name="pusher_black"><color rgba="0.1 0.1 0.1 1"/></material>\n',
        _link_xml("base", geom["base"], BASE_MASS, "ur_grey"),
        _link_xml("base_link", [], 0.0, "ur_grey"),
        _fixed_joint("base-base_link", "base", "base_link", (0.0, 0.0, 0.0), (0.0, 0.0, math.pi)),
    ]
    parent = "base"
    for i, (link, joint) in enumerate(zip(LINK_NAMES, JOINT_NAMES)):
        parts.append(_link_xml(link, geom[link], LINK_MASSES[i], "ur_blue" if i in (1, 2) else "ur_grey"))
        a_prev = UR5E_A[i - 1] if i > 0 else 0.0
        al_prev = UR5E_ALPHA[i - 1] if i > 0 else 0.0
        d = UR5E_D[i]
        xyz = (a_prev, -math.sin(al_prev) * d, math.cos(al_prev) * d)
        parts.append(
            f'  <joint name="{joint}" type="revolute">\n    <parent link="{parent}"/>\n    <child link="{link}"/>\n'
            f'    <origin xyz="{_v(xyz)}" rpy="{_v((al_prev, 0.0, 0.0))}"/>\n    <axis xyz="0 0 1"/>\n'
            f'    <limit lower="{_f(Q_LOWER[i])}" upper="{_f(Q_UPPER[i])}" effort="{_f(EFFORT[i])}" '
            f'velocity="{_f(QD_MAX)}"/>\n  </joint>\n'
        )
        parent = link
    # tool0 = last DH frame: Tx(a6) Rx(alpha6) = identity for the UR5e
    parts.append(_link_xml("tool0", [], 0.0, "ur_grey"))
    parts.append(_fixed_joint("wrist_3-tool0", "wrist_3_link", "tool0", (UR5E_A[5], 0.0, 0.0), (UR5E_ALPHA[5], 0.0, 0.0)))
    parts.append(_link_xml("pusher", geom["pusher"], PUSHER_MASS, "pusher_black"))
    parts.append(_fixed_joint("tool0-pusher", "tool0", "pusher", (0.0, 0.0, tcp_offset_m), (0.0, 0.0, 0.0)))
    parts.append("</robot>\n")
    return "".join(parts)


def write_urdf(path: str | os.PathLike, tcp_offset_m: float = TCP_OFFSET_M) -> Path:
    """Write :func:`ur5e_urdf` to ``path`` atomically; returns the path."""
    p = Path(path)
    write_text_atomic(p, ur5e_urdf(tcp_offset_m))
    return p


def default_urdf_path() -> Path:
    """``fixtures/ur5e_s2r.urdf`` for the default ``TCP_OFFSET_M``, (re)generated if missing or stale."""
    text = ur5e_urdf()
    if not URDF_FIXTURE.is_file() or URDF_FIXTURE.read_text(encoding="utf-8") != text:
        write_text_atomic(URDF_FIXTURE, text)
    return URDF_FIXTURE
