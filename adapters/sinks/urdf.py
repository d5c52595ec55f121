"""A URDF of the gimbal (``/robot_description``), so viewers draw its frames as bodies.

Links ``base_link -> gimbal_pan -> gimbal_tilt -> gimbal_roll -> imu_link`` (the names of
``/tf``), in ROS FLU axes. Each joint's origin is the run's lever arm converted to FLU
(``M l``, ``M = diag(1, -1, -1)``); at zero angles the gimbal frames are parallel to
``base_link`` (DESIGN §3), so the revolute joints have no origin rotation. A rotation by the
agisim angle ``a`` about an FRD axis is ``M R(a) M`` in FLU: about z and y that is the rotation
by ``-a``, so the pan and tilt joints turn about ``0 0 -1`` and ``0 -1 0`` and the roll joint
about ``1 0 0``; ``sensor_msgs/JointState`` positions are the agisim angles, unchanged. The IMU
mounting ``C_bI_gR`` is a fixed joint with the roll-pitch-yaw (URDF: fixed-axis x, y, z) of
``M C_bI_gR M``.

Visuals: a plate for the airframe mount, a cylinder along every lever arm, a sphere at the roll
joint and a small box for the IMU (a viewer's per-link axes show the frames). Sizes are for
display only.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.spatial.transform import Rotation

from agisim_replay.records import GimbalGeometry

from .mcap_frames import M_FRD_FLU

#: (joint, parent, child, FLU axis) of the three gimbal joints
JOINTS = (
    ("gimbal_pan_joint", "base_link", "gimbal_pan", (0, 0, -1)),
    ("gimbal_tilt_joint", "gimbal_pan", "gimbal_tilt", (0, -1, 0)),
    ("gimbal_roll_joint", "gimbal_tilt", "gimbal_roll", (1, 0, 0)),
)
_COLORS = {"base_link": "0.6 0.6 0.6 0.5", "gimbal_pan": "0.9 0.6 0.1 1", "gimbal_tilt": "0.2 0.6 0.9 1",
           "gimbal_roll": "0.4 0.8 0.3 1", "imu_link": "0.9 0.9 0.9 1"}


def _f(x: float) -> str:
    """Shortest round-trip text of a float (and 0 for -0)."""
    return repr(float(x) + 0.0)


def _v(v: np.ndarray) -> str:
    return " ".join(_f(x) for x in v)


def _rpy(C: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw of a DCM (child axes -> parent axes): C = Rz(y) Ry(p) Rx(r)
    (at pitch +-90 deg the split between roll and yaw is arbitrary; scipy's choice is kept)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # gimbal lock: any split is the same rotation
        return np.asarray(Rotation.from_matrix(C).as_euler("xyz"))


def _cylinder_along(v: np.ndarray, radius: float) -> str:
    """A visual cylinder from the link origin to ``v`` (m, link axes); empty if |v| is tiny.
    Rz(yaw) Ry(pitch) turns the cylinder's z axis onto ``v``."""
    length = float(np.linalg.norm(v))
    if length < 1e-4:
        return ""
    pitch, yaw = np.arctan2(np.hypot(v[0], v[1]), v[2]), np.arctan2(v[1], v[0])
    return (f'<visual><origin xyz="{_v(v / 2)}" rpy="0 {_f(pitch)} {_f(yaw)}"/>'
            f'<geometry><cylinder radius="{_f(radius)}" length="{_f(length)}"/></geometry></visual>')


def gimbal_urdf(geometry: GimbalGeometry) -> str:
    """The URDF (XML text) of ``geometry``; deterministic for equal geometry."""
    M = M_FRD_FLU
    levers = [M @ lever for lever in geometry.levers]
    C_mount = M @ np.asarray(geometry.C_bI_gR, float) @ M
    links = ["base_link", "gimbal_pan", "gimbal_tilt", "gimbal_roll", "imu_link"]
    visuals = {
        "base_link": '<visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.4 0.3 0.02"/></geometry></visual>',
        "gimbal_roll": '<visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><sphere radius="0.012"/></geometry></visual>',
        "imu_link": ('<visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.03 0.03 0.02"/></geometry>'
                     '</visual>'),
    }
    for i, name in enumerate(links[:-1]):
        visuals[name] = visuals.get(name, "") + _cylinder_along(levers[i], 0.008)
    out = ['<?xml version="1.0"?>', '<robot name="agisim_gimbal">']
    for name in links:
        out.append(f'<material name="{name}_color"><color rgba="{_COLORS[name]}"/></material>')
    for name in links:
        vis = visuals[name].replace("</geometry></visual>", f'</geometry><material name="{name}_color"/></visual>')
        out.append(f'<link name="{name}">{vis}</link>')
    for i, (joint, parent, child, axis) in enumerate(JOINTS):
        out.append(
            f'<joint name="{joint}" type="continuous"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{_v(levers[i])}" rpy="0 0 0"/><axis xyz="{" ".join(map(str, axis))}"/></joint>'
        )
    out.append(
        f'<joint name="imu_mount_joint" type="fixed"><parent link="gimbal_roll"/><child link="imu_link"/>'
        f'<origin xyz="{_v(levers[3])}" rpy="{_v(_rpy(C_mount))}"/></joint>'
    )
    out.append("</robot>")
    return "\n".join(out) + "\n"
