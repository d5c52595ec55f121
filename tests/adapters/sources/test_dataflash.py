"""DataFlash .bin source: units and scaling from logs this test writes byte by byte.

The writer below encodes messages the way ArduPilot's logger does (0xA3 0x95 id, then the
fields packed per the FMT format string, e.g. ``c`` = int16 centi-units, ``L`` = int32 1e-7
deg); the source must return SI values that equal both the physical values the test chose and
pymavlink ``DFReader``'s own decoding of the same file.
"""

from __future__ import annotations

import logging
import math
import struct
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pymavlink")

from agisim_replay.adapters.sources._logcommon import RecordedImu  # noqa: E402
from agisim_replay.adapters.sources.dataflash import DataflashSource  # noqa: E402

from agisim_replay.core.rotation import dcm_to_euler, euler_to_dcm  # noqa: E402
from agisim_replay.errors import AgisimError, InputError, SourceError, UsageError  # noqa: E402

# DataFlash format char -> (struct char, scale applied by the writer to the SI value)
_DF = {"Q": ("Q", 1), "q": ("q", 1), "B": ("B", 1), "b": ("b", 1), "h": ("h", 1), "H": ("H", 1),
       "i": ("i", 1), "I": ("I", 1), "f": ("f", 1), "d": ("d", 1), "c": ("h", 100), "C": ("H", 100),
       "e": ("i", 100), "E": ("I", 100), "L": ("i", 1e7), "n": ("4s", 1), "N": ("16s", 1),
       "Z": ("64s", 1), "M": ("b", 1)}

