"""Fly ``jsbsim:c310-paper`` and write ``samples/c310_paper.tlog`` (MAVLink 2 telemetry log).

    python samples/make_c310_tlog.py [OUT.tlog]

Each 0.1 s (10 Hz) the vehicle (system 1, component 1) sends one telemetry burst:
``ATTITUDE``, ``GPS_RAW_INT``, ``GLOBAL_POSITION_INT`` and ``MOUNT_STATUS``, plus a
``HEARTBEAT`` every second. Every packet is preceded by its tlog timestamp (8-byte big-endian
µs since the Unix epoch). The file is deterministic: a fixed epoch (2024-01-01 00:00:00 UTC,
vehicle booted 120 s earlier), fixed reception offsets inside a burst, no wall clock, no
random numbers.

Contents (what the tlog source reads back):

* position/velocity: from the JSBSim flight (centre of gravity), lat/lon 1e-7 deg, NED
  velocity cm/s. JSBSim's "sea level" is the WGS84 ellipsoid (it has no geoid), so ``alt``
  (AMSL) and ``alt_ellipsoid`` are the same ellipsoidal height, in mm.
* attitude: Groves/MAVLink roll, pitch, yaw of the body (FRD) and its rates (rad/s).
* ``MOUNT_STATUS``: the gimbal of the paper's Table 3 (pan, tilt, roll sinusoids, t from the
  start of the flight), written as ArduPilot reports a mount: pointing_b/a/c = roll, pitch,
  yaw in cdeg, roll and pitch relative to the horizon, yaw relative to the nose. The angles are
  those of the instant the tlog source assigns to the message (the burst's boot-clock time
  plus the reception delay since the burst's last boot-stamped message).
"""

from __future__ import annotations

import math
import os
import struct
import sys
from pathlib import Path

import numpy as np

EPOCH_US = 1_704_067_200_000_000  # 2024-01-01T00:00:00Z
BOOT_S = 120.0  # the autopilot booted this long before the flight starts
RATE_HZ = 10.0
IMU_RATE_HZ = 50.0  # SCALED_IMU, as ArduPilot streams it with SR_RAW_SENS = 50
IMU_DELAY_US = 200  # a SCALED_IMU arrives this long after its sample instant
G_MSS = 9.80665  # ArduPilot's GRAVITY_MSS: SCALED_IMU's mg
# reception delays inside a burst (µs after the burst's boot-clock instant), in send order
DELAY_US = {"ATTITUDE": 400, "GPS_RAW_INT": 700, "GLOBAL_POSITION_INT": 1000,
            "MOUNT_STATUS": 1200, "HEARTBEAT": 1500}
OUT = Path(__file__).resolve().parent / "c310_paper.tlog"


def _cdeg360(rad: float) -> int:
    return int(round(math.degrees(rad) * 100)) % 36000


def fly(rate_hz: float = RATE_HZ) -> dict[str, np.ndarray]:
    """Fly c310-paper; sample the continuous trajectory at ``rate_hz`` (t = 0, 1/rate, ...).

    Returns t_s, lat/lon/h (rad, rad, m ellipsoidal), v_n (m/s NED), rpy (rad), omega_b
    (rad/s, w.r.t. the earth), gimbal (pan, tilt, roll rad) and the mount's
    (roll, pitch, yaw-relative-to-nose) in rad.
    """
    from agisim_replay.adapters.sources.jsbsim_live import JsbsimSource

    from agisim_replay.core import earth
    from agisim_replay.core.gimbal_profiles import SineProfile
    from agisim_replay.core.rotation import dcm_to_euler, euler_to_dcm, rot_axis

    src = JsbsimSource("jsbsim:c310-paper?sensors=1", {"imu_rate_hz": 200.0})
    states = []
    n_burst = 0
    for seg in src.segments():
        for piece in seg.pieces:
            k_end = int(math.floor(piece.t_end_s * rate_hz + 1e-9))
            ks = np.arange(n_burst, k_end + 1)
            if len(ks):
                states.append(piece.state(ks / rate_hz))
                n_burst = k_end + 1
    t_j, f_j, w_j = src.flight.sensor_truth()  # JSBSim's own CG accelerometer and gyro, per FDM step
    src.close()
    # the autopilot's IMU as SCALED_IMU streams it: the FDM steps at IMU_RATE_HZ
    every = int(round(src.flight.fdm_rate_hz / IMU_RATE_HZ))
    imu = slice(0, None, every)
    t = np.concatenate([s.t_s for s in states])
    r = np.concatenate([s.r_e for s in states])
    v = np.concatenate([s.v_e for s in states])
    C = np.concatenate([s.C_b_e for s in states])
    w = np.concatenate([s.omega_eb_b for s in states])
    lat, lon, h = earth.ecef_to_geodetic(r)
    C_n_e = earth.C_n_e(lat, lon)
    v_n = np.einsum("nji,nj->ni", C_n_e, v)
    C_b_n = np.swapaxes(C_n_e, -1, -2) @ C
    rpy = np.asarray(dcm_to_euler(C_b_n))
    # the mount's angles at the instant the tlog source gives MOUNT_STATUS (see docstring)
    # (GLOBAL_POSITION_INT is the burst's last boot-stamped message before MOUNT_STATUS)
    dt_mount = (DELAY_US["MOUNT_STATUS"] - DELAY_US["GLOBAL_POSITION_INT"]) * 1e-6
    profile = SineProfile("", {})
    tm = t + dt_mount
    gimbal = profile.angles(tm, None, None).theta_rad  # type: ignore[arg-type]
    # platform attitude at tm (first order from the body rate over 0.2 ms: < 2e-5 deg)
    C_bc_n = C_b_n @ (np.eye(3) + dt_mount * _skew(w))
    C_bI_bc = np.asarray(euler_to_dcm(gimbal[:, ::-1]))  # Rz(pan) Ry(tilt) Rx(roll)
    C_m_n = C_bc_n @ C_bI_bc
    psi = np.arctan2(C_bc_n[:, 1, 0], C_bc_n[:, 0, 0])
    C_m_h = np.asarray(rot_axis(2, -psi)) @ C_m_n
    mount = np.asarray(dcm_to_euler(C_m_h))
    return {"t_s": t, "lat": lat, "lon": lon, "h": h, "v_n": v_n, "rpy": rpy, "omega_b": w,
            "gimbal": gimbal, "mount_rpy": mount, "events": src.describe()["events"],
            "imu_t_s": t_j[imu], "imu_f_b": f_j[imu], "imu_w_b": w_j[imu]}


