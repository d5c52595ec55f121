"""Topics of the MCAP sink: what each carries, its schema, and a whole-batch encoder.

Two profiles share the same derived quantities (``Derived``, per block of samples):

* ``ros2``: CDR messages (``sensor_msgs/msg/Imu``, ``NavSatFix``, ``JointState``,
  ``nav_msgs/msg/Odometry``, ``tf2_msgs/msg/TFMessage``, ``agisim_msgs/msg/ImuIncrements``),
  each encoded for a whole block at once by a fixed ``CdrLayout``.
* ``foxglove``: JSON messages with Foxglove's well-known schemas (``foxglove.LocationFix``,
  ``foxglove.FrameTransforms``, ``foxglove.PoseInFrame``) and our ``agisim.Imu`` /
  ``agisim.GimbalAngles`` (JSON schema from ``schemas/``).

Frames (REP-103/105): IMU vectors in ``imu_link`` FLU; ``/imu/data`` orientation is the IMU
truth attitude, FLU body relative to the local ENU frame at the IMU; ``/tf`` is the tree
``map -> odom -> base_link -> gimbal_pan -> gimbal_tilt -> gimbal_roll -> imu_link`` with the
earth-fixed ``map`` (ENU at the first platform position) and ``odom = map`` (truth does not
drift); odometry is in ``odom``. Truth topics carry zero covariances ("unknown", see
docs/mcap.md); only the virtual GNSS ``/gnss/fix`` states the covariance of its error model.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import cached_property
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from .mcap_cdr import ENCAPSULATION_LE, CdrEncoder, CdrLayout
from .mcap_frames import (
    MapFrame,
    earth_rate_body,
    flu,
    gimbal_links,
    quat_xyzw,
    ros_orientation,
)
from .mcap_schemas import json_schema_text, ros2msg_text
from .mcap_writer import MESSAGE_HEADER_SIZE
from .urdf import JOINTS, gimbal_urdf

Array = np.ndarray
IMU_FRAME = "imu_link"
BASE_FRAME = "base_link"
MAP_FRAME = "map"
ODOM_FRAME = "odom"
JOINT_NAMES = tuple(j[0] for j in JOINTS)
TF_FRAMES = (MAP_FRAME, ODOM_FRAME, BASE_FRAME, "gimbal_pan", "gimbal_tilt", "gimbal_roll", IMU_FRAME)
#: NavSatFix / LocationFix position_covariance_type values
COVARIANCE_TYPE_UNKNOWN, COVARIANCE_TYPE_DIAGONAL_KNOWN = 0, 2


class StreamState:
    """What topics carry from one block to the next: the map anchor and the last platform
    attitude (for backward-difference body rates)."""

    def __init__(self) -> None:
        self.map: MapFrame | None = None
        self.last_C_bc_map: Array | None = None
        self.segment: int | None = None
        self.described = False  # /robot_description written


class Derived:
    """Quantities of one block of samples (``ImuChunk``), computed on first use."""

    def __init__(self, chunk: Any, info: Any, state: StreamState) -> None:
        self.c = chunk
        self.info = info
        self.state = state
        if state.map is None:
            p = chunk.platform
            state.map = MapFrame(p.lat_rad[0], p.lon_rad[0], p.h_m[0])
        if state.segment != chunk.segment:  # after a gap, never difference across it
            state.last_C_bc_map = None
            state.segment = chunk.segment
        self.map = state.map

    @cached_property
    def t_ns(self) -> Array:
        return self.c.time_ns()

    @cached_property
    def virtual_gnss(self) -> dict[str, Array] | None:
        """Virtual GNSS fixes the chunk carries (``extra`` columns gnss_valid, gnss_t_valid_s,
        gnss_lat_rad, gnss_lon_rad, gnss_h_m, as ``validation.gnss.gnss_extra`` makes them), or
        None. ``rows``: samples at which a fix is delivered; ``stamp``: its time of validity."""
        ex = self.c.extra
        if "gnss_valid" not in ex:
            return None
        rows = np.nonzero(np.asarray(ex["gnss_valid"], dtype=bool))[0]
        t_valid = np.asarray(ex["gnss_t_valid_s"], dtype=float)[rows]
        return {
            "rows": rows,
            "stamp": np.int64(self.c.t0_ns) + np.round(t_valid * 1e9).astype(np.int64),
            "lat_rad": np.asarray(ex["gnss_lat_rad"], dtype=float)[rows],
            "lon_rad": np.asarray(ex["gnss_lon_rad"], dtype=float)[rows],
            "h_m": np.asarray(ex["gnss_h_m"], dtype=float)[rows],
        }

    def gnss_fix(self, sel: Array) -> tuple[Array, Array, Array, Array, Array]:
        """(stamp ns = time of validity, lat deg, lon deg, h m, covariance (n, 9) ENU m²) of the
        virtual fixes delivered at rows ``sel``: the diagonal of the error model's covariance
        (``gnss_pos_var_n`` north, east, down -> east, north, up)."""
        v = self.virtual_gnss
        assert v is not None
        at = np.searchsorted(v["rows"], sel)
        var_n = np.asarray(self.c.extra["gnss_pos_var_n"], dtype=float)[sel]
        cov = np.zeros((len(sel), 9))
        cov[:, 0], cov[:, 4], cov[:, 8] = var_n[:, 1], var_n[:, 0], var_n[:, 2]
        return v["stamp"][at], np.degrees(v["lat_rad"][at]), np.degrees(v["lon_rad"][at]), v["h_m"][at], cov

    def platform_fix(self, sel: Array) -> tuple[Array, Array, Array, Array]:
        """(stamp ns, lat deg, lon deg, h m) of the platform (base_link) truth at rows ``sel``."""
        p = self.c.platform
        return self.t_ns[sel], np.degrees(p.lat_rad[sel]), np.degrees(p.lon_rad[sel]), p.h_m[sel]

    def extra(self, name: str, sel: Array) -> Array:
        """An ``ImuChunk.extra`` column at rows ``sel`` as float (e.g. ``gimbal_cmd_rad``)."""
        return np.asarray(self.c.extra[name], dtype=float)[sel]

    @cached_property
    def q_imu_enu(self) -> Array:
        """IMU truth attitude, FLU body -> local ENU, quaternions (N, 4) x y z w."""
        return quat_xyzw(ros_orientation(self.c.imu.C_b_n))

    def imu_columns(self, which: str) -> dict[str, Array]:
        """IMU message columns (FLU) of the measured (``meas``) or true signals, cached."""
        cache = self.__dict__.setdefault("_imu_cols", {})
        if which not in cache:
            cache[which] = self._imu_columns(which)
        return cache[which]  # type: ignore[no-any-return]

    def _imu_columns(self, which: str) -> dict[str, Array]:
        sig = self.c.meas if which == "meas" else self.c.true
        return {
            "stamp": self.t_ns,
            "q": self.q_imu_enu,
            "w": flu(sig.omega_ibI_bI),
            "f": flu(sig.f_ibI_bI),
            "dv": flu(sig.dv_ibI_bI),
            "dth": flu(sig.dtheta_ibI_bI),
            "dt": self.c.dt_s,
        }

    # -- map-frame poses (computed at selected rows only)
    def pose(self, which: str, sel: Array) -> tuple[Array, Array]:
        """Position (n, 3) m in map and orientation DCM FLU body -> map (n, 3, 3)."""
        p = getattr(self.c, which)
        pos = self.map.position(p.lat_rad[sel], p.lon_rad[sel], p.h_m[sel])
        C = self.map.orientation(p.lat_rad[sel], p.lon_rad[sel], p.C_b_n[sel])
        return pos, C

    def velocity_body(self, which: str, sel: Array) -> Array:
        """Earth-relative velocity resolved in the FLU body (n, 3) m/s."""
        p = getattr(self.c, which)
        return flu(np.einsum("nji,nj->ni", p.C_b_n[sel], p.v_n[sel]))

    def imu_rate_wrt_earth(self, sel: Array) -> Array:
        """Mean angular rate of the IMU w.r.t. the earth (= map), FLU (n, 3) rad/s."""
        w = self.c.true.omega_ibI_bI[sel] - earth_rate_body(self.c.imu.lat_rad[sel], self.c.imu.C_b_n[sel])
        return flu(w)

    def platform_rate(self, sel: Array) -> Array:
        """Mean angular rate of base_link w.r.t. map over each IMU interval, FLU (n, 3) rad/s:
        ``rotvec(C_{k-1}^T C_k) / dt_k`` of the platform attitude in map (the previous sample
        is taken from the carry across blocks; at the stream start the first interval's rate
        is the second's)."""
        p = self.c.platform

        def C_at(idx: Array) -> Array:
            return self.map.orientation(p.lat_rad[idx], p.lon_rad[idx], p.C_b_n[idx])

        cur = C_at(sel)
        prev = np.empty_like(cur)
        dt = self.c.dt_s[sel].astype(float)
        has = sel >= 1
        if has.any():
            prev[has] = C_at(sel[has] - 1)
        if (~has).any():  # only row 0 of the block
            if self.state.last_C_bc_map is not None:
                prev[~has] = self.state.last_C_bc_map
            elif len(self.c) > 1:  # stream start: forward difference over the first interval
                prev[~has] = cur[~has]
                cur = cur.copy()
                cur[~has] = C_at(np.array([1]))
                dt[~has] = self.c.dt_s[1]
            else:
                prev[~has] = cur[~has]
        dC = np.swapaxes(prev, -1, -2) @ cur
        return Rotation.from_matrix(dC).as_rotvec() / dt[:, None]

    def remember(self) -> None:
        """Store the carry for the next block (last platform attitude in map)."""
        p = self.c.platform
        self.state.last_C_bc_map = self.map.orientation(p.lat_rad[-1:], p.lon_rad[-1:], p.C_b_n[-1:])[0]

    def tf(self, sel: Array) -> list[tuple[str, str, Array, Array]]:
        """The six transforms of the tree at rows ``sel``: (parent, child, t, q xyzw);
        ``map -> odom`` is the identity (a truth platform's odometry does not drift)."""
        pos, C = self.pose("platform", sel)
        n = len(sel)
        identity = np.zeros((n, 4))
        identity[:, 3] = 1.0
        out = [(MAP_FRAME, ODOM_FRAME, np.zeros((n, 3)), identity), (ODOM_FRAME, BASE_FRAME, pos, quat_xyzw(C))]
        for parent, child, t, R in gimbal_links(self.c.gimbal_rad[sel], self.info.geometry):
            out.append((parent, child, np.asarray(t), quat_xyzw(np.asarray(R))))
        return out

    def tf_columns(self, sel: Array) -> dict[str, Array]:
        """:meth:`tf` as encoder columns: ``stamp`` and per link i ``t{i}``, ``q{i}``."""
        cols: dict[str, Array] = {"stamp": self.t_ns[sel]}
        for i, (_, _, t, q) in enumerate(self.tf(sel)):
            cols[f"t{i}"] = t
            cols[f"q{i}"] = q
        return cols


@dataclass
class Topic:
    """One channel: topic name, schema, message encoding, its rate option (None: every IMU
    sample) and ``encode(derived, rows) -> payload`` ((n, size) uint8 or list of bytes)."""

    topic: str
    schema_name: str
    schema_encoding: str
    schema_text: str | bytes  # text (ros2msg, jsonschema) or binary (protobuf FileDescriptorSet)
    message_encoding: str
    rate_option: str | None
    encode: Callable[[Derived, Array], Any]
    #: True: ``encode`` returns ``(n, MESSAGE_HEADER_SIZE + size)`` records for
    #: ``McapFileWriter.add_sampled``; False: a list of payload bytes for ``add_batches``.
    fixed: bool = False
    #: Rows to publish instead of the rate-decimated ones (None from it: use the decimation).
    select: Callable[[Derived], Array | None] | None = None


def _gnss_rows(d: Derived) -> Array | None:
    v = d.virtual_gnss
    return np.zeros(0, dtype=np.int64) if v is None else v["rows"]


def _first_row_once(d: Derived) -> Array:
    """Row 0 of the first block of the stream, nothing after (messages published once)."""
    if d.state.described or len(d.c) == 0:
        return np.zeros(0, dtype=np.int64)
    d.state.described = True
    return np.zeros(1, dtype=np.int64)


def gnss_frame(info: Any) -> str:
    """Frame of the virtual GNSS fixes: the IMU (the receiver measures at b_I) or, with an
    antenna lever arm on the airframe, base_link (the fix is of the antenna at that lever arm)."""
    gnss = (getattr(info, "config", None) or {}).get("gnss") or {}
    return BASE_FRAME if gnss.get("lever_arm_bc_m") is not None else IMU_FRAME


def _urdf_text(info: Any) -> str:
    """The gimbal URDF of the run's geometry (the default geometry when the info has none)."""
    from agisim_replay.records import GimbalGeometry

    geometry = getattr(info, "geometry", None)
    return gimbal_urdf(geometry if geometry is not None else GimbalGeometry())


def _has(info: Any, name: str) -> bool:
    return name in (getattr(info, "extra_fields", None) or {})


# ====================================================================== ROS 2 (CDR)
def _imu_layout(frame: str = IMU_FRAME) -> CdrEncoder:
    return (
        CdrLayout()
        .header("stamp", frame)
        .field("q", "f8", 4)
        .field("q_cov", "f8", 9)
        .field("w", "f8", 3)
        .field("w_cov", "f8", 9)
        .field("f", "f8", 3)
        .field("f_cov", "f8", 9)
        .build()
    )


def _increments_layout(frame: str = IMU_FRAME) -> CdrEncoder:
    return CdrLayout().header("stamp", frame).field("dt", "f8").field("dv", "f8", 3).field("dth", "f8", 3).build()


def _navsat_layout(frame: str = IMU_FRAME) -> CdrEncoder:
    return (
        CdrLayout()
        .header("stamp", frame)
        .const("i1", 0)
        .const("u2", 1)  # STATUS_FIX, SERVICE_GPS
        .field("lat", "f8")
        .field("lon", "f8")
        .field("alt", "f8")
        .field("cov", "f8", 9)
        .field("cov_type", "u1")
        .build()
    )


def _odom_layout(child: str) -> CdrEncoder:
    return (
        CdrLayout()
        .header("stamp", ODOM_FRAME)
        .string(child)
        .field("p", "f8", 3)
        .field("q", "f8", 4)
        .const("f8", np.zeros(36))
        .field("v", "f8", 3)
        .field("w", "f8", 3)
        .const("f8", np.zeros(36))
        .build()
    )


def _tf_layout() -> CdrEncoder:
    lay = CdrLayout().sequence_length(len(TF_FRAMES) - 1)
    for i in range(len(TF_FRAMES) - 1):
        lay.header("stamp", TF_FRAMES[i]).string(TF_FRAMES[i + 1])
        lay.field(f"t{i}", "f8", 3).field(f"q{i}", "f8", 4)
    return lay.build()


def _pointing_error_layout() -> CdrEncoder:
    return CdrLayout().header("stamp", IMU_FRAME).field("angle", "f8").build()


def ros_string(text: str) -> bytes:
    """CDR of a ``std_msgs/msg/String``."""
    data = text.encode("utf-8") + b"\x00"
    return ENCAPSULATION_LE + len(data).to_bytes(4, "little") + data


def _joint_layout() -> CdrEncoder:
    lay = CdrLayout().header("stamp", "").sequence_length(len(JOINT_NAMES))
    for name in JOINT_NAMES:
        lay.string(name)
    return lay.sequence_length(3).field("pos", "f8", 3).sequence_length(0).sequence_length(0).build()


def ros2_topics(info: Any, imu_frame: str = IMU_FRAME) -> list[Topic]:
    """Topics of the ``ros2`` profile. Covariances: variances of the white noise (RunInfo) on
    the diagonal for ``/imu/data``, the error model's for ``/gnss/fix``; zeros elsewhere.
    ``imu_frame``: the frame id of the IMU's own messages (``/imu/*``)."""
    imu, inc, fix, tf, js, perr = (
        _imu_layout(imu_frame),
        _increments_layout(imu_frame),
        _navsat_layout(BASE_FRAME),
        _tf_layout(),
        _joint_layout(),
        _pointing_error_layout(),
    )
    gnss = _navsat_layout(gnss_frame(info))
    odom_b, odom_i = _odom_layout(BASE_FRAME), _odom_layout(imu_frame)
    var_w = np.diag(np.square(np.asarray(info.noise_omega_sd, dtype=float))).reshape(9)
    var_f = np.diag(np.square(np.asarray(info.noise_f_sd, dtype=float))).reshape(9)
    zeros9 = np.zeros(9)
    H = MESSAGE_HEADER_SIZE  # records are framed in place by the writer

    def imu_enc(which: str) -> Callable[[Derived, Array], Array]:
        cov_w, cov_f = (var_w, var_f) if which == "meas" else (zeros9, zeros9)

        def enc(d: Derived, sel: Array) -> Array:
            cols = {k: v[sel] for k, v in d.imu_columns(which).items()}
            cols.update(q_cov=zeros9, w_cov=cov_w, f_cov=cov_f)
            return imu.encode(len(sel), cols, H)

        return enc

    def inc_enc(d: Derived, sel: Array) -> Array:
        cols = {k: v[sel] for k, v in d.imu_columns("meas").items()}
        return inc.encode(len(sel), cols, H)

    def fix_enc(d: Derived, sel: Array) -> Array:
        stamp, lat, lon, alt = d.platform_fix(sel)
        cols = {"stamp": stamp, "lat": lat, "lon": lon, "alt": alt, "cov": zeros9, "cov_type": COVARIANCE_TYPE_UNKNOWN}
        return fix.encode(len(sel), cols, H)

    def gnss_enc(d: Derived, sel: Array) -> Array:
        stamp, lat, lon, alt, cov = d.gnss_fix(sel)
        cols = {"stamp": stamp, "lat": lat, "lon": lon, "alt": alt, "cov": cov, "cov_type": COVARIANCE_TYPE_DIAGONAL_KNOWN}
        return gnss.encode(len(sel), cols, H)

    def odom_enc(which: str) -> Callable[[Derived, Array], Array]:
        lay = odom_b if which == "platform" else odom_i

        def enc(d: Derived, sel: Array) -> Array:
            pos, C = d.pose(which, sel)
            w = d.platform_rate(sel) if which == "platform" else d.imu_rate_wrt_earth(sel)
            return lay.encode(
                len(sel),
                {
                    "stamp": d.t_ns[sel],
                    "p": pos,
                    "q": quat_xyzw(C),
                    "v": d.velocity_body(which, sel),
                    "w": w,
                },
                H,
            )

        return enc

    def tf_enc(d: Derived, sel: Array) -> Array:
        return tf.encode(len(sel), d.tf_columns(sel), H)

    def js_enc(column: str | None) -> Callable[[Derived, Array], Array]:
        def enc(d: Derived, sel: Array) -> Array:
            pos = d.c.gimbal_rad[sel] if column is None else d.extra(column, sel)
            return js.encode(len(sel), {"stamp": d.t_ns[sel], "pos": pos}, H)

        return enc

    def perr_enc(d: Derived, sel: Array) -> Array:
        return perr.encode(len(sel), {"stamp": d.t_ns[sel], "angle": d.extra("pointing_error_rad", sel)}, H)

    urdf_enc = _constant(ros_string(_urdf_text(info)))

    def t(topic: str, schema: str, rate: str | None, enc: Callable[[Derived, Array], Any]) -> Topic:
        return Topic(topic, schema, "ros2msg", ros2msg_text(schema), "cdr", rate, enc, True)

    encoders = {"imu:meas": imu_enc("meas"), "imu:true": imu_enc("true"), "inc": inc_enc, "fix": fix_enc,
                "gnss": gnss_enc, "odom:platform": odom_enc("platform"), "odom:imu": odom_enc("imu"), "tf": tf_enc,
                "gimbal:actual": js_enc(None), "gimbal:cmd": js_enc("gimbal_cmd_rad"), "perr": perr_enc,
                "urdf": urdf_enc}
    return _topic_list(info, 0, t, encoders)


# ====================================================================== Foxglove (JSON)
_TS = '"timestamp":{"sec":%d,"nsec":%d}'
_V = '{"x":%r,"y":%r,"z":%r}'
_Q = '{"x":%r,"y":%r,"z":%r,"w":%r}'


def _stamps(t_ns: Array) -> tuple[list[int], list[int]]:
    sec = np.floor_divide(t_ns, 1_000_000_000)
    return sec.tolist(), (t_ns - sec * 1_000_000_000).tolist()


def _render(template: str, t_ns: Array, cols: list[Array]) -> list[bytes]:
    """``template % (sec, nsec, *floats)`` per row -> UTF-8 JSON messages."""
    sec, nsec = _stamps(t_ns)
    rows = np.column_stack([np.asarray(c, dtype=float).reshape(len(t_ns), -1) for c in cols])
    return [(template % (s, ns, *r)).encode() for s, ns, r in zip(sec, nsec, rows.tolist(), strict=True)]


def foxglove_topics(info: Any, imu_frame: str = IMU_FRAME) -> list[Topic]:
    """Topics of the ``foxglove`` profile (JSON encoding, JSON-schema schemas); ``imu_frame`` as
    for :func:`ros2_topics`."""
    imu_t = (
        "{"
        + _TS
        + f',"frame_id":"{imu_frame}","orientation":'
        + _Q
        + ',"angular_velocity":'
        + _V
        + ',"linear_acceleration":'
        + _V
        + ',"delta_angle":'
        + _V
        + ',"delta_velocity":'
        + _V
        + ',"interval":%r}'
    )

    def fix_template(frame: str) -> str:
        return ("{" + _TS + f',"frame_id":"{frame}","latitude":%r,"longitude":%r,"altitude":%r,'
                '"position_covariance":[%r,%r,%r,%r,%r,%r,%r,%r,%r],"position_covariance_type":%d}')

    fix_t, gnss_t = fix_template(BASE_FRAME), fix_template(gnss_frame(info))
    pose_t = "{" + _TS + ',"frame_id":"' + MAP_FRAME + '","pose":{"position":' + _V + ',"orientation":' + _Q + "}}"
    tf_parts = []
    for i in range(len(TF_FRAMES) - 1):
        tf_parts.append(
            "{" + _TS + f',"parent_frame_id":"{TF_FRAMES[i]}","child_frame_id":'
            f'"{TF_FRAMES[i + 1]}","translation":' + _V + ',"rotation":' + _Q + "}"
        )
    tf_t = '{"transforms":[' + ",".join(tf_parts) + "]}"
    gim_t = "{" + _TS + ',"pan":%r,"tilt":%r,"roll":%r}'
    perr_t = "{" + _TS + f',"frame_id":"{IMU_FRAME}","angle":%r}}'

    def imu_enc(which: str) -> Callable[[Derived, Array], list[bytes]]:
        def enc(d: Derived, sel: Array) -> list[bytes]:
            c = d.imu_columns(which)
            return _render(imu_t, d.t_ns[sel], [c[k][sel] for k in ("q", "w", "f", "dth", "dv", "dt")])

        return enc

    def fix_enc(d: Derived, sel: Array) -> list[bytes]:
        stamp, lat, lon, alt = d.platform_fix(sel)
        n = len(sel)
        return _render(fix_t, stamp, [lat, lon, alt, np.zeros((n, 9)), np.full(n, COVARIANCE_TYPE_UNKNOWN)])

    def gnss_enc(d: Derived, sel: Array) -> list[bytes]:
        stamp, lat, lon, alt, cov = d.gnss_fix(sel)
        return _render(gnss_t, stamp, [lat, lon, alt, cov, np.full(len(sel), COVARIANCE_TYPE_DIAGONAL_KNOWN)])

    def pose_enc(which: str) -> Callable[[Derived, Array], list[bytes]]:
        def enc(d: Derived, sel: Array) -> list[bytes]:
            pos, C = d.pose(which, sel)
            return _render(pose_t, d.t_ns[sel], [pos, quat_xyzw(C)])

        return enc

    def tf_enc(d: Derived, sel: Array) -> list[bytes]:
        t_ns = d.t_ns[sel]
        sec, nsec = _stamps(t_ns)
        cols: list[Array] = []
        for _, _, t, q in d.tf(sel):
            cols += [t, q]
        rows = np.column_stack(cols).tolist()
        out = []
        for s, ns, r in zip(sec, nsec, rows, strict=True):
            vals: list[Any] = []
            for i in range(len(TF_FRAMES) - 1):
                vals += [s, ns, *r[7 * i : 7 * i + 7]]
            out.append((tf_t % tuple(vals)).encode())
        return out

    def gim_enc(column: str | None) -> Callable[[Derived, Array], list[bytes]]:
        def enc(d: Derived, sel: Array) -> list[bytes]:
            ang = d.c.gimbal_rad[sel] if column is None else d.extra(column, sel)
            return _render(gim_t, d.t_ns[sel], [ang])

        return enc

    def perr_enc(d: Derived, sel: Array) -> list[bytes]:
        return _render(perr_t, d.t_ns[sel], [d.extra("pointing_error_rad", sel)])

    urdf = json.dumps({"data": _urdf_text(info)}, separators=(",", ":")).encode()

    def t(topic: str, schema: str, rate: str | None, enc: Callable[[Derived, Array], Any]) -> Topic:
        return Topic(topic, schema, "jsonschema", json_schema_text(_SCHEMA_FILES[schema] + ".json"), "json", rate, enc)

    return _topic_list(info, 1, t, _foxglove_encoders(imu_enc, fix_enc, gnss_enc, pose_enc, tf_enc, gim_enc,
                                                      perr_enc, urdf))


#: schema name -> file under schemas/ (without the .json / .proto suffix)
_SCHEMA_FILES = {
    "agisim.Imu": "agisim/Imu",
    "foxglove.LocationFix": "foxglove/LocationFix",
    "foxglove.PoseInFrame": "foxglove/PoseInFrame",
    "foxglove.FrameTransforms": "foxglove/FrameTransforms",
    "agisim.GimbalAngles": "agisim/GimbalAngles",
    "agisim.PointingError": "agisim/PointingError",
    "agisim.RobotDescription": "agisim/RobotDescription",
}

#: The topics of both profiles: (topic, ros2 schema, foxglove schema, rate option, encoder,
#: the RunInfo.extra_fields column the topic needs). None: not in that profile / always there.
TOPIC_TABLE: tuple[tuple[str, str | None, str | None, str | None, str, str | None], ...] = (
    ("/imu/data", "sensor_msgs/msg/Imu", "agisim.Imu", None, "imu:meas", None),
    ("/imu/increments", "agisim_msgs/msg/ImuIncrements", None, None, "inc", None),
    ("/imu/truth", "sensor_msgs/msg/Imu", "agisim.Imu", "truth_rate_hz", "imu:true", None),
    ("/platform/fix", "sensor_msgs/msg/NavSatFix", "foxglove.LocationFix", "fix_rate_hz", "fix", None),
    ("/platform/odom", "nav_msgs/msg/Odometry", None, "odom_rate_hz", "odom:platform", None),
    ("/imu/odom", "nav_msgs/msg/Odometry", None, "odom_rate_hz", "odom:imu", None),
    ("/platform/pose", None, "foxglove.PoseInFrame", "odom_rate_hz", "pose:platform", None),
    ("/imu/pose", None, "foxglove.PoseInFrame", "odom_rate_hz", "pose:imu", None),
    ("/tf", "tf2_msgs/msg/TFMessage", "foxglove.FrameTransforms", "tf_rate_hz", "tf", None),
    ("/gimbal/joint_states", "sensor_msgs/msg/JointState", None, "joint_state_rate_hz", "gimbal:actual", None),
    ("/gimbal/angles", None, "agisim.GimbalAngles", "joint_state_rate_hz", "gimbal:actual", None),
    ("/robot_description", "std_msgs/msg/String", "agisim.RobotDescription", None, "urdf", None),
    # the virtual receiver (--gnss); pointing / stabilising profiles: command, pointing error
    ("/gnss/fix", "sensor_msgs/msg/NavSatFix", "foxglove.LocationFix", None, "gnss", "gnss_valid"),
    ("/gimbal/command", "sensor_msgs/msg/JointState", "agisim.GimbalAngles", "joint_state_rate_hz", "gimbal:cmd",
     "gimbal_cmd_rad"),
    ("/gimbal/pointing_error", "agisim_msgs/msg/PointingError", "agisim.PointingError", "joint_state_rate_hz",
     "perr", "pointing_error_rad"),
)
#: rows chosen by a topic's own rule instead of its rate (see Topic.select)
_SELECT = {"urdf": _first_row_once, "gnss": _gnss_rows}


def _constant(payload: bytes) -> Callable[[Derived, Array], list[bytes]]:
    """An encoder that writes the same message at every selected row."""

    def enc(d: Derived, sel: Array) -> list[bytes]:
        return [payload] * len(sel)

    return enc


def _foxglove_encoders(imu_enc: Any, fix_enc: Any, gnss_enc: Any, pose_enc: Any, tf_enc: Any, gim_enc: Any,
                       perr_enc: Any, urdf: bytes) -> dict[str, Any]:
    """The foxglove profile's encoders by TOPIC_TABLE key (the same for JSON and protobuf)."""
    return {"imu:meas": imu_enc("meas"), "imu:true": imu_enc("true"), "fix": fix_enc, "gnss": gnss_enc,
            "pose:platform": pose_enc("platform"), "pose:imu": pose_enc("imu"), "tf": tf_enc,
            "gimbal:actual": gim_enc(None), "gimbal:cmd": gim_enc("gimbal_cmd_rad"), "perr": perr_enc,
            "urdf": _constant(urdf)}


def _topic_list(info: Any, profile: int, t: Callable[..., Topic], encoders: dict[str, Any]) -> list[Topic]:
    """The topics of ``TOPIC_TABLE`` in ``profile`` (0 ros2, 1 foxglove) that this run has;
    ``t(topic, schema, rate option, encoder)`` makes a Topic."""
    out = []
    for row in TOPIC_TABLE:
        topic, schema, rate, enc, needs = row[0], row[1 + profile], row[3], row[4], row[5]
        if schema is None or (needs is not None and not _has(info, needs)):
            continue
        one = t(topic, schema, rate, encoders[enc])
        if enc == "urdf":
            one = replace(one, fixed=False)
        if enc in _SELECT:
            one = replace(one, select=_SELECT[enc])
        out.append(one)
    return out


# ====================================================================== Foxglove (protobuf)
def foxglove_proto_topics(info: Any, imu_frame: str = IMU_FRAME) -> list[Topic]:
    """Topics of the ``foxglove`` profile with ``foxglove_encoding=protobuf``: the same topics
    and fields as the JSON variant, protobuf messages with FileDescriptorSet schemas built from
    ``schemas/*/*.proto``."""
    from .mcap_proto import ProtoEncoder, ProtoLayout, descriptor_set

    def imu_build(lay: ProtoLayout, pat: tuple[int, int]) -> None:
        lay.timestamp(1, "stamp", pat).string(2, imu_frame).quaternion(3, "q")
        lay.vector3(4, "w").vector3(5, "f").vector3(6, "dth").vector3(7, "dv").double(8, "dt")

    def fix_builder(frame: str) -> Callable[[ProtoLayout, tuple[int, int]], None]:
        def build(lay: ProtoLayout, pat: tuple[int, int]) -> None:
            lay.double(1, "lat").double(2, "lon").double(3, "alt").packed_doubles(4, "cov", 9)
            lay.varint(5, "cov_type", 1).timestamp(6, "stamp", pat).string(7, frame)

        return build

    def pose_build(lay: ProtoLayout, pat: tuple[int, int]) -> None:
        pose = ProtoLayout().vector3(1, "p").quaternion(2, "q")
        lay.timestamp(1, "stamp", pat).string(2, MAP_FRAME).message(3, pose)

    def tf_build(lay: ProtoLayout, pat: tuple[int, int]) -> None:
        for i in range(len(TF_FRAMES) - 1):
            one = ProtoLayout().timestamp(1, "stamp", pat).string(2, TF_FRAMES[i])
            one.string(3, TF_FRAMES[i + 1]).vector3(4, f"t{i}").quaternion(5, f"q{i}")
            lay.message(1, one)

    def gim_build(lay: ProtoLayout, pat: tuple[int, int]) -> None:
        lay.timestamp(1, "stamp", pat).double(2, "g#0").double(3, "g#1").double(4, "g#2")

    def perr_build(lay: ProtoLayout, pat: tuple[int, int]) -> None:
        lay.timestamp(1, "stamp", pat).string(2, IMU_FRAME).double(3, "angle")

    imu, fix, gnss, pose, tf, gim, perr = (
        ProtoEncoder(f)
        for f in (imu_build, fix_builder(BASE_FRAME), fix_builder(gnss_frame(info)), pose_build, tf_build, gim_build,
                  perr_build)
    )

    def imu_enc(which: str) -> Callable[[Derived, Array], Any]:
        def enc(d: Derived, sel: Array) -> Any:
            return imu.encode({k: v[sel] for k, v in d.imu_columns(which).items()})

        return enc

    def fix_enc(d: Derived, sel: Array) -> Any:
        stamp, lat, lon, alt = d.platform_fix(sel)
        n = len(sel)
        return fix.encode({"stamp": stamp, "lat": lat, "lon": lon, "alt": alt, "cov": np.zeros((n, 9)),
                           "cov_type": np.full(n, COVARIANCE_TYPE_UNKNOWN)})

    def gnss_enc(d: Derived, sel: Array) -> Any:
        stamp, lat, lon, alt, cov = d.gnss_fix(sel)
        return gnss.encode({"stamp": stamp, "lat": lat, "lon": lon, "alt": alt, "cov": cov,
                            "cov_type": np.full(len(sel), COVARIANCE_TYPE_DIAGONAL_KNOWN)})

    def pose_enc(which: str) -> Callable[[Derived, Array], Any]:
        def enc(d: Derived, sel: Array) -> Any:
            pos, C = d.pose(which, sel)
            return pose.encode({"stamp": d.t_ns[sel], "p": pos, "q": quat_xyzw(C)})

        return enc

    def tf_enc(d: Derived, sel: Array) -> Any:
        return tf.encode(d.tf_columns(sel))

    def gim_enc(column: str | None) -> Callable[[Derived, Array], Any]:
        def enc(d: Derived, sel: Array) -> Any:
            ang = d.c.gimbal_rad[sel] if column is None else d.extra(column, sel)
            return gim.encode({"stamp": d.t_ns[sel], "g": ang})

        return enc

    def perr_enc(d: Derived, sel: Array) -> Any:
        return perr.encode({"stamp": d.t_ns[sel], "angle": d.extra("pointing_error_rad", sel)})

    urdf = bytes(ProtoLayout().string(1, _urdf_text(info)).buf)

    def t(topic: str, schema: str, rate: str | None, enc: Callable[[Derived, Array], Any]) -> Topic:
        return Topic(topic, schema, "protobuf", descriptor_set(_SCHEMA_FILES[schema] + ".proto"), "protobuf", rate, enc)

    return _topic_list(info, 1, t, _foxglove_encoders(imu_enc, fix_enc, gnss_enc, pose_enc, tf_enc, gim_enc,
                                                      perr_enc, urdf))
