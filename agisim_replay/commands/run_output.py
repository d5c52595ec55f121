"""Read a run's output back (CSV, NPZ or MCAP) as arrays, for ``info`` and ``plot``.

CSV and NPZ hold the columns of :mod:`agisim_replay.adapters.sinks.columns` (b_I FRD signals,
geodetic truth, joint angles, extras). MCAP is read through its own ROS 2 messages
(mcap-ros2-support's decoder): ``/imu/data`` (measured), ``/imu/truth`` (error-free, at its own
rate), ``/platform/odom`` (map ENU), ``/gimbal/joint_states``; ROS bodies are FLU, so y and z
are negated back to FRD (REP-103; specific force keeps its sign convention).
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import InputError

Array = np.ndarray
FLU_FRD = np.array([1.0, -1.0, -1.0])


@dataclass
class RunData:
    """A run's signals and truth, FRD, SI units; the truth may be on its own instants."""

    path: str
    kind: str  # "csv", "npz" or "mcap"
    t_s: Array  # (N,) interval end times of the measured signals
    f: Array  # (N, 3) m/s², measured specific force of b_I
    w: Array  # (N, 3) rad/s, measured angular rate of b_I
    t_true_s: Array  # (M,) instants of the truth
    true_f: Array  # (M, 3)
    true_w: Array  # (M, 3)
    t_pose_s: Array  # (K,) instants of the platform track
    north_m: Array  # (K,) local north of the platform from its first point
    east_m: Array
    up_m: Array  # height above the first point
    t_gimbal_s: Array | None = None
    gimbal_rad: Array | None = None  # (G, 3) pan, tilt, roll
    gimbal_cmd_rad: Array | None = None
    pointing_error_rad: Array | None = None  # on t_s
    segment: Array | None = None
    columns: dict[str, Array] = field(default_factory=dict)  # CSV/NPZ: every column


def read_table(path: str) -> dict[str, Array]:
    """Every column of a CSV or NPZ output as a float array (NPZ keeps ``t0_ns``/``segment``)."""
    try:
        if path.lower().endswith(".npz"):
            with np.load(path) as z:
                return {k: np.asarray(z[k]) for k in z.files}
        with open(path, newline="") as fh:
            header = next(csv.reader(fh), None)
            if not header:
                raise InputError(f"{path} is empty (no header row)")
            data = np.loadtxt(fh, delimiter=",", ndmin=2)
    except OSError as err:
        raise InputError(f"cannot read {path}: {err.strerror or err}") from err
    except (ValueError, KeyError) as err:
        raise InputError(f"{path} is not a readable output table: {err}") from err
    if data.size and data.shape[1] != len(header):
        raise InputError(f"{path}: {data.shape[1]} values per row but {len(header)} columns")
    data = data.reshape(-1, len(header))
    return {name: data[:, i] for i, name in enumerate(header)}


def _vec(cols: dict[str, Array], prefix: str, suffixes: tuple[str, ...] = ("x", "y", "z")) -> Array | None:
    names = [f"{prefix}{s}" for s in suffixes]
    return np.column_stack([cols[n] for n in names]) if all(n in cols for n in names) else None


def _local_track(lat: Array, lon: Array, h: Array) -> tuple[Array, Array, Array]:
    from ..core import earth

    R_N, R_E = earth.radii(float(lat[0]))
    return (lat - lat[0]) * (R_N + h[0]), (lon - lon[0]) * (R_E + h[0]) * np.cos(lat[0]), h - h[0]


def _from_table(path: str, kind: str) -> RunData:
    cols = read_table(path)
    need = ["t_s", "f_x", "w_x", "true_f_x", "plat_lat_rad"]
    missing = [n for n in need if n not in cols]
    if missing:
        raise InputError(f"{path} is not an agisim-replay output (no column {', '.join(missing)})")
    t = cols["t_s"]
    n, e, u = _local_track(cols["plat_lat_rad"], cols["plat_lon_rad"], cols["plat_h_m"])
    gimbal = _vec(cols, "", ("pan_rad", "tilt_rad", "groll_rad"))
    return RunData(path, kind, t, _vec(cols, "f_"), _vec(cols, "w_"), t, _vec(cols, "true_f_"),
                   _vec(cols, "true_w_"), t, n, e, u, t, gimbal,
                   _vec(cols, "gimbal_cmd_rad_", ("pan", "tilt", "roll")), cols.get("pointing_error_rad"),
                   cols.get("segment"), cols)


def _from_mcap(path: str) -> RunData:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    series: dict[str, list[Any]] = {"/imu/data": [], "/imu/truth": [], "/platform/odom": [],
                                    "/gimbal/joint_states": []}
    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for _, channel, msg, ros in reader.iter_decoded_messages(topics=list(series)):
                series[channel.topic].append((msg.log_time * 1e-9, ros))
    except Exception as err:  # noqa: BLE001 - a broken or foreign file: one line
        raise InputError(f"cannot read {path} as an agisim-replay MCAP: {err}") from err
    if not series["/imu/data"]:
        raise InputError(f"{path} has no /imu/data messages (only the ros2 profile can be plotted)")

    def imu(rows: list[Any]) -> tuple[Array, Array, Array]:
        t = np.array([r[0] for r in rows])
        f = np.array([[m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z] for _, m in rows])
        w = np.array([[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z] for _, m in rows])
        return t, f * FLU_FRD, w * FLU_FRD

    t0 = series["/imu/data"][0][0]
    t, f, w = imu(series["/imu/data"])
    tt, tf, tw = imu(series["/imu/truth"]) if series["/imu/truth"] else (t, f * np.nan, w * np.nan)
    odom = series["/platform/odom"]
    tp = np.array([r[0] for r in odom]) if odom else t[:1]
    pos = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z]
                    for _, m in odom]) if odom else np.zeros((1, 3))
    pos = pos - pos[0]  # map ENU, fixed at the first platform position
    js = series["/gimbal/joint_states"]
    tg = np.array([r[0] for r in js]) - t0 if js else None
    g = np.array([list(m.position)[:3] for _, m in js]) if js else None
    return RunData(path, "mcap", t - t0, f, w, tt - t0, tf, tw, tp - t0, pos[:, 1], pos[:, 0], pos[:, 2], tg, g)


def load_run(path: str) -> RunData:
    """A CSV, NPZ or MCAP output of ``agisim-replay`` as :class:`RunData`."""
    if not os.path.exists(path):
        raise InputError(f"{path} not found")
    low = path.lower()
    if low.endswith(".csv"):
        return _from_table(path, "csv")
    if low.endswith(".npz"):
        return _from_table(path, "npz")
    if low.endswith(".mcap"):
        return _from_mcap(path)
    raise InputError(f"{path}: can read .csv, .npz or .mcap outputs")