#: name -> (id, format, columns) as ArduPlane/Copter 4.x log them
FORMATS = {
    "PARM": (64, "QNf", "TimeUS,Name,Value"),
    "ATT": (65, "QccccCCCC", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw"),
    "NKF1": (66, "QccCfffffffccc", "TimeUS,Roll,Pitch,Yaw,VN,VE,VD,dPD,PN,PE,PD,GX,GY,GZ"),
    "XKF1": (67, "QBccCfffffffccce", "TimeUS,C,Roll,Pitch,Yaw,VN,VE,VD,dPD,PN,PE,PD,GX,GY,GZ,OH"),
    "POS": (68, "QLLfff", "TimeUS,Lat,Lng,Alt,RelHomeAlt,RelOriginAlt"),
    "IMU": (69, "QBffffffIIfBBHH", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz"),
    "GPS": (70, "QBBIHBcLLeffffB", "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U"),
    "SIM": (71, "QccCfLLffff", "TimeUS,Roll,Pitch,Yaw,Alt,Lat,Lng,Q1,Q2,Q3,Q4"),
    "SIM2": (72, "Qdddffff", "TimeUS,PN,PE,PD,VN,VE,VD,As"),
    "MNT": (73, "QBffffffff", "TimeUS,I,DesRoll,Roll,DesPitch,Pitch,DesYawB,YawB,DesYawE,YawE"),
    "AHR2": (74, "QccCfLLffff", "TimeUS,Roll,Pitch,Yaw,Alt,Lat,Lng,Q1,Q2,Q3,Q4"),
    "ORGN": (75, "QBLLe", "TimeUS,Type,Lat,Lng,Alt"),
    "NKQ1": (76, "Qffff", "TimeUS,Q1,Q2,Q3,Q4"),
}


def _struct(fmt: str) -> str:
    return "<" + "".join(_DF[c][0] for c in fmt)


def fmt_message(name: str) -> bytes:
    mid, fmt, cols = FORMATS[name]
    length = 3 + struct.calcsize(_struct(fmt))
    return b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", mid, length, name.encode(), fmt.encode(), cols.encode())


def data_message(name: str, **values: float | int | str) -> bytes:
    """One message from SI/physical values (deg, m, m/s, µs): the writer applies the scaling."""
    mid, fmt, cols = FORMATS[name]
    out = []
    for col, ch in zip(cols.split(","), fmt, strict=True):
        v = values.get(col, 0)
        sc, scale = _DF[ch]
        if sc.endswith("s"):
            out.append(str(v).encode())
        elif sc in "fd":
            out.append(float(v))
        else:
            out.append(int(round(float(v) * scale)))
    return b"\xa3\x95" + bytes([mid]) + struct.pack(_struct(fmt), *out)


class DfLog:
    """Builds a DataFlash log in memory (FMT first, then messages in time order)."""

    def __init__(self, names: list[str]) -> None:
        self.parts = [fmt_message("PARM")] + [fmt_message(n) for n in names if n != "PARM"]
        self.rows: list[tuple[int, int, bytes]] = []

    def add(self, name: str, time_us: int, **values: float | int | str) -> None:
        self.rows.append((int(time_us), len(self.rows), data_message(name, TimeUS=time_us, **values)))

    def param(self, name: str, value: float) -> None:
        self.add("PARM", 1000, Name=name, Value=value)

    def bytes(self) -> bytes:
        return b"".join(self.parts) + b"".join(r[2] for r in sorted(self.rows))

    def write(self, path: Path) -> Path:
        path.write_bytes(self.bytes())
        return path


LAT0, LON0, ALT0 = 47.3977419, 8.5455938, 488.25


def motion(t: np.ndarray) -> dict[str, np.ndarray]:
    """Still on the ground, then between t = 8 and 24 s rocking on all axes while it climbs
    5.1 m and comes back down, then still again (deg, m, m/s)."""
    s = np.clip((t - 8.0) / 16.0, 0.0, 1.0)
    env = np.sin(np.pi * s) ** 2
    roll = 10.0 * env * np.sin(2 * np.pi * 0.4 * t)
    pitch = 5.0 + 4.0 * env * np.sin(2 * np.pi * 0.25 * t)
    yaw = 30.0 + 20.0 * env * np.sin(2 * np.pi * 0.3 * t)
    # smooth up-and-down (zero acceleration at both ends): up = 16 sin⁴(pi s) / pi, peak 5.1 m
    vd = -4.0 * np.sin(np.pi * s) ** 3 * np.cos(np.pi * s)
    up = 16.0 * np.sin(np.pi * s) ** 4 / np.pi
    return {"roll": roll, "pitch": pitch, "yaw": yaw, "vd": vd, "alt": ALT0 + up}


def rocking_log(path: Path, *, rate_hz: float = 10.0, imu_hz: float = 50.0, duration_s: float = 30.0,
                trim: tuple[float, float] = (0.0, 0.0), gyro_bias=(0.0, 0.0, 0.0),
                accel_bias=(0.0, 0.0, 0.0), extra: list[str] | None = None, boot_s: float = 100.0) -> Path:
    """A log of :func:`motion` with ATT/NKF1/POS/GPS at ``rate_hz`` and an ideal IMU.

    The IMU records the analytic rates and the specific force of the motion in the IMU board
    frame (vehicle frame rotated by the trim), low-passed like ArduPilot's INS (2-pole 20 Hz
    at 1 kHz), plus the given biases.
    """
    from agisim_replay.core import earth

    names = ["ATT", "NKF1", "POS", "IMU", "GPS"] + (extra or [])
    log = DfLog(names)
    log.param("AHRS_TRIM_X", trim[0])
    log.param("AHRS_TRIM_Y", trim[1])
    log.param("INS_GYRO_FILTER", 20.0)
    log.param("INS_ACCEL_FILTER", 20.0)
    t = boot_s + np.arange(0.0, duration_s, 1.0 / rate_hz)
    m = motion(t - boot_s)
    for k, tk in enumerate(t):
        us = int(round(tk * 1e6))
        log.add("ATT", us, Roll=m["roll"][k], Pitch=m["pitch"][k], Yaw=m["yaw"][k] % 360)
        log.add("NKF1", us + 1500, Roll=m["roll"][k], Pitch=m["pitch"][k], Yaw=m["yaw"][k] % 360,
                VN=0.0, VE=0.0, VD=m["vd"][k], PD=-(m["alt"][k] - ALT0))
        log.add("POS", us + 3000, Lat=LAT0, Lng=LON0, Alt=m["alt"][k], RelHomeAlt=m["alt"][k] - ALT0)
        if k % 2 == 0:  # 5 Hz GPS; GPS week 2300 + ms
            log.add("GPS", us + 500, Status=3, GMS=int(tk * 1000) + 123_000_000, GWk=2300, NSats=12,
                    Lat=LAT0, Lng=LON0, Alt=m["alt"][k])
    ti = boot_s + np.arange(0.2, duration_s - 0.2, 1.0 / imu_hz)
    # like ArduPilot: 1 kHz sensor samples through the 2-pole 20 Hz INS filter, logged at imu_hz
    from scipy.signal import butter, lfilter, lfilter_zi

    tk = np.arange(0.0, duration_s, 1e-3)
    gk, ak = ideal_imu(tk, trim)
    b, a = butter(2, 20.0 / 500.0)
    zi = lfilter_zi(b, a)
    gk = np.column_stack([lfilter(b, a, gk[:, j], zi=zi * gk[0, j])[0] for j in range(3)])
    ak = np.column_stack([lfilter(b, a, ak[:, j], zi=zi * ak[0, j])[0] for j in range(3)])
    gyr = np.column_stack([np.interp(ti - boot_s, tk, gk[:, j]) for j in range(3)])
    acc = np.column_stack([np.interp(ti - boot_s, tk, ak[:, j]) for j in range(3)])
    gyr = gyr + np.asarray(gyro_bias)
    acc = acc + np.asarray(accel_bias)
    for k, tk in enumerate(ti):
        log.add("IMU", int(round(tk * 1e6)), I=0, GyrX=gyr[k, 0], GyrY=gyr[k, 1], GyrZ=gyr[k, 2],
                AccX=acc[k, 0], AccY=acc[k, 1], AccZ=acc[k, 2])
    del earth
    return log.write(path)


def ideal_imu(t: np.ndarray, trim: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Analytic angular rate (rad/s) and specific force (m/s²) of :func:`motion` in IMU axes."""
    from agisim_replay.core import earth

    h = 1e-4
    m0, mp, mm = motion(t), motion(t + h), motion(t - h)
    rpy = np.radians(np.column_stack([m0["roll"], m0["pitch"], m0["yaw"]]))
    C = euler_to_dcm(rpy)
    Cp = euler_to_dcm(np.radians(np.column_stack([mp["roll"], mp["pitch"], mp["yaw"]])))
    Cm = euler_to_dcm(np.radians(np.column_stack([mm["roll"], mm["pitch"], mm["yaw"]])))
    dC = (Cp - Cm) / (2 * h)
    W = np.swapaxes(C, 1, 2) @ dC  # [omega_nb_b x]
    w_nb = np.column_stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]])
    lat, lon = np.radians(LAT0), np.radians(LON0)
    w_ie_n = earth.OMEGA_IE * np.array([np.cos(lat), 0.0, -np.sin(lat)])
    w = w_nb + np.einsum("nji,j->ni", C, w_ie_n)
    a_d = (mp["vd"] - mm["vd"]) / (2 * h)
    r_e = earth.geodetic_to_ecef(np.full(len(t), lat), np.full(len(t), lon), m0["alt"])
    g_e = earth.gravity_ecef(r_e)
    Cne = earth.C_n_e(np.full(len(t), lat), np.full(len(t), lon))
    g_n = np.einsum("nji,nj->ni", Cne, g_e)
    a_n = np.column_stack([np.zeros(len(t)), np.zeros(len(t)), a_d])
    f = np.einsum("nji,nj->ni", C, a_n - g_n)
    M = euler_to_dcm(np.array([trim[0], trim[1], 0.0]))
    # IMU board = vehicle rotated by the trim: C_imu_n = C_veh_n M, so v_imu = M^T v_veh
    return w @ M, f @ M


# ---------------------------------------------------------------- tests
def test_units_and_scaling_match_the_written_values_and_dfreader(tmp_path: Path) -> None:
    path = tmp_path / "units.bin"
    log = DfLog(["ATT", "NKF1", "POS", "IMU", "GPS"])
    vals = []
    for k in range(20):
        us = 5_000_000 + k * 100_000
        roll, pitch, yaw = -12.34 + k, 5.67, (350.0 + 3 * k) % 360
        vn, ve, vd = 1.25 + k, -0.5, 0.125
        lat, lon, alt = -35.3632621 + 1e-6 * k, 149.1652374, 584.07 + k
        vals.append((roll, pitch, yaw, vn, ve, vd, lat, lon, alt))
        log.add("ATT", us, Roll=roll, Pitch=pitch, Yaw=yaw)
        log.add("NKF1", us, Roll=roll, Pitch=pitch, Yaw=yaw, VN=vn, VE=ve, VD=vd)
        log.add("POS", us, Lat=lat, Lng=lon, Alt=alt)
        log.add("IMU", us, I=0, GyrX=0.01 * k, GyrY=-0.02, GyrZ=0.5, AccX=0.1, AccY=-0.2, AccZ=-9.81)
    log.write(path)
    src = DataflashSource(str(path), {})
    v = np.array(vals)
    nav = src.nav
    t_exp = 5.0 + 0.1 * np.arange(20)
    np.testing.assert_allclose(nav.att.t_s, t_exp, atol=1e-9)  # TimeUS -> s
    rpy = np.degrees(dcm_to_euler(nav.att.values))
    # centidegree ('c'/'C') resolution: 0.005 deg rounding
    np.testing.assert_allclose(rpy[:, 0], v[:, 0], atol=0.006)
    np.testing.assert_allclose(rpy[:, 1], v[:, 1], atol=0.006)
    np.testing.assert_allclose(np.degrees(np.unwrap(np.radians(rpy[:, 2]))) % 360, v[:, 2], atol=0.006)
    np.testing.assert_allclose(nav.vel.values, v[:, 3:6], rtol=1e-6)  # float32 m/s
    # 'L' is 1e-7 deg: 5e-8 deg rounding
    np.testing.assert_allclose(np.degrees(nav.pos.values[:, 0]), v[:, 6], atol=6e-8)
    np.testing.assert_allclose(np.degrees(nav.pos.values[:, 1]), v[:, 7], atol=6e-8)
    np.testing.assert_allclose(nav.pos.values[:, 2], v[:, 8], atol=1e-4)  # float32 m
    imu = src.recorded_imus()[0]
    assert isinstance(imu, RecordedImu) and imu.name == "IMU[0]"
    np.testing.assert_allclose(imu.gyro[:, 0], 0.01 * np.arange(20), atol=1e-7)
    np.testing.assert_allclose(imu.accel[0], [0.1, -0.2, -9.81], rtol=1e-6)
    # the bulk reader equals DFReader's own per-message decoding
    r = src.df.reader
    r.rewind()
    msgs = []
    while (msg := r.recv_match(type="POS")) is not None:
        msgs.append((msg.TimeUS, msg.Lat, msg.Lng, msg.Alt))
    tab = src.df.table("POS")
    np.testing.assert_array_equal(np.array(msgs), np.column_stack([tab["TimeUS"], tab["Lat"], tab["Lng"], tab["Alt"]]))
    d = src.describe()
    assert d["name"] == str(path) and len(d["sha256"]) == 64
    src.close()


def test_ahrs_trim_rotates_the_vehicle_attitude_into_the_imu_frame(tmp_path: Path) -> None:
    trim = (0.0586, -0.0133)  # rad, as on the shared hover log
    path = rocking_log(tmp_path / "trim.bin", trim=trim)
    src = DataflashSource(str(path), {})
    t = src.nav.att.t_s
    m = motion(t - 100.0)
    C_att = euler_to_dcm(np.radians(np.column_stack([m["roll"], m["pitch"], m["yaw"]])))
    M = euler_to_dcm(np.array([trim[0], trim[1], 0.0]))
    # C_imu = C_att M (DESIGN §4); centidegree logging limits the match to ~1e-4 rad
    np.testing.assert_allclose(src.nav.att.values, C_att @ M, atol=2e-4)
    # the EKF quaternion path takes no trim: with attitude=ekf and no NKQ the error is clear
    with pytest.raises(SourceError, match="NKQ"):
        DataflashSource(str(path), {"attitude": "ekf"})
    src.close()


def test_gps_time_gives_the_utc_epoch_of_boot(tmp_path: Path) -> None:
    path = rocking_log(tmp_path / "epoch.bin", duration_s=5.0)
    src = DataflashSource(str(path), {})
    # GPS week 2300, GMS = 1000 * boot_s + 123e6 ms -> boot = GPS epoch + week + 123000 s - 18 leap s
    expected = (315964800 + 2300 * 604800 + 123_000 - 18) * 10**9
    # GMS is truncated to whole ms and the message logged 0.5 ms later: within 2 ms
    assert abs(src.t0_ns - expected) < 2_000_000
    seg = next(iter(src.segments()))
    assert seg.t0_ns == src.t0_ns
    src.close()


def test_ekf_core_selection_and_sim_truth(tmp_path: Path) -> None:
    log = DfLog(["ATT", "XKF1", "POS", "SIM", "SIM2"])
    for k in range(30):
        us = 1_000_000 + 100_000 * k
        log.add("ATT", us, Roll=1.0, Pitch=2.0, Yaw=3.0)
        for c, vn in ((0, 1.0), (1, 7.0)):
            log.add("XKF1", us, C=c, VN=vn, VE=0.0, VD=0.0)
        log.add("POS", us, Lat=LAT0, Lng=LON0, Alt=ALT0)
        log.add("SIM", us, Roll=-4.0, Pitch=5.0, Yaw=60.0, Alt=ALT0 + 1, Lat=LAT0, Lng=LON0,
                Q1=math.cos(math.radians(30)), Q2=0.0, Q3=0.0, Q4=math.sin(math.radians(30)))
        log.add("SIM2", us, VN=-3.0, VE=0.5, VD=0.25)
    path = log.write(tmp_path / "cores.bin")
    assert np.allclose(DataflashSource(str(path), {}).nav.vel.values[:, 0], 1.0)  # first core
    assert np.allclose(DataflashSource(str(path), {"ekf_core": 1}).nav.vel.values[:, 0], 7.0)
    with pytest.raises(UsageError, match="C=2"):
        DataflashSource(str(path), {"ekf_core": 2})
    sim = DataflashSource(str(path), {"truth": "sim"})
    np.testing.assert_allclose(sim.nav.vel.values[0], [-3.0, 0.5, 0.25], rtol=1e-6)
    # SIM Q1..Q4 (yaw 60 deg quaternion) wins over its Euler fields
    np.testing.assert_allclose(np.degrees(dcm_to_euler(sim.nav.att.values[0])), [0.0, 0.0, 60.0], atol=1e-4)
    assert sim.nav.pos.values[0, 2] == pytest.approx(ALT0 + 1, abs=1e-3)


def test_mount_angles_become_joint_angles(tmp_path: Path) -> None:
    log = DfLog(["ATT", "NKF1", "POS", "MNT"])
    for k in range(30):
        us = 1_000_000 + 100_000 * k
        log.add("ATT", us, Roll=10.0, Pitch=0.0, Yaw=90.0)
        log.add("NKF1", us)
        log.add("POS", us, Lat=LAT0, Lng=LON0, Alt=ALT0)
        # earth-frame mount attitude: level roll, 30 deg down, pointing north (yaw 0)
        log.add("MNT", us, I=0, Roll=0.0, Pitch=-30.0, YawB=-90.0, YawE=0.0)
    path = log.write(tmp_path / "mnt.bin")
    src = DataflashSource(str(path), {})
    ang = src.nav.gimbal.values
    C_bc_n = euler_to_dcm(np.radians([10.0, 0.0, 90.0]))
    C_bI_bc = euler_to_dcm(ang[0][::-1])  # (roll, tilt, pan) -> Rz(pan) Ry(tilt) Rx(roll)
    np.testing.assert_allclose(C_bc_n @ C_bI_bc, euler_to_dcm(np.radians([0.0, -30.0, 0.0])), atol=1e-6)


def test_replay_gives_gravity_at_rest_and_the_motion(tmp_path: Path) -> None:
    from agisim_replay.pipeline import simulate

    path = rocking_log(tmp_path / "rock.bin", duration_s=30.0)
    ch = simulate(DataflashSource(str(path), {}), gimbal="off", imu="none", imu_rate_hz=50.0,
                  geometry={"l_gPgT_gP": [0, 0, 0], "l_gTgR_gT": [0, 0, 0]})
    w, f = ideal_imu(ch.t_s - 0.01 - 100.0)
    inner = (ch.t_s > 101.0) & (ch.t_s < 129.0)
    # 10 Hz attitude in 0.01 deg steps (1.7e-4 rad) through a spline: rates of up to 0.5 rad/s
    # come back to a few 1e-3 rad/s (measured 7e-4)
    assert np.sqrt(np.mean((ch.true.omega_ibI_bI[inner] - w[inner]) ** 2)) < 5e-3
    # the quantised attitude tilts g by up to 1.7e-4 rad (1.7e-3 m/s²); velocity at 10 Hz
    # carries the smooth 0.33 m/s² climb: measured 3e-4 m/s²
    assert np.sqrt(np.mean((ch.true.f_ibI_bI[inner] - f[inner]) ** 2)) < 5e-3


def test_segments_split_at_gaps_and_strict_refuses(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    log = DfLog(["ATT", "NKF1", "POS"])
    for t in list(np.arange(1.0, 5.0, 0.1)) + list(np.arange(8.0, 12.0, 0.1)):
        us = int(round(t * 1e6))
        log.add("ATT", us)
        log.add("NKF1", us)
        log.add("POS", us, Lat=LAT0, Lng=LON0, Alt=ALT0)
    path = log.write(tmp_path / "gap.bin")
    with caplog.at_level(logging.WARNING, logger="agisim_replay"):
        segs = list(DataflashSource(str(path), {}).segments())
    assert len(segs) == 2
    assert any("new segment" in r.message and "from t=4.9" in r.message for r in caplog.records)
    pieces = [next(iter(s.pieces)) for s in segs]
    assert pieces[0].t_end_s == pytest.approx(4.9) and pieces[1].t_start_s == pytest.approx(8.0)
    with pytest.raises(InputError, match="strict"):
        list(DataflashSource(str(path), {"strict": True}).segments())
    assert len(list(DataflashSource(str(path), {"max_gap_s": 5.0}).segments())) == 1


@pytest.mark.parametrize("content", [b"", bytes(np.random.default_rng(1).integers(0, 256, 20000, dtype=np.uint8)),
                                     b"\xfe\x09\x00\x01\x01\x00" * 400, b"PK\x03\x04 not a log" * 50])
def test_bad_files_give_one_clear_error(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "bad.bin"
    path.write_bytes(content)
    with pytest.raises((SourceError, InputError)) as err:
        DataflashSource(str(path), {})
    assert "\n" not in str(err.value) and str(path) in str(err.value)


def test_missing_position_or_attitude(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    for names, missing in ((["NKF1", "POS"], "attitude"), (["ATT", "POS"], "velocity")):
        log = DfLog(names)
        for k in range(10):
            for n in names:
                log.add(n, 1_000_000 + 100_000 * k, Lat=LAT0, Lng=LON0)
        path = log.write(tmp_path / f"no_{missing}.bin")
        with pytest.raises(SourceError, match=missing):
            DataflashSource(str(path), {})
    # no global position (no POS, no ORGN): the EKF's local PN/PE/PD from --origin; without it,
    # from 0 N 0 E with a warning that names --origin, and an error with strict
    log = DfLog(["ATT", "NKF1"])
    for k in range(10):
        for n in ("ATT", "NKF1"):
            log.add(n, 1_000_000 + 100_000 * k, PN=0.5 * k)
    path = log.write(tmp_path / "local_only.bin")
    src = DataflashSource(str(path), {"origin": f"{LAT0},{LON0},{ALT0}"})
    lat, lon, h = src.nav.pos.values[0]
    assert np.degrees([lat, lon]) == pytest.approx([LAT0, LON0], abs=1e-9) and h == pytest.approx(ALT0)
    assert src.nav.pos.values[-1, 0] > lat  # 4.5 m north
    assert any("origin" in n for n in src.nav.notes)
    with caplog.at_level("WARNING", logger="agisim_replay"):
        src = DataflashSource(str(path), {})
    assert np.degrees(src.nav.pos.values[0, :2]) == pytest.approx([0.0, 0.0], abs=1e-12)
    assert any("--origin" in r.message for r in caplog.records)
    with pytest.raises(InputError, match="origin"):
        DataflashSource(str(path), {"strict": True})


def test_cut_log_replays_what_it_has(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = rocking_log(tmp_path / "full.bin", duration_s=20.0)
    data = path.read_bytes()
    cut = tmp_path / "cut.bin"
    cut.write_bytes(data[: int(len(data) * 0.6) + 7])  # mid-message
    with caplog.at_level(logging.WARNING, logger="agisim_replay"):
        src = DataflashSource(str(cut), {})
    assert any("cut" in r.message for r in caplog.records)
    assert 100.0 + 5.0 < src.nav.att.t_s[-1] < 100.0 + 19.0
    assert len(list(src.segments())) == 1
    tiny = tmp_path / "tiny.bin"
    tiny.write_bytes(data[:400])
    with pytest.raises(AgisimError) as err:
        DataflashSource(str(tiny), {})
    assert "\n" not in str(err.value)


def test_option_values_are_validated(tmp_path: Path) -> None:
    path = rocking_log(tmp_path / "o.bin", duration_s=3.0)
    for bad in ({"truth": "gps"}, {"max_gap_s": -1}, {"strict": "maybe"}, {"smoothing": "fast"},
                {"ekf_core": "x"}, {"attitude": "dcm"}):
        with pytest.raises(UsageError):
            DataflashSource(str(path), bad)
    # keys meant for other sources are ignored
    DataflashSource(str(path), {"jsbsim_root": "/x", "imu_rate_hz": 100.0}).close()


@pytest.mark.parametrize("suffix", [".bin", ".tlog", ".ulg"])
@pytest.mark.parametrize("kind", ["empty", "random", "other"])
def test_cli_bad_log_exits_1_with_one_line_and_no_output(tmp_path: Path, suffix: str, kind: str,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    from agisim_replay.cli import main

    path = tmp_path / f"bad{suffix}"
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "random":
        path.write_bytes(bytes(np.random.default_rng(7).integers(0, 256, 50_000, dtype=np.uint8)))
    else:  # a log of another kind under this suffix
        other = rocking_log(tmp_path / "real.bin", duration_s=3.0).read_bytes()
        path.write_bytes(other if suffix != ".bin" else b"\x89PNG\r\n\x1a\n" + bytes(3000))
    out = tmp_path / "out.csv"
    assert main([str(path), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("agisim-replay: error:"), err
    assert not out.exists() and not list(tmp_path.glob("out.csv*"))


def test_ahr2_attitude_and_ekf_position_from_orgn(tmp_path: Path) -> None:
    log = DfLog(["NKF1", "AHR2", "ORGN"])
    log.add("ORGN", 900_000, Type=0, Lat=LAT0, Lng=LON0, Alt=ALT0)
    for k in range(20):
        us = 1_000_000 + 100_000 * k
        log.add("NKF1", us, VN=1.0, PN=0.1 * k, PE=-2.0, PD=-3.0)
        log.add("AHR2", us, Roll=-7.5, Pitch=3.25, Yaw=181.0, Alt=ALT0 + 3.0, Lat=LAT0, Lng=LON0)
    path = log.write(tmp_path / "ahr2.bin")
    src = DataflashSource(str(path), {"attitude": "ahr2"})
    np.testing.assert_allclose(np.degrees(dcm_to_euler(src.nav.att.values[0])), [-7.5, 3.25, -179.0], atol=0.006)
    # no POS: the EKF's PN/PE/PD from the ORGN origin ('e' altitude: cm)
    from agisim_replay.core import earth

    r0 = earth.geodetic_to_ecef(np.radians([LAT0]), np.radians([LON0]), np.array([ALT0]))[0]
    llh = src.nav.pos.values
    ned = (earth.geodetic_to_ecef(llh[:, 0], llh[:, 1], llh[:, 2]) - r0) @ earth.C_n_e(
        np.radians([LAT0]), np.radians([LON0]))[0]
    np.testing.assert_allclose(ned, np.column_stack([0.1 * np.arange(20), np.full(20, -2.0), np.full(20, -3.0)]),
                               atol=1e-3)
    assert any("ORGN" in n for n in src.nav.notes)
    # without ATT, the default attitude source is missing: one clear error
    with pytest.raises(SourceError, match="ATT"):
        DataflashSource(str(path), {})


def test_ekf_quaternion_attitude_takes_no_trim(tmp_path: Path) -> None:
    log = DfLog(["ATT", "NKF1", "POS", "NKQ1"])
    log.param("AHRS_TRIM_X", 0.05)
    q = [math.cos(0.2), math.sin(0.2), 0.0, 0.0]  # roll 0.4 rad, body -> NED
    for k in range(10):
        us = 1_000_000 + 100_000 * k
        log.add("ATT", us, Roll=10.0)
        log.add("NKF1", us)
        log.add("POS", us, Lat=LAT0, Lng=LON0, Alt=ALT0)
        log.add("NKQ1", us, Q1=q[0], Q2=q[1], Q3=q[2], Q4=q[3])
    src = DataflashSource(str(log.write(tmp_path / "nkq.bin")), {"attitude": "ekf"})
    np.testing.assert_allclose(dcm_to_euler(src.nav.att.values[0]), [0.4, 0.0, 0.0], atol=1e-6)


def test_old_logs_with_timems(tmp_path: Path) -> None:
    saved = dict(FORMATS)
    try:
        FORMATS["ATT"] = (65, "IccccCCCC", "TimeMS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw")
        FORMATS["NKF1"] = (66, "IccCfffffffccc", "TimeMS,Roll,Pitch,Yaw,VN,VE,VD,dPD,PN,PE,PD,GX,GY,GZ")
        FORMATS["POS"] = (68, "ILLfff", "TimeMS,Lat,Lng,Alt,RelHomeAlt,RelOriginAlt")
        log = DfLog(["ATT", "NKF1", "POS"])
        for k in range(10):
            ms = 2000 + 100 * k
            log.rows.append((ms, len(log.rows), data_message("ATT", TimeMS=ms, Roll=5.0)))
            log.rows.append((ms, len(log.rows), data_message("NKF1", TimeMS=ms, VN=1.0)))
            log.rows.append((ms, len(log.rows), data_message("POS", TimeMS=ms, Lat=LAT0, Lng=LON0, Alt=ALT0)))
        path = log.write(tmp_path / "old.bin")
    finally:
        FORMATS.clear()
        FORMATS.update(saved)
    src = DataflashSource(str(path), {})
    np.testing.assert_allclose(src.nav.att.t_s, 2.0 + 0.1 * np.arange(10), atol=1e-9)