def _skew(w: np.ndarray) -> np.ndarray:
    z = np.zeros(len(w))
    return np.stack([np.stack([z, -w[:, 2], w[:, 1]], -1), np.stack([w[:, 2], z, -w[:, 0]], -1),
                     np.stack([-w[:, 1], w[:, 0], z], -1)], -2)


def build_tlog(flight: dict[str, np.ndarray] | None = None) -> bytes:
    """The whole .tlog as bytes (deterministic)."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    f = fly() if flight is None else flight
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = bytearray()
    home_h = float(f["h"][0])

    burst: list[tuple[int, object]] = []  # one burst's (reception µs, message), sent in time order

    def put(t_us: int, msg: object) -> None:
        burst.append((t_us, msg))

    def send_burst() -> None:
        for t_us, msg in sorted(burst, key=lambda m: m[0]):  # packed in send order: seq follows time
            out.extend(struct.pack(">Q", t_us))
            out.extend(msg.pack(mav))  # type: ignore[attr-defined]
        burst.clear()

    imu_t = f["imu_t_s"]
    j = 0  # next SCALED_IMU sample
    for i, t in enumerate(f["t_s"]):
        t_us = EPOCH_US + int(round(t * 1e6))
        # the autopilot's IMU samples up to the end of this burst, in time order with it
        t_next = f["t_s"][i + 1] if i + 1 < len(f["t_s"]) else math.inf
        while j < len(imu_t) and imu_t[j] < t_next - 1e-9:
            ti = float(imu_t[j])
            acc = [int(round(x * 1000.0 / G_MSS)) for x in f["imu_f_b"][j]]
            gyr = [int(round(x * 1000.0)) for x in f["imu_w_b"][j]]
            put(EPOCH_US + int(round(ti * 1e6)) + IMU_DELAY_US,
                mav.scaled_imu_encode(int(round((BOOT_S + ti) * 1000)), *acc, *gyr, 0, 0, 0))
            j += 1
        boot_ms = int(round((BOOT_S + t) * 1000))
        roll, pitch, yaw = (float(x) for x in f["rpy"][i])
        p, q, r = (float(x) for x in f["omega_b"][i])
        lat_e7 = int(round(math.degrees(f["lat"][i]) * 1e7))
        lon_e7 = int(round(math.degrees(f["lon"][i]) * 1e7))
        alt_mm = int(round(f["h"][i] * 1000))
        vn, ve, vd = (float(x) for x in f["v_n"][i])
        gs = math.hypot(vn, ve)
        put(t_us + DELAY_US["ATTITUDE"],
            mav.attitude_encode(boot_ms, roll, pitch, yaw, p, q, r))
        put(t_us + DELAY_US["GPS_RAW_INT"],
            mav.gps_raw_int_encode(
                int(round((BOOT_S + t) * 1e6)), 3, lat_e7, lon_e7, alt_mm, 80, 120,
                int(round(gs * 100)), _cdeg360(math.atan2(ve, vn)) if gs > 0.5 else 65535, 12,
                alt_ellipsoid=alt_mm, h_acc=500, v_acc=800, vel_acc=100))
        put(t_us + DELAY_US["GLOBAL_POSITION_INT"],
            mav.global_position_int_encode(
                boot_ms, lat_e7, lon_e7, alt_mm, int(round((f["h"][i] - home_h) * 1000)),
                int(round(vn * 100)), int(round(ve * 100)), int(round(vd * 100)),
                _cdeg360(yaw)))
        mr, mp, my = (float(x) for x in f["mount_rpy"][i])
        put(t_us + DELAY_US["MOUNT_STATUS"],
            mav.mount_status_encode(0, 0, int(round(math.degrees(mp) * 100)),
                                    int(round(math.degrees(mr) * 100)),
                                    int(round(math.degrees(my) * 100)),
                                    mavlink.MAV_MOUNT_MODE_MAVLINK_TARGETING))
        if i % int(RATE_HZ) == 0:
            put(t_us + DELAY_US["HEARTBEAT"],
                mav.heartbeat_encode(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                     mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                                     | mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 10,
                                     mavlink.MAV_STATE_ACTIVE))
        send_burst()
    return bytes(out)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    target = Path(args[0]) if args else OUT
    data = build_tlog()
    tmp = target.with_name(target.name + ".partial")
    tmp.write_bytes(data)
    os.replace(tmp, target)
    print(f"wrote {target} ({len(data)} bytes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
