"""Frame conversions for ROS/Foxglove output (REP-103 / REP-105), vectorised over samples.

Inside agisim-replay bodies are FRD and the local-level frame is NED (DESIGN §3). ROS wants
bodies FLU and the world ENU. With ``M = diag(1, -1, -1)`` (FRD <-> FLU, its own inverse) and
``P`` the NED -> ENU permutation, a body->NED DCM ``C_b_n`` becomes the ROS orientation
``C_flu_enu = P @ C_b_n @ M``, a body-resolved vector ``v_frd`` becomes ``M @ v_frd`` and an
NED vector ``P @ v_n``.

``map`` is a Cartesian east-north-up frame fixed to the earth, its origin and axes those of the
local ENU frame at an anchor point (the first sample's platform position): positions are exact
(ECEF difference rotated into the anchor's ENU axes), not a flat-earth approximation.
"""

from __future__ import annotations

import numpy as np

from agisim_replay.core.earth import OMEGA_IE, C_n_e, geodetic_to_ecef
from agisim_replay.core.rotation import dcm_to_quat
from agisim_replay.records import GimbalGeometry

Array = np.ndarray

#: FRD <-> FLU (and NED <-> "NWU"-style flips of y and z); symmetric, its own inverse.
M_FRD_FLU = np.diag([1.0, -1.0, -1.0])
#: NED -> ENU coordinates: (e, n, u) = (n_E, n_N, -n_D).
P_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def ros_orientation(C_b_n: Array) -> Array:
    """FRD-body -> NED DCMs (N, 3, 3) -> ROS DCMs FLU-body -> ENU (N, 3, 3)."""
    return P_NED_ENU @ C_b_n @ M_FRD_FLU


def quat_xyzw(C: Array) -> Array:
    """DCMs (N, 3, 3) (child axes -> parent axes) -> unit quaternions (N, 4) ordered x, y, z, w
    (ROS order), w >= 0 (the core's Shepperd conversion)."""
    C = np.asarray(C, dtype=float)
    if C.shape[0] == 0:
        return np.zeros((0, 4))
    return dcm_to_quat(C)[:, [1, 2, 3, 0]]


def flu(v_frd: Array) -> Array:
    """Body vectors FRD (N, 3) -> FLU (N, 3)."""
    return v_frd * np.array([1.0, -1.0, -1.0])


class MapFrame:
    """The earth-fixed local ENU ``map`` frame anchored at ``(lat0, lon0, h0)``."""

    def __init__(self, lat0_rad: float, lon0_rad: float, h0_m: float) -> None:
        self.lat0_rad = float(lat0_rad)
        self.lon0_rad = float(lon0_rad)
        self.h0_m = float(h0_m)
        self.r0_e = geodetic_to_ecef(np.array(lat0_rad), np.array(lon0_rad), np.array(h0_m))
        # ECEF -> map (ENU at the anchor)
        self.C_e_map = P_NED_ENU @ C_n_e(np.array(lat0_rad), np.array(lon0_rad)).T

    def position(self, lat_rad: Array, lon_rad: Array, h_m: Array) -> Array:
        """Positions (N, 3) m in map axes (east, north, up from the anchor).

        Written out element by element, not as an (N, 3) @ (3, 3) product: BLAS picks kernels
        by N that round differently, and a row must not depend on how the stream was cut."""
        d = geodetic_to_ecef(lat_rad, lon_rad, h_m) - self.r0_e
        C = self.C_e_map
        return d[:, 0:1] * C[:, 0] + d[:, 1:2] * C[:, 1] + d[:, 2:3] * C[:, 2]

    def orientation(self, lat_rad: Array, lon_rad: Array, C_b_n: Array) -> Array:
        """FRD-body -> NED DCMs at (lat, lon) -> FLU-body -> map DCMs (N, 3, 3)."""
        return self.C_e_map @ C_n_e(lat_rad, lon_rad) @ C_b_n @ M_FRD_FLU


def earth_rate_body(lat_rad: Array, C_b_n: Array) -> Array:
    """Earth rotation rate resolved in the body frame (N, 3) rad/s (body axes as ``C_b_n``)."""
    lat = np.asarray(lat_rad, dtype=float)
    w_n = np.stack([OMEGA_IE * np.cos(lat), np.zeros_like(lat), -OMEGA_IE * np.sin(lat)], -1)
    return np.einsum("nji,nj->ni", C_b_n, w_n)


def rot_x(a: Array) -> Array:
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def rot_y(a: Array) -> Array:
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def rot_z(a: Array) -> Array:
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def gimbal_links(gimbal_rad: Array, geometry: GimbalGeometry) -> list[tuple[str, str, Array, Array]]:
    """The four gimbal links as ROS transforms ``(parent, child, t (N,3), C_child_parent (N,3,3))``
    in FLU axes: base_link -> gimbal_pan -> gimbal_tilt -> gimbal_roll -> imu_link.

    Pan about z_bc, tilt about y_gP, roll about x_gT (DESIGN §3); each internal FRD frame X
    becomes the ROS frame with axes ``M X``, so a link (``C`` child->parent, lever ``l`` in the
    parent) becomes ``t = M l``, ``R = M C M``.
    """
    g = np.asarray(gimbal_rad, dtype=float)
    n = g.shape[0]
    M = M_FRD_FLU
    geo = geometry
    links = [
        ("base_link", "gimbal_pan", geo.l_bcgP_bc, rot_z(g[:, 0])),
        ("gimbal_pan", "gimbal_tilt", geo.l_gPgT_gP, rot_y(g[:, 1])),
        ("gimbal_tilt", "gimbal_roll", geo.l_gTgR_gT, rot_x(g[:, 2])),
        (
            "gimbal_roll",
            "imu_link",
            geo.l_gRbI_gR,
            np.broadcast_to(geo.C_bI_gR, (n, 3, 3)),
        ),
    ]
    out = []
    for parent, child, lever, C in links:
        t = np.broadcast_to(M @ np.asarray(lever, dtype=float), (n, 3))
        out.append((parent, child, t, M @ C @ M))
    return out
