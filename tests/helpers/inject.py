"""Inject estimator events into real log files (copies), in each format's own encoding.

Every injection makes the stretch *before* ``t_e`` wrong by the negative of an event, so that
the navigation solution jumps by the event at ``t_e`` — what an estimator reset looks like —
while the stretch from ``t_e`` on is the clean log's. A replay that removes the event (by moving
the earlier stretch back) therefore equals the replay of the clean log.

* ULog: pyulog reads the whole file and writes it back (``ULog.write_ulog``); with
  ``markers`` the PX4 reset counters and deltas are set as EKF2 sets them
  (``q_after = delta_q_reset ⊗ q_before``, ``x_after = x_before + delta_xy``, ...).
* tlog: every message is decoded with pymavlink and the changed ones re-packed (new CRC) with
  their original header, reception time and sequence.
* DataFlash: fields are patched in place at the offsets DFReader indexes, in the message's
  own struct format and multiplier.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np


# ------------------------------------------------------------------ ULog
def inject_ulog(src: Path, dst: Path, t_e: float, *, yaw_deg: float = 0.0, height_m: float = 0.0,
                north_m: float = 0.0, ref_lat_deg: float = 0.0, markers: bool = False,
                blowup: tuple[float, float] | None = None) -> float:
    """A copy of ``src`` with an event at ``t_e`` (s of the log's timestamp_sample clock, from its
    start). Returns the absolute time (s, the source's clock) of the first sample after it.

    yaw_deg: heading reset; height_m: height step (up); north_m: horizontal jump; ref_lat_deg:
    the reference latitude changes; blowup: (t0, t1) over which the solution diverges
    (velocity ramps to 400 m/s north, height runs away) instead.
    """
    from pyulog import ULog

    u = ULog(str(src))
    start = u.start_timestamp
    t_abs_us = start + int(round(t_e * 1e6))
    absolute = start > 1e15
    for d in u.data_list:
        if d.multi_id != 0:
            continue
        data = d.data
        ts = data["timestamp_sample"] if "timestamp_sample" in data else data["timestamp"]
        before = ts < t_abs_us
        if d.name == "vehicle_attitude" and yaw_deg:
            half = math.radians(-yaw_deg) / 2.0
            qz = np.array([math.cos(half), 0.0, 0.0, math.sin(half)])
            q = np.column_stack([data[f"q[{i}]"] for i in range(4)]).astype(float)
            q2 = _qmul(qz, q)
            for i in range(4):
                data[f"q[{i}]"] = np.where(before, q2[:, i], q[:, i]).astype(data[f"q[{i}]"].dtype)
            if markers:
                data["quat_reset_counter"] = (data["quat_reset_counter"] + (~before)).astype(data["quat_reset_counter"].dtype)
                h = math.radians(yaw_deg) / 2.0
                for i, v in enumerate((math.cos(h), 0.0, 0.0, math.sin(h))):
                    key = f"delta_q_reset[{i}]"
                    data[key] = np.where(before, data[key], v).astype(data[key].dtype)
        if d.name == "vehicle_local_position":
            if height_m:
                data["z"] = np.where(before, data["z"] + height_m, data["z"]).astype(data["z"].dtype)
                if markers:
                    data["z_reset_counter"] = (data["z_reset_counter"] + (~before)).astype(data["z_reset_counter"].dtype)
                    data["delta_z"] = np.where(before, data["delta_z"], -height_m).astype(data["delta_z"].dtype)
            if north_m:
                data["x"] = np.where(before, data["x"] - north_m, data["x"]).astype(data["x"].dtype)
                if markers:
                    data["xy_reset_counter"] = (data["xy_reset_counter"] + (~before)).astype(data["xy_reset_counter"].dtype)
                    data["delta_xy[0]"] = np.where(before, data["delta_xy[0]"], north_m).astype(data["delta_xy[0]"].dtype)
                    data["delta_xy[1]"] = np.where(before, data["delta_xy[1]"], 0.0).astype(data["delta_xy[1]"].dtype)
            if ref_lat_deg:
                data["ref_lat"] = np.where(before, data["ref_lat"] - ref_lat_deg, data["ref_lat"])
            if blowup is not None:
                t_rel = (ts - start) / 1e6
                a, b = blowup
                ramp = np.clip((t_rel - a) / (b - a), 0.0, 1.0) * ((t_rel >= a) & (t_rel <= b))
                data["vx"] = (data["vx"] + 400.0 * ramp).astype(data["vx"].dtype)
                data["z"] = (data["z"] - 4000.0 * ramp ** 2).astype(data["z"].dtype)
                data["vz"] = (data["vz"] - 8000.0 * ramp / (b - a)).astype(data["vz"].dtype)
    u.write_ulog(str(dst))
    return (t_abs_us - (start if absolute else 0)) / 1e6


def _qmul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product p ⊗ q of a quaternion p (4,) and quaternions q (N, 4), [w, x, y, z]."""
    w1, x1, y1, z1 = p
    w2, x2, y2, z2 = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.column_stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


# ------------------------------------------------------------------ tlog
def inject_tlog(src: Path, dst: Path, t_boot_e: float, *, yaw_deg: float = 0.0, height_m: float = 0.0,
                north_m: float = 0.0) -> None:
    """A copy of a tlog with an event at boot time ``t_boot_e`` (s): ATTITUDE yaw and
    GLOBAL_POSITION_INT lat/alt of the messages stamped before it are moved by the negative of
    the event. No marker: MAVLink has no reset records."""
    import os

    from pymavlink import mavutil
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    prev = os.environ.get("MAVLINK20")
    os.environ["MAVLINK20"] = "1"
    try:
        conn = mavutil.mavlink_connection(str(src), dialect="ardupilotmega", robust_parsing=True)
        out = bytearray()
        while True:
            msg = conn.recv_msg()
            if msg is None:
                break
            if msg.get_type() == "BAD_DATA":
                continue
            buf = bytes(msg.get_msgbuf())
            typ = msg.get_type()
            boot = getattr(msg, "time_boot_ms", None)
            if boot is not None and boot / 1e3 < t_boot_e and typ in ("ATTITUDE", "GLOBAL_POSITION_INT"):
                if typ == "ATTITUDE" and yaw_deg:
                    y = msg.yaw - math.radians(yaw_deg)
                    msg.yaw = (y + math.pi) % (2 * math.pi) - math.pi
                    buf = _repack(msg, mavlink)
                if typ == "GLOBAL_POSITION_INT" and (height_m or north_m):
                    msg.alt = int(round(msg.alt - 1000.0 * height_m))
                    msg.lat = int(round(msg.lat - math.degrees(north_m / 6_378_137.0) * 1e7))
                    buf = _repack(msg, mavlink)
            out += struct.pack(">Q", int(round(msg._timestamp * 1e6))) + buf
        conn.close()
    finally:
        if prev is None:
            os.environ.pop("MAVLINK20", None)
        else:
            os.environ["MAVLINK20"] = prev
    dst.write_bytes(bytes(out))


def _repack(msg: object, mavlink: object) -> bytes:
    """Re-encode a decoded message with its own header (system, component, sequence, version)."""
    v1 = bytes(msg.get_msgbuf())[0] == 0xFE  # type: ignore[attr-defined]  # MAVLink 1 magic
    mav = mavlink.MAVLink(None, srcSystem=msg.get_srcSystem(), srcComponent=msg.get_srcComponent())  # type: ignore[attr-defined]
    mav.seq = msg.get_seq()  # type: ignore[attr-defined]
    return bytes(msg.pack(mav, force_mavlink1=v1))  # type: ignore[attr-defined]


# ------------------------------------------------------------------ DataFlash
def inject_dataflash(src: Path, dst: Path, t_e: float, *, yaw_deg: float = 0.0, height_m: float = 0.0,
                     north_m: float = 0.0) -> None:
    """A copy of a .bin with an event at boot time ``t_e`` (s): ``ATT`` Yaw and ``POS`` Lat/Alt
    of the messages before it are patched in place by the negative of the event."""
    from agisim_replay.adapters.sources.dataflash import DataflashFile

    raw = bytearray(src.read_bytes())
    df = DataflashFile(str(src))
    try:
        changes = []
        if yaw_deg:
            changes.append(("ATT", "Yaw", lambda v: (v - yaw_deg) % 360.0))
        if height_m:
            changes.append(("POS", "Alt", lambda v: v - height_m))
        if north_m:
            changes.append(("POS", "Lat", lambda v: v - math.degrees(north_m / 6_378_137.0)))
        for name, col, fn in changes:
            _patch(df, raw, name, col, fn, t_e)
    finally:
        df.close()
    dst.write_bytes(bytes(raw))


def _patch(df, raw: bytearray, name: str, col: str, fn, t_e: float) -> None:
    import re

    r = df.reader
    mtype = r.name_to_id[name]
    fmt = r.formats[mtype]
    parts = re.findall(r"(\d*)([a-zA-Z])", fmt.msg_struct.lstrip("<>="))
    offset, i_col, i_time = 3, None, None
    field_offsets = []
    for c, (num, ch) in zip(fmt.columns, parts, strict=True):
        size = struct.calcsize("<" + (num + ch if ch == "s" else ch))
        field_offsets.append((c, offset, ch, size))
        offset += size
    for k, (c, _, _, _) in enumerate(field_offsets):
        if c == col:
            i_col = k
        if c == "TimeUS":
            i_time = k
    assert i_col is not None and i_time is not None
    _, o_t, ch_t, _ = field_offsets[i_time]
    _, o_v, ch_v, _ = field_offsets[i_col]
    mult = fmt.msg_mults[i_col] if i_col < len(fmt.msg_mults) else None
    for off in r.offsets[mtype]:
        off = int(off)
        if off + fmt.len > len(raw):
            continue
        (t_us,) = struct.unpack_from("<" + ch_t, raw, off + o_t)
        if t_us / 1e6 >= t_e:
            continue
        (v,) = struct.unpack_from("<" + ch_v, raw, off + o_v)
        scale = mult if mult is not None else 1.0
        new = fn(v * scale) / scale
        if ch_v in "fd":
            struct.pack_into("<" + ch_v, raw, off + o_v, new)
        else:
            struct.pack_into("<" + ch_v, raw, off + o_v, int(round(new)))
